"""One-shot device check: ``mvsmamba-gpu-check --output gpu.json`` (or ``python -m mvsmamba.tools.gpu_check``).

Written for a session lent a GPU once, for minutes, on a bare machine with PyTorch and Triton: it imports torch,
triton, the network (``mvsmamba.models``, which needs torchvision) and Hydra to compose the network's config
(hydra-core, omegaconf, antlr4-python3-runtime, PyYAML), nothing of Lightning or the data readers
(docs/benchmarks.md lists the wheels to carry). It measures, and writes to one JSON with the device named:

- ``table1``: the paper's Table 1 setting (832x1152, 5 views, batch 1, inference, float32): seconds and peak GB of
  ``dm_sdm`` and ``none``, and their ratios;
- ``scan_backends``: every available scan backend on the scan shapes the network itself calls at that setting
  (forward, and forward + backward), and its largest difference from ``chunked``;
- ``training_step``: one training step of ``dm_sdm`` at 512x640, batch 2, 5 views (forward, cross-entropy,
  backward, Adam): seconds and peak GB;
- ``bf16_agreement``: the depth under bf16 autocast against float32 at the Table 1 setting: the share of pixels
  within 1 % and the largest error (mm);
- ``pytest_gpu``: ``pytest -m gpu`` in a subprocess (where pytest and the tests are), else "not run".

Without CUDA (or with ``--tiny``) every step runs on tiny shapes on the CPU in seconds, so that CI keeps it working.
Each step that fails records its error and the next one runs. Peak memory is the CUDA allocator's peak on a GPU, the
process's peak resident memory on the CPU.
"""
from __future__ import annotations

import argparse
import json
from typing import Any

from mvsmamba.utils.atomic import atomic_path

__all__ = ["cli", "main"]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="mvsmamba-gpu-check",
                                     description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", default="gpu.json", help="where the JSON goes (default: gpu.json)")
    parser.add_argument("--tiny", action="store_true", help="tiny shapes also on a GPU (default: tiny without CUDA)")
    parser.add_argument("--no-pytest", action="store_true", help="skip `pytest -m gpu`")
    parser.add_argument("--budget-s", type=float, default=420.0,
                        help="no step starts after this many seconds (default 420: the check ends within 8 min)")
    args = parser.parse_args(argv)
    from mvsmamba.tools.device_checks import run_check  # start-up time: --help runs without torch

    report = run_check(tiny=True if args.tiny else None, pytest_gpu=not args.no_pytest, budget_s=args.budget_s)
    with atomic_path(args.output) as path:
        path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{report['device'].get('name')}: {len(report['errors'])} failed steps, {report['seconds']:.0f} s "
          f"-> {args.output}")
    return report


def cli() -> int:
    """The console script ``mvsmamba-gpu-check``: :func:`main` on the command line, exit status 0 once the JSON is
    written (a failed step is recorded in it, not an exit status)."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
