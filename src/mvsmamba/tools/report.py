"""Ablation report: the paper's table beside our measurements, ready to paste.

``mvsmamba-report <sweep dir> [<sweep dir> ...] [--split test]`` reads every job's
``results.json`` (a job without one, or one that failed, is a failed row) and writes, per table, into the first
folder: ``report.md`` (markdown), ``report.tex`` (LaTeX, booktabs) and ``report.csv`` (one line per row, means,
spreads and the paper's values). Runs of one experiment that differ only in the seed (in one sweep or in several
folders) are one row: mean ± standard deviation over its runs; runs that differ in anything else of the experiment
(``mvsmamba.runs.identity``: a learning rate, an Optuna trial's values) are rows of their own, labelled by what
differs. Each cell is ``ours (paper)`` where both measured the same quantity, the row labels are the paper's, and a
caption line says what we ran (data, resolution, views, epochs, seeds, commit) and what the paper ran.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from mvsmamba.evaluation.paper_tables import COLUMNS, DEPTH_COLUMNS, MAIN_COLUMNS, TABLES, PaperTable

#: our efficiency columns: not the paper's GPU figures at 832x1152, so never beside them
EFFICIENCY = {"time_per_sample_s": ("time / sample", "s"), "peak_memory_gb": ("peak memory", "GB")}
POINT_CLOUD_COLUMNS = ("overall", "acc", "comp")
#: the data sets on which our depth metrics are the paper's kind of measurement (DTU's evaluation set)
PAPER_DATA = {"dtu_test", "dtu_test_highres"}


# ------------------------------------------------------------------------------------------------ measurements

def _axis_value(run: dict, key: str) -> str | None:
    from mvsmamba.runs.results import run_overrides  # start-up time: --help runs without Hydra (mvsmamba.runs)

    if key in run.get("choices", {}):
        return str(run["choices"][key])
    if key in run_overrides(run):
        return run_overrides(run)[key]
    experiment = (run.get("info") or {}).get("experiment") or {}
    node: Any = experiment
    for part in key.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return None if node is None else str(node)


def measurements(run: dict, table: PaperTable, split: str) -> list[tuple[str, dict]]:
    """(row key, {column: value}) for what one run measured: one entry, or one per test-view count for the
    views table (its axis ends in ``test_views``)."""
    keys = table.axis.split(",")
    metrics = run.get("metrics") or {}
    if keys[-1] == "test_views":
        trained = _axis_value(run, keys[0]) or "?"
        per_count = sorted(((k.split("@", 1)[1], v) for k, v in metrics.items() if k.startswith(f"{split}@")),
                           key=lambda kv: -int(kv[0]))
        if not per_count:  # failed, or tested once with eval.n_views
            return [(f"{trained},{_axis_value(run, 'eval.n_views') or '?'}", metrics.get(split) or {})]
        return [(f"{trained},{count}", values) for count, values in per_count]
    key = ",".join(_axis_value(run, k) or "?" for k in keys)
    return [(key, metrics.get(split) or {})]


# ------------------------------------------------------------------------------------------------ rows

@dataclass
class Row:
    """One table row: the runs that measured it, and per column the values over those runs."""

    key: str
    label: str
    values: dict[str, list[float]] = field(default_factory=dict)
    runs: int = 0
    failed: list[str] = field(default_factory=list)
    seeds: list[Any] = field(default_factory=list)  # of the runs that measured it
    #: the experiment without the seed, as config leaves (from run_info.json) and as overrides: what sets it
    #: apart from another row of the same key
    experiment: dict[str, Any] | None = None
    settings: dict[str, str] = field(default_factory=dict)

    def add(self, column: str, value: Any) -> None:
        if value is not None and isinstance(value, (int, float)) and math.isfinite(value):
            self.values.setdefault(column, []).append(float(value))

    def mean(self, column: str) -> float | None:
        values = self.values.get(column)
        return statistics.fmean(values) if values else None

    def std(self, column: str) -> float | None:
        values = self.values.get(column)
        return statistics.stdev(values) if values and len(values) > 1 else None


def table_of(runs: Sequence[dict], name: str | None = None) -> tuple[str | None, PaperTable]:
    """The paper table ``name``, or the one the runs belong to (by task name ablation_<table>), or a plain one by
    aggregation."""
    if name is not None:
        if name not in TABLES:
            raise ValueError(f"unknown table {name!r}: one of {', '.join(sorted(TABLES))}")
        return name, TABLES[name]
    names = {(r.get("task") or "").removeprefix("ablation_") for r in runs}
    known = sorted(n for n in names if n in TABLES)
    if len(known) > 1:
        raise ValueError(f"these runs belong to several tables ({', '.join(known)}): report one table at a time")
    if known:
        return known[0], TABLES[known[0]]
    return None, PaperTable("", "aggregation", "Config", {}, {})


def report_rows(runs: Sequence[dict], split: str = "test", table_name: str | None = None
                ) -> tuple[str | None, list[Row]]:
    """(table name or None, its rows in the paper's order, then rows the paper does not have): one row per key and
    experiment without the seed (:func:`experiment_identities`), rows of one key told apart in their labels.
    ``table_name``: that table's rows only, from runs of any sweep (the full model's runs of one table are the full
    row of another)."""
    from mvsmamba.runs.identity import leaves  # start-up time: --help runs without Hydra (mvsmamba.runs)
    from mvsmamba.runs.results import (POOLED, experiment_identities, experiment_settings,  # as above
                                       recorded_experiment)

    name, table = table_of(runs, table_name)
    rows: dict[tuple[str, str], Row] = {}
    for run, identity in zip(runs, experiment_identities(runs)):
        for key, metrics in measurements(run, table, split):
            if table_name is not None and key not in table.labels:
                continue
            row = rows.setdefault((key, identity), Row(key, table.labels.get(key, key.replace(",", ", ")),
                                                       settings=experiment_settings(run)))
            if row.experiment is None and recorded_experiment(run) is not None:
                row.experiment = leaves(recorded_experiment(run), without=POOLED)
            row.runs += 1
            if run.get("failed"):
                row.failed.append(str(run.get("error") or "failed"))
                continue
            row.seeds.append(run.get("seed"))
            row.add("params_m", (run.get("params") or 0) / 1e6 or None)
            for column in DEPTH_COLUMNS:
                row.add(column, metrics.get(column))
            for column in EFFICIENCY:
                row.add(column, (run.get("efficiency") or {}).get(column))
            cloud = run.get("pointcloud") or {}
            for column in POINT_CLOUD_COLUMNS:
                row.add(column, cloud.get(column))
    for key in {key for key, _ in rows}:
        label_what_differs([row for (k, _), row in rows.items() if k == key])
    order = {key: i for i, key in enumerate(table.rows())}
    return name, sorted(rows.values(), key=lambda r: (order.get(r.key, len(order)), r.key))


_UNSET = object()
#: at most this many differing settings in a row's label
SHOWN = 5


def _canonical(value: Any) -> str:
    return "\0unset" if value is _UNSET else json.dumps(value, sort_keys=True, default=str)


def _text(value: Any, digits: int) -> str:
    if value is _UNSET:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return value if isinstance(value, str) else json.dumps(value, default=str)


def _texts(values: Sequence[Any]) -> list[str]:
    """``values`` as short text that still tells them apart: floats at the fewest significant digits (3 or more)
    that keep distinct values distinct."""
    distinct = len(set(map(_canonical, values)))
    for digits in range(3, 18):
        texts = [_text(v, digits) for v in values]
        if len(set(texts)) == distinct:
            break
    return texts


def _short_names(keys: Sequence[str]) -> dict[str, str]:
    """Each dotted key by its shortest ending that no other key ends in (``lr`` for ``model.optimizer.lr``)."""
    def clashes(key: str, end: str) -> bool:
        return any(other != key and (other == end or other.endswith("." + end)) for other in keys)

    names = {}
    for key in keys:
        endings = [".".join(key.split(".")[-n:]) for n in range(1, key.count(".") + 1)]
        names[key] = next((end for end in endings if not clashes(key, end)), key)
    return names


def label_what_differs(rows: Sequence[Row]) -> None:
    """Rows of one key (one table row run with other settings: learning rates, Optuna's trials) each get what sets
    them apart added to their label: ``full, lr=0.0005``. The config leaves that differ where every row has
    run_info.json, else the overrides."""
    if len(rows) < 2:
        return
    settings = [r.experiment for r in rows] if all(r.experiment is not None for r in rows) else \
        [r.settings for r in rows]
    varying = [k for k in set().union(*settings) if len({_canonical(s.get(k, _UNSET)) for s in settings}) > 1]
    # first what every row sets (lr=0.001 / lr=0.0005), then keys only some rows have (a later commit's defaults)
    varying.sort(key=lambda k: (not all(k in s for s in settings), k))
    names = _short_names(varying)
    texts = {k: _texts([s.get(k, _UNSET) for s in settings]) for k in varying}
    for i, row in enumerate(rows):
        what = [f"{names[k]}={texts[k][i]}" for k in varying[:SHOWN]] or ["another experiment"]
        row.label = ", ".join([row.label, *what] + ([f"{len(varying) - SHOWN} more"] if len(varying) > SHOWN else []))


# ------------------------------------------------------------------------------------------------ cells

def _number(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}g}" if abs(value) >= 1 else f"{value:.{digits}f}".rstrip("0").rstrip(".") or "0"


def _ours(row: Row, column: str) -> str:
    if row.failed and not row.values:
        return "failed"
    mean, std = row.mean(column), row.std(column)
    if mean is None:
        return "–"
    return _number(mean) + (f" ± {_number(std, 2)}" if std is not None else "")


def _paper(table: PaperTable, row: Row, column: str) -> float | None:
    return (table.depth.get(row.key) or {}).get(column) if column in DEPTH_COLUMNS else \
        (table.main.get(row.key) or {}).get(column)


def _cell(table: PaperTable, row: Row, column: str, ours: bool = True) -> str:
    """``ours (paper)``; ours alone where the paper has no value; the paper's alone when ``ours`` is False."""
    theirs = _paper(table, row, column)
    if not ours:
        return _number(theirs)
    mine = _ours(row, column)
    return mine if theirs is None else f"{mine} ({_number(theirs)})"


@dataclass
class Block:
    """A table to print: a title, headings and cells."""

    title: str
    headings: list[str]
    cells: list[list[str]]


def blocks(table: PaperTable, rows: Sequence[Row]) -> list[Block]:
    """The depth block (ours beside the paper's depth table) and the main-table block (the paper's point-cloud
    and efficiency columns, ours where we measured the same: parameters, and point clouds when evaluated), and
    our own efficiency."""
    labels = [r.label + (f" ({len(r.failed)} of {r.runs} failed)" if r.failed and r.values else "") for r in rows]
    has_depth = any(r.values.get(c) for r in rows for c in DEPTH_COLUMNS)
    out = []
    depth_columns = ["params_m", *DEPTH_COLUMNS]
    if has_depth or table.depth:
        out.append(Block("depth metrics: ours (paper)", [table.row_header] + [COLUMNS[c].title() for c in depth_columns]
                         + [f"{h} ({u}, ours)" for h, u in EFFICIENCY.values()],
                         [[label] + [_cell(table, r, c) for c in depth_columns] + [_ours(r, c) for c in EFFICIENCY]
                          for label, r in zip(labels, rows)]))
    main_columns = [c for c in (*MAIN_COLUMNS, "tanks_intermediate", "tanks_advanced")
                    if any(c in values for values in table.main.values())]
    if main_columns:  # ours beside the paper's only where we measured the same: parameters, evaluated clouds
        ours = {c for c in main_columns if c == "params_m" or
                (c in POINT_CLOUD_COLUMNS and any(r.values.get(c) for r in rows))}
        out.append(Block("the paper's main table" + (": ours (paper) where measured alike" if ours else ""),
                         [table.row_header] + [COLUMNS[c].title() for c in main_columns],
                         [[label] + [_cell(table, r, c, ours=c in ours) for c in main_columns]
                          for label, r in zip(labels, rows)]))
    return out


def caption(name: str | None, table: PaperTable, runs: Sequence[dict], split: str) -> tuple[str, list[str]]:
    """(the caption line, caveats) of a table: what we ran, and where it is not what the paper measured."""
    done = [r for r in runs if not r.get("failed")]
    info = [(r.get("info") or {}) for r in done]
    data = sorted({str((r.get("choices") or {}).get("data", "?")) for r in done}) or ["?"]
    sizes = sorted({f"{i['height']}x{i['width']}" for i in (r.get("input") for r in done) if i})
    train_views = sorted({int(i["n_views"]) for i in (r.get("input") for r in done) if i})
    test_views = sorted({int(v) for r in done for v in ((r.get("run") or {}).get("test_views") or
                                                        [(r.get("run") or {}).get("eval_n_views")]) if v})
    epochs = sorted({int((r.get("run") or {}).get("epochs")) for r in done if (r.get("run") or {}).get("epochs")})
    seeds = sorted({r.get("seed") for r in runs if r.get("seed") is not None})
    commits = sorted({str(i.get("git_commit") or "?")[:10] + ("+dirty" if i.get("git_dirty") else "") for i in info})
    threads = sorted({int(r["cpu_threads"]) for r in done if r.get("cpu_threads")})
    devices = sorted({str(i.get("devices")) for i in info if i.get("devices")})
    def joined(values: Iterable[Any]) -> str:
        return ",".join(map(str, values)) or "?"

    def counted(values: list[int], noun: str) -> str:
        """'3 epochs', '1 epoch', '1,2 CPU threads'."""
        return f"{joined(values)} {noun}" + ("" if values == [1] else "s")

    ours = (f"Ours: data={joined(data)}, trained at {joined(sizes)} with {counted(train_views, 'view')} for "
            f"{counted(epochs, 'epoch')}, tested ({split}) with {counted(test_views, 'view')}; seeds {joined(seeds)} "
            f"(mean ± std over seeds); commit {joined(commits)}; {'; '.join(devices) or '?'}"
            + (f", {counted(threads, 'CPU thread')}" if threads else ""))
    caveats = []
    if name is not None and not set(data) <= PAPER_DATA:
        caveats.append(f"Our depth metrics are on data={','.join(data)}, not the paper's "
                       f"{table.setting}: compare the order of the rows, not the values.")
    if name == "views":
        caveats.append("The paper's column is the Tanks-and-Temples F-score after BlendedMVS fine-tuning; ours are "
                       "depth metrics of the same models: a different kind of measurement.")
    text = f"{table.caption} " if table.caption else ""
    return f"{text}{ours}. Paper: {table.setting}.", caveats


def repeated_seeds(rows: Sequence[Row]) -> list[str]:
    """A caveat per row that measured one seed more than once (the same experiment run again): its spread is not
    over seeds."""
    out = []
    for row in rows:
        if len(set(map(str, row.seeds))) < len(row.seeds):
            out.append(f"Row {row.label!r}: {len(row.seeds)} runs at seeds {','.join(map(str, row.seeds))} (the same "
                       "experiment run again), so its ± is not a spread over seeds.")
    return out


# ------------------------------------------------------------------------------------------------ writers

def to_markdown(name: str | None, title: str, caveats: list[str], parts: list[Block]) -> str:
    lines = [f"### {name or 'runs'}", "", title, ""] + [f"> {c}" for c in caveats] + ([""] if caveats else [])
    for block in parts:
        lines += [f"**{block.title}**", "", "| " + " | ".join(block.headings) + " |",
                  "|" + "---|" + "---:|" * (len(block.headings) - 1)]
        lines += ["| " + " | ".join(cells) + " |" for cells in block.cells]
        lines.append("")
    return "\n".join(lines)


def _latex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                 ("±", r"$\pm$"), ("↓", r"$\downarrow$"), ("↑", r"$\uparrow$"), ("–", "--")):
        text = text.replace(a, b)
    return text


def to_latex(name: str | None, title: str, caveats: list[str], parts: list[Block]) -> str:
    out = []
    for block in parts:
        out += [r"\begin{table}[t]", r"\centering", r"\small",
                r"\caption{" + _latex(f"{title} {' '.join(caveats)} ({block.title}.)") + "}",
                r"\begin{tabular}{l" + "c" * (len(block.headings) - 1) + "}", r"\toprule",
                " & ".join(_latex(h) for h in block.headings) + r" \\", r"\midrule"]
        out += [" & ".join(_latex(c) for c in cells) + r" \\" for cells in block.cells]
        out += [r"\bottomrule", r"\end{tabular}", rf"\label{{tab:ours_{name or 'runs'}_{len(out)}}}",
                r"\end{table}", ""]
    return "\n".join(out)


def csv_records(table: PaperTable, rows: Sequence[Row]) -> list[dict]:
    """One record per row: ``row``, ``label``, ``runs``, ``failed``, ``ours_<col>`` (mean), ``ours_<col>_std``,
    ``paper_<col>`` (the depth table's for the depth columns, the main table's otherwise)."""
    records = []
    for row in rows:
        record: dict[str, Any] = {"row": row.key, "label": row.label, "runs": row.runs, "failed": len(row.failed)}
        for column in ("params_m", *DEPTH_COLUMNS, *POINT_CLOUD_COLUMNS, *EFFICIENCY):
            if row.values.get(column):
                record[f"ours_{column}"] = row.mean(column)
                record[f"ours_{column}_std"] = row.std(column)
        for column in (*MAIN_COLUMNS, "tanks_intermediate", "tanks_advanced"):
            value = (table.main.get(row.key) or {}).get(column)
            if value is not None:
                record[f"paper_{column}"] = value
        for column in DEPTH_COLUMNS:
            value = (table.depth.get(row.key) or {}).get(column)
            if value is not None:
                record[f"paper_{column}"] = value
        records.append(record)
    return records


def write_csv(records: list[dict], path: Path) -> Path:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(dict.fromkeys(c for r in records for c in r)))
        writer.writeheader()
        writer.writerows(records)
    return path


def report(folders: Sequence[Path], split: str = "test", output: Path | None = None,
           table_name: str | None = None) -> dict[str, Any]:
    """Read the runs under ``folders`` and write report.md, report.tex and report.csv into ``output`` (default
    the first folder); returns the table name, rows, markdown and the CSV records. ``table_name``: report that
    paper table from the runs that are its rows (see :func:`report_rows`)."""
    from mvsmamba.runs.results import load_runs  # start-up time: --help runs without Hydra (mvsmamba.runs)

    runs = load_runs(folders)
    name, rows = report_rows(runs, split, table_name)
    table = TABLES.get(name) if name else table_of(runs)[1]
    if table_name is not None:
        runs = [r for r in runs if any(key in table.labels for key, _ in measurements(r, table, split))]
    title, caveats = caption(name, table, runs, split)
    caveats += repeated_seeds(rows)
    parts = blocks(table, rows)
    markdown = to_markdown(name, title, caveats, parts)
    failed = [(r["folder"], r.get("error")) for r in runs if r.get("failed")]
    if failed:
        markdown += "\nFailed runs:\n" + "\n".join(f"- {folder}: {error}" for folder, error in failed) + "\n"
    output = Path(output or folders[0])
    output.mkdir(parents=True, exist_ok=True)
    (output / "report.md").write_text(markdown)
    (output / "report.tex").write_text(to_latex(name, title, caveats, parts))
    records = csv_records(table, rows)
    write_csv(records, output / "report.csv")
    return {"table": name, "rows": rows, "markdown": markdown, "records": records, "output": output}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="mvsmamba-report", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("folders", type=Path, nargs="+", metavar="SWEEP_DIR",
                        help="multirun folders of src/train.py (or single run folders); runs of one row are pooled")
    parser.add_argument("--split", default="test", choices=("test", "val"), help="whose depth metrics to report")
    parser.add_argument("--output", type=Path, default=None, help="where to write the reports; the first folder "
                                                                   "when not given")
    parser.add_argument("--table", default=None, choices=sorted(TABLES),
                        help="report this paper table from the runs that are its rows, whatever sweep ran them "
                             "(the table the runs' sweep names when not given)")
    args = parser.parse_args(argv)
    try:
        result = report(args.folders, args.split, args.output, args.table)
    except (FileNotFoundError, ValueError) as error:
        parser.exit(1, f"error: {error}\n")
    print(result["markdown"])
    print(f"written report.md, report.tex and report.csv to {result['output']}")
    return result["records"]


def cli() -> int:
    """The console script ``mvsmamba-report``: :func:`main` on the command line, exit status 0 once the reports
    are written."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
