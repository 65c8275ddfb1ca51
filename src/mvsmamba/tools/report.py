"""Ablation report: read a multirun's ``results.json`` files and print the paper's table beside our measurements.

``python -m mvsmamba.tools.report logs/ablation_components/multiruns/<date>_<time> [--split test]`` prints one row per run
in the paper's row order and writes ``report.md`` and ``report.csv`` into that folder. Our columns: parameters (M),
depth metrics on the chosen split, time per sample and peak memory; the paper's: its columns for the same row.
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from mvsmamba.evaluation.paper_tables import DEPTH_COLUMNS, TABLES

OURS = ("params_m", *DEPTH_COLUMNS, "time_per_sample_s", "peak_memory_gb")
POINT_CLOUD_COLUMNS = ("overall", "acc", "comp")


def load_runs(sweep_dir: Path) -> list[dict]:
    runs = [json.loads(p.read_text()) for p in sorted(Path(sweep_dir).rglob("results.json"))]
    if not runs:
        raise FileNotFoundError(f"no results.json under {sweep_dir} (is it a multirun folder of src/train.py?)")
    return runs


def row_key(run: dict, axis: str) -> str:
    """The run's value of the table's axis: a group choice, or the values of dotted override keys joined by ','."""
    if axis in run.get("choices", {}):
        return str(run["choices"][axis])
    overrides = dict(o.lstrip("+~").split("=", 1) for o in run.get("overrides", []) if "=" in o)
    return ",".join(overrides.get(key, "?") for key in axis.split(","))


def report_rows(runs: list[dict], split: str = "test") -> tuple[str | None, list[dict]]:
    """(table name or None, one dict per run with ``row``, ``ours_*`` and ``paper_*`` entries, in the paper's order)."""
    task = (runs[0].get("task") or "").removeprefix("ablation_")
    table_name = task if task in TABLES else None
    table = TABLES.get(table_name, {"axis": "aggregation", "point": {}, "depth": {}})
    point_columns = list(dict.fromkeys(c for row in table["point"].values() for c in row))
    depth_columns = list(dict.fromkeys(c for row in table["depth"].values() for c in row))
    rows = []
    for run in runs:
        key = row_key(run, table["axis"])
        metrics = run["metrics"].get(split) or run["metrics"].get("val") or {}
        row = {"row": key, "ours_params_m": run["params"] / 1e6, **{f"ours_{c}": metrics.get(c) for c in DEPTH_COLUMNS}}
        row.update({f"ours_{c}": run.get("efficiency", {}).get(c) for c in ("time_per_sample_s", "peak_memory_gb")})
        # point-cloud metrics (mm) where a run evaluated fused point clouds
        row.update({f"ours_{c}": v for c, v in run.get("pointcloud", {}).items() if c in POINT_CLOUD_COLUMNS})
        row.update({f"paper_{c}": table["point"].get(key, {}).get(c) for c in point_columns})
        row.update({f"paper_depth_{c}": table["depth"].get(key, {}).get(c) for c in depth_columns})
        rows.append(row)
    order = {key: i for i, key in enumerate(table["point"])}
    rows.sort(key=lambda r: order.get(r["row"], len(order)))
    return table_name, rows


def _fmt(value) -> str:
    if value is None:
        return "-"
    return f"{value:.3f}" if abs(value) < 10 else f"{value:.2f}"


def to_markdown(table_name: str | None, rows: list[dict], split: str) -> str:
    columns = list(dict.fromkeys(c for row in rows for c in row if c != "row"))
    lines = [f"### ablation: {table_name or 'unknown table'} (ours on {split}; paper_* from the paper)", "",
             "| config | " + " | ".join(columns) + " |", "|---|" + "---:|" * len(columns)]
    lines += ["| " + row["row"] + " | " + " | ".join(_fmt(row.get(c)) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_csv(rows: list[dict], path: Path) -> Path:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(dict.fromkeys(c for row in rows for c in row)))
        writer.writeheader()
        writer.writerows(rows)
    return path


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path, help="a multirun folder of src/train.py")
    parser.add_argument("--split", default="test", choices=("test", "val"), help="whose depth metrics to report")
    args = parser.parse_args(argv)
    table_name, rows = report_rows(load_runs(args.sweep_dir), args.split)
    markdown = to_markdown(table_name, rows, args.split)
    print(markdown)
    (args.sweep_dir / "report.md").write_text(markdown)
    print(f"written {write_csv(rows, args.sweep_dir / 'report.csv')} and report.md")
    return rows


if __name__ == "__main__":
    main()
