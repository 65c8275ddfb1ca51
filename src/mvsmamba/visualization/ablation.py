"""Performance against efficiency, like the paper's Figure 1: accuracy (overall or depth MAE, mm) against time per
sample or parameters, bubble area = memory, for the rows of an ablation report (``python -m mvsmamba.tools.report``)."""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from mvsmamba.evaluation.paper_tables import TABLES

#: quantity -> (our report column, the paper's report column, axis label)
COLUMNS = {
    "overall": ("ours_overall", "paper_overall", "overall (mm)"),
    "mae": ("ours_mae", "paper_mae", "depth MAE (mm)"),  # the paper's appendix depth table
    "time": ("ours_time_per_sample_s", "paper_time_s", "time per sample (s)"),
    "params": ("ours_params_m", "paper_params_m", "parameters (M)"),
    "memory": ("ours_peak_memory_gb", "paper_gpu_gb", "memory (GB)"),
}
SOURCES = {"ours": 0, "paper": 1}  # index into COLUMNS' (ours, paper) pair
#: bubble area (points^2) of the largest memory in a panel
MAX_BUBBLE = 900.0


def _number(text: str):
    if text in ("", "None", None):
        return None
    try:
        return float(text)
    except ValueError:
        return text


def read_report_csv(path: str | Path) -> list[dict]:
    """``report.csv`` -> one dict per row: ``row`` (the config name) and numbers (None where empty)."""
    with open(path, newline="") as handle:
        return [{k: (v if k == "row" else _number(v)) for k, v in record.items()} for record in csv.DictReader(handle)]


def paper_report_rows(table: str = "aggregation") -> list[dict]:
    """The paper's numbers of one ablation table as report rows (``paper_*`` columns only), for a figure without a
    sweep of our own."""
    paper = TABLES[table]
    return [{"row": row, "label": label, **{f"paper_{k}": v for k, v in (paper.main.get(row) or {}).items()},
             **{f"paper_{k}": v for k, v in (paper.depth.get(row) or {}).items()}}
            for row, label in paper.labels.items()]


def default_metric(rows: Sequence[dict], source: str = "ours") -> str:
    """"overall" where the rows have point-cloud results for ``source``, else "mae"."""
    column = COLUMNS["overall"][SOURCES[source]]
    return "overall" if any(r.get(column) is not None for r in rows) else "mae"


def figure_points(rows: Sequence[dict], source: str, metric: str,
                  efficiency: str) -> list[tuple[str, float, float, float]]:
    """(row, efficiency x, metric y, memory GB or nan) of the rows that have x and y for ``source`` ("ours"/"paper")."""
    pick = SOURCES[source]
    x_col, y_col, m_col = COLUMNS[efficiency][pick], COLUMNS[metric][pick], COLUMNS["memory"][pick]
    return [(r["row"], float(r[x_col]), float(r[y_col]), float(r[m_col]) if r.get(m_col) is not None else np.nan)
            for r in rows if r.get(x_col) is not None and r.get(y_col) is not None]


def performance_efficiency_figure(rows: Sequence[dict], metric: str | None = None,
                                  efficiencies: Sequence[str] = ("time", "params"),
                                  sources: Sequence[str] = ("ours", "paper")) -> Figure:
    """One row of panels per source that has data (ours, the paper's), one column per efficiency quantity; each
    config a bubble whose area is its memory (a fixed size where unknown), labelled with its name."""
    panels = [(s, metric or default_metric(rows, s)) for s in sources]
    panels = [(s, m) for s, m in panels if any(figure_points(rows, s, m, e) for e in efficiencies)]
    figure = Figure(figsize=(5.2 * len(efficiencies), 4.0 * max(1, len(panels))))
    if not panels:
        figure.text(0.5, 0.5, "no rows with both an accuracy and an efficiency value", ha="center")
        return figure
    axes = figure.subplots(len(panels), len(efficiencies), squeeze=False)
    for (source, chosen), axis_row in zip(panels, axes):
        for efficiency, axis in zip(efficiencies, axis_row):
            points = figure_points(rows, source, chosen, efficiency)
            if points:
                names, x, y, memory = zip(*points)
                memory = np.asarray(memory)
                known = np.isfinite(memory)
                top = memory[known].max() if known.any() else 1.0
                sizes = np.where(known, MAX_BUBBLE * np.nan_to_num(memory) / max(top, 1e-12), 80.0)
                axis.scatter(x, y, s=sizes, alpha=0.5, edgecolors="black")
                for name, xi, yi in zip(names, x, y):
                    axis.annotate(name, (xi, yi), fontsize=8, xytext=(4, 4), textcoords="offset points")
            axis.set_xlabel(COLUMNS[efficiency][2])
            axis.set_ylabel(COLUMNS[chosen][2])
            axis.set_title(f"{source}: {chosen} vs {efficiency} (bubble: memory)")
            axis.grid(alpha=0.3)
    figure.tight_layout()
    return figure
