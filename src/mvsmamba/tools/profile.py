"""Efficiency profile of one network configuration: parameters, peak memory, median time per sample.

``mvsmamba-profile --aggregation dm_sdm`` (or ``python -m mvsmamba.tools.profile``; defaults: 5 views at 832x1152,
the paper's Table 1 setting) prints one JSON object, the dict :func:`mvsmamba.tools.profiling.efficiency_profile`
returns. Peak memory is CUDA's max allocated on a GPU and the process's peak RSS on CPU, measured on CPU in a fresh
subprocess (this command with ``--memory-child``) so that nothing run before inflates it. Warm-up runs are excluded.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from mvsmamba.utils.host_memory import retain_freed_memory

__all__ = ["AGGREGATION_CONFIGS", "ENTRY_POINTS", "PRECISIONS", "cli", "main", "retains_freed_memory"]

#: conf/aggregation/*.yaml of the checkout this package runs from
AGGREGATION_CONFIGS = Path(__file__).resolve().parents[3] / "conf" / "aggregation"
#: ``--precision``: float32 throughout, or autocast to bfloat16 / float16 (the dtypes: profiling.AUTOCAST)
PRECISIONS = ("32", "bf16", "fp16")
#: each mode (``--mode``) and the entry point that runs it, whose config says whether freed memory is kept
ENTRY_POINTS = {"inference": "eval", "training": "train"}


def retains_freed_memory(mode: str) -> bool:
    """``retain_freed_memory`` of the config of the entry point that runs ``mode`` (conf/eval.yaml, conf/train.yaml)."""
    from omegaconf import OmegaConf  # start-up time: only once the arguments are parsed

    config = OmegaConf.load(AGGREGATION_CONFIGS.parent / f"{ENTRY_POINTS[mode]}.yaml")
    return bool(config.get("retain_freed_memory", False))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="mvsmamba-profile", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--aggregation", default="dm_sdm", help="a conf/aggregation/*.yaml name")
    parser.add_argument("--views", type=int, default=5, help="views per sample (reference + sources)")
    parser.add_argument("--height", type=int, default=832, help="input height (px)")
    parser.add_argument("--width", type=int, default=1152, help="input width (px)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs; the median is reported")
    parser.add_argument("--warmup", type=int, default=1, help="untimed runs first")
    parser.add_argument("--device", default="auto", help="cpu, cuda, or auto: cuda where there is one")
    parser.add_argument("--mode", choices=sorted(ENTRY_POINTS), default="inference",
                        help="inference, or a training step (forward, loss, backward, Adam)")
    parser.add_argument("--precision", choices=PRECISIONS, default="32",
                        help="autocast to bfloat16 or float16 (float16 training with loss scaling)")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a Hydra override of the training config, repeatable (aggregation.scan_backend=chunked)")
    parser.add_argument("--batch-size", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--system-allocator", action="store_true",
                        help="glibc malloc's default (otherwise the mode's entry point's: freed memory kept for "
                             "inference as eval.py does, not for training, as train.py)")
    parser.add_argument("--keep-freed-memory", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    retain = args.keep_freed_memory or (not args.system_allocator and retains_freed_memory(args.mode))
    if retain:
        retain_freed_memory()
    import torch  # start-up time: --help runs without torch and the network

    from mvsmamba.tools import profiling

    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    if args.memory_child:
        result = profiling.memory_child(args.aggregation, args.mode, args.views, args.height, args.width,
                                        args.batch_size, args.precision, args.override)
    else:
        result = profiling.efficiency_profile(args.aggregation, args.views, args.height, args.width, args.repeats,
                                              args.warmup, device, args.mode, retain, args.precision, args.override)
    print(json.dumps(result))
    return result


def cli() -> int:
    """The console script ``mvsmamba-profile``: :func:`main` on the command line, exit status 0 once it is done."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
