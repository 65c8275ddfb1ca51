"""``mvsmamba-checkpoints convert OFFICIAL.ckpt NATIVE.ckpt`` and ``mvsmamba-checkpoints inspect X.ckpt``: convert
the authors' checkpoints (:func:`mvsmamba.checkpoints.convert_official`), inspect any checkpoint (:func:`describe`)."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["describe", "main"]


def describe(path: str | Path) -> dict[str, Any]:
    """What ``inspect`` prints: kind, parameter count (BatchNorm statistics left out), epoch, keys, and whether its
    content matches its digest (a damaged file raises :class:`~mvsmamba.checkpoints.CheckpointError`)."""
    # start-up time: the checkpoints (torch) are imported once a file is read, so that --help runs without them
    from mvsmamba.checkpoints.digest import verify
    from mvsmamba.checkpoints.files import BUFFER_SUFFIXES, checkpoint_kind, is_state_dict, read_checkpoint
    from mvsmamba.checkpoints.records import (
        RECORD_KEY,
        describe_network,
        describe_view_counts,
        network_of,
        trained_view_counts,
    )

    checkpoint = read_checkpoint(path, allow_pickle=True, verify_digest=False)
    digest = verify(checkpoint, path)
    kind, description = checkpoint_kind(checkpoint)
    state_of_kind = {"official": lambda c: c["model"], "native": lambda c: c["state_dict"],
                     "lightning-other": lambda c: c["state_dict"]}
    state = state_of_kind.get(kind, lambda c: c if is_state_dict(c) else {})(checkpoint)
    parameters = sum(v.numel() for k, v in state.items() if not k.endswith(BUFFER_SUFFIXES))
    info = {"file": str(path), "kind": kind, "what": description, "parameters": parameters, "tensors": len(state),
            "epoch": checkpoint.get("epoch"), "global_step": checkpoint.get("global_step")}
    record = checkpoint.get(RECORD_KEY) or {}
    network = network_of(checkpoint)
    if network is not None:
        info["network"] = describe_network(network, record.get("choices"))
    if record.get("input"):
        views = describe_view_counts(trained_view_counts(record))
        info["trained on"] = "{views} views at {height}x{width}".format(views=views, **record["input"])
    run = record.get("run") or {}
    for key in ("output_dir", "fingerprint", "git_commit"):
        if run.get(key):
            info[f"run {key}"] = run[key]
    if record.get("converted_from"):
        info["converted_from"] = record["converted_from"]
        info["official_epoch"] = record.get("official_epoch")
    if "pytorch-lightning_version" in checkpoint:
        info["lightning"] = checkpoint["pytorch-lightning_version"]
    info["content digest"] = digest
    return info


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mvsmamba-checkpoints",
                                     description="Convert the authors' checkpoints, inspect any checkpoint.")
    commands = parser.add_subparsers(dest="command", required=True)
    convert = commands.add_parser("convert", help="official checkpoint -> native Lightning checkpoint")
    convert.add_argument("official", type=Path, help="the authors' released .ckpt/.pth")
    convert.add_argument("native", type=Path, help="the Lightning checkpoint to write")
    inspect = commands.add_parser("inspect", help="kind, parameter count, epoch and content digest of a checkpoint")
    inspect.add_argument("checkpoint", type=Path, help="any checkpoint file")
    args = parser.parse_args(argv)
    from mvsmamba.checkpoints import CheckpointError, convert_official  # start-up time: --help runs without torch

    try:
        if args.command == "convert":
            dst = convert_official(args.official, args.native)
            print(f"wrote {dst}; evaluate with: python src/eval.py ckpt_path={dst}")
        else:
            for name, value in describe(args.checkpoint).items():
                print(f"{name:>15}: {value:,}" if isinstance(value, int) and not isinstance(value, bool)
                      else f"{name:>15}: {value}")
    except (CheckpointError, FileNotFoundError) as error:
        print(f"error: {error}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
