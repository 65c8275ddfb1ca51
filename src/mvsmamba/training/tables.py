"""What a task reads back from its callbacks and prints: the depth metrics as console tables (MAE/RMSE mm,
precision %), one line per split or per scene."""
from __future__ import annotations

import lightning as L
from rich.console import Console
from rich.table import Table

#: columns of a metrics table that count things (printed without decimals)
COUNT_COLUMNS = ("views", "pixels")


def callback_results(trainer: L.Trainer, kind: type, attribute: str = "results") -> dict:
    """A copy of ``attribute`` of the trainer's first callback of type ``kind`` ({} without one)."""
    return dict(next((getattr(c, attribute) for c in trainer.callbacks if isinstance(c, kind)), {}))


def print_metrics(results: dict[str, dict[str, float]], title: str, row: str = "split") -> None:
    """A table of depth metrics per split, or per ``row`` (MAE/RMSE mm, precision %)."""
    if not results:
        return
    names = list(next(iter(results.values())))
    table = Table(title=title)
    table.add_column(row)
    for name in names:
        table.add_column(name.replace("_", " "), justify="right")
    for split, values in results.items():
        table.add_row(split, *(f"{values.get(n, float('nan')):{'.0f' if n in COUNT_COLUMNS else '.3f'}}"
                               for n in names))
    console = Console()
    if not console.is_terminal:  # a log file has no width: print every digit and scene name, never "12.3…"
        wanted = console.measure(table, options=console.options.update_width(1000)).maximum
        console = Console(width=max(console.width, wanted))
    console.print(table)


def print_scene_metrics(scenes: dict[str, dict[str, float]]) -> None:
    """The per-scene table, when there are several scenes (one scene's figures are the split's)."""
    if len(scenes) > 1:
        print_metrics(scenes, "depth metrics per scene", row="scene")
