"""Ablation report: read a multirun's ``results.json`` files and print the paper's table beside our measurements.

``python -m mvsmamba.report logs/ablation_components/multiruns/<date>_<time> [--split test]`` prints one row per run
and writes ``report.csv`` into that folder. Our columns: parameters (M) and depth metrics on the chosen split;
the paper's: its Params, point-cloud and depth columns for the same configuration.
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from mvsmamba.evaluation.paper_tables import DEPTH_COLUMNS, TABLES

OURS = ("params_m", *DEPTH_COLUMNS)
PAPER = ("params_m", "overall", "acc", "comp", "mae", *(f"depth_{c}" for c in DEPTH_COLUMNS))


def load_runs(sweep_dir: Path) -> list[dict]:
    runs = [json.loads(p.read_text()) for p in sorted(Path(sweep_dir).rglob("results.json"))]
    if not runs:
        raise FileNotFoundError(f"no results.json under {sweep_dir} (is it a multirun folder of src/train.py?)")
    return runs


def report_rows(runs: list[dict], split: str = "test") -> tuple[str | None, list[dict]]:
    """(table name or None, one dict per run with ``row``, ``ours_*`` and ``paper_*`` entries)."""
    task = runs[0].get("task") or ""
    table_name = task.removeprefix("ablation_") if task.removeprefix("ablation_") in TABLES else None
    table = TABLES.get(table_name, {"axis": "aggregation", "point": {}, "depth": {}})
    rows = []
    for run in runs:
        key = run["choices"].get(table["axis"], "?")
        metrics = run["metrics"].get(split) or run["metrics"].get("val") or {}
        row = {"row": key, "ours_params_m": run["params"] / 1e6, **{f"ours_{c}": metrics.get(c) for c in DEPTH_COLUMNS}}
        point, depth = table["point"].get(key, {}), table["depth"].get(key, {})
        row.update({f"paper_{c}": point.get(c) for c in ("params_m", "overall", "acc", "comp", "mae")})
        row.update({f"paper_depth_{c}": depth.get(c) for c in DEPTH_COLUMNS})
        rows.append(row)
    return table_name, rows


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.3f}" if abs(value) < 10 else f"{value:.2f}"


def print_report(table_name: str | None, rows: list[dict], split: str) -> None:
    table = Table(title=f"ablation: {table_name or 'unknown table'} (ours on {split} | paper)")
    table.add_column("config")
    for c in OURS:
        table.add_column(f"ours {c}", justify="right")
    for c in PAPER:
        table.add_column(f"paper {c}", justify="right", style="dim")
    for row in rows:
        table.add_row(row["row"], *(_fmt(row[f"ours_{c}"]) for c in OURS), *(_fmt(row[f"paper_{c}"]) for c in PAPER))
    Console(width=250).print(table)


def write_csv(rows: list[dict], path: Path) -> Path:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path, help="a multirun folder of src/train.py")
    parser.add_argument("--split", default="test", choices=("test", "val"), help="whose depth metrics to report")
    args = parser.parse_args(argv)
    table_name, rows = report_rows(load_runs(args.sweep_dir), args.split)
    print_report(table_name, rows, args.split)
    print(f"written {write_csv(rows, args.sweep_dir / 'report.csv')}")
    return rows


if __name__ == "__main__":
    main()
