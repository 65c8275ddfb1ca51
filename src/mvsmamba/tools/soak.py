"""Soak: a long CPU training run on synthetic data with the process memory sampled over time.

    mvsmamba-soak --steps 2000 [--every 50] [--csv soak.csv] [--override KEY=VALUE ...]

(or ``python -m mvsmamba.tools.soak``) trains through the same config, data module, LightningModule and callbacks as
``src/train.py`` (``--override`` gives Hydra overrides of conf/train.yaml), samples the resident set size every
``--every`` steps and reports its growth after warm-up: a leak through logged tensors, caches or data-loader state
shows as a slope (the run: :mod:`mvsmamba.tools.memory_soak`).
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Sequence

__all__ = ["cli", "main"]


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="mvsmamba-soak", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="training steps to run")
    parser.add_argument("--every", type=int, default=50, help="sample the memory every N steps")
    parser.add_argument("--csv", type=Path, default=None, help="write the samples (step, seconds, rss_mb) here")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a Hydra override of conf/train.yaml, repeatable (aggregation=none)")
    args = parser.parse_args(argv)
    from mvsmamba.tools.memory_soak import soak  # start-up time: --help runs without Lightning

    result = soak(args.steps, args.every, args.override)
    if args.csv:
        with args.csv.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", "seconds", "rss_mb"])
            writer.writerows(result["samples"])
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=2))
    return result


def cli() -> int:
    """The console script ``mvsmamba-soak``: :func:`main` on the command line, exit status 0 once it is done."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
