"""DTU point-cloud evaluation by the official protocol, in mm (:mod:`mvsmamba.evaluation.dtu`):
``mvsmamba-dtu --pred-dir out/ --dataset-dir "SampleSet/MVS Data" --scans 1 4 9``."""
from __future__ import annotations

import argparse
from collections.abc import Sequence

__all__ = ["cli", "main"]


def main(argv: Sequence[str] | None = None) -> list[dict]:
    """Evaluate the scans, write the CSV and markdown tables and print the latter; returns the rows."""
    parser = argparse.ArgumentParser(prog="mvsmamba-dtu",
                                     description="DTU point-cloud evaluation (official protocol, mm)")
    parser.add_argument("--pred-dir", required=True,
                        help="folder of predictions (mvsnet001_l3.ply, scan1.ply, ...) or a pattern with {scan}")
    parser.add_argument("--dataset-dir", required=True, help='the official "SampleSet/MVS Data" folder')
    parser.add_argument("--scans", nargs="+", required=True, help="scan numbers or names (1 4 9 or scan1 ...)")
    parser.add_argument("--output", default=None, help="CSV path (default: PRED_DIR/dtu_eval.csv)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random downsampling order (default 0)")
    args = parser.parse_args(argv)
    from mvsmamba.evaluation.dtu import markdown_table, evaluate_scans  # start-up time: --help runs without SciPy, torch

    rows = evaluate_scans(args.pred_dir, args.dataset_dir, args.scans, args.output, args.seed)
    print(markdown_table(rows), end="")
    return rows


def cli() -> int:
    """The console script ``mvsmamba-dtu``: :func:`main` on the command line, exit status 0 once it is done."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
