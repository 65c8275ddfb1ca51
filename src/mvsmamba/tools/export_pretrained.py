"""Export a finished pretraining run as the package's pretrained checkpoint and its sidecar.

``mvsmamba-export-pretrained <run folder> [--baseline quickstart=<eval results.json> ...]`` writes
``synthetic_transfer.ckpt`` (the network's record and weights, no optimizer state) and ``synthetic_transfer.json``
(command, commit, config, training time, transfer figures, fixed-sample figures) into ``src/mvsmamba/pretrained``
(``--output`` elsewhere). The transfer figures are the run's own test metrics on held-out scenes, beside those of
each ``--baseline`` (``eval.py`` results on the same test scenes, e.g. the quickstart model or ``ckpt_path=null``).
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mvsmamba.utils.digest import file_sha256

# start-up time: torch, the checkpoints and the shipped network's module (Hydra) are imported where a checkpoint is
# read or written, so that --help runs without them

#: the largest checkpoint the package may ship
MAX_BYTES = 6 * 1024 * 1024
#: what the transfer figures report (docs/pretrained.md)
TRANSFER_METRICS = ("rel_mae", "prec_1pct", "prec_2pct", "mae", "rmse")


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise FileNotFoundError(f"{path}: cannot read ({error})") from None


def _figures(results: dict, origin: str) -> dict[str, float]:
    test = (results.get("metrics") or {}).get("test")
    if not test:
        raise ValueError(f"{origin} has no test metrics (run it with test=true / through eval.py)")
    return {k: round(float(test[k]), 4) for k in TRANSFER_METRICS if k in test}


def _test_data(results: dict) -> dict:
    return {"choices_data": (results.get("choices") or {}).get("data"),
            "eval_n_views": (results.get("run") or {}).get("eval_n_views")}


def _origin(results: dict, path: Path) -> dict[str, Any]:
    """Where a baseline's figures come from: its results file, the eval command and the checkpoint it ran."""
    overrides = results.get("overrides")
    return {"results": str(path), "command": None if overrides is None else " ".join(["python src/eval.py", *overrides]),
            "checkpoint": results.get("checkpoint")}


def slim_checkpoint(path: Path) -> dict[str, Any]:
    """The parts of a training checkpoint that rebuild and load the network (no optimizer, loops or callbacks)."""
    # start-up time: the command's --help loads none of this
    from mvsmamba.checkpoints import RECORD_KEY, CheckpointError, read_checkpoint
    from mvsmamba.checkpoints.files import checkpoint_kind

    checkpoint = read_checkpoint(path, allow_pickle=True)
    if checkpoint_kind(checkpoint)[0] != "native" or not checkpoint.get(RECORD_KEY):
        raise CheckpointError(f"{path}: not a native checkpoint with a network record")
    state = {k: v.detach().clone().contiguous() for k, v in checkpoint["state_dict"].items()}
    return {"state_dict": state, RECORD_KEY: checkpoint[RECORD_KEY], "epoch": checkpoint.get("epoch"),
            "global_step": checkpoint.get("global_step"),
            "pytorch-lightning_version": checkpoint.get("pytorch-lightning_version")}


def export(run_dir: Path, output: Path | None = None, checkpoint: str = "last",
           baselines: Sequence[tuple[str, Path]] = ()) -> dict[str, Any]:
    """Write the checkpoint and sidecar of ``run_dir`` into ``output`` (None: the package's pretrained folder);
    returns the sidecar."""
    # start-up time: the command's --help loads none of this
    import torch

    from mvsmamba.checkpoints import RECORD_KEY, load_network
    from mvsmamba.checkpoints.digest import stamp
    from mvsmamba.pretrained import FIXED_SAMPLE, FOLDER, NAME, sample_figures, sidecar_path

    run_dir = Path(run_dir)
    info, results = _json(run_dir / "run_info.json"), _json(run_dir / "results.json")
    if results.get("failed"):
        raise ValueError(f"{run_dir} is a failed run: {results.get('error')}")
    ckpt = run_dir / "checkpoints" / f"{checkpoint}.ckpt" if "/" not in checkpoint else Path(checkpoint)
    slim = slim_checkpoint(ckpt)
    output = FOLDER if output is None else Path(output)
    output.mkdir(parents=True, exist_ok=True)
    target = output / f"{NAME}.ckpt"
    tmp = target.with_suffix(".tmp")
    torch.save(stamp(slim), tmp)  # its own content digest, not the training checkpoint's it copied
    size = tmp.stat().st_size
    if size > MAX_BYTES:
        tmp.unlink()
        raise ValueError(f"the exported checkpoint is {size / 2**20:.1f} MiB; the package ships at most "
                         f"{MAX_BYTES / 2**20:.0f} MiB")
    tmp.replace(target)
    net = load_network(target)
    run = results.get("run") or {}
    record = {
        "name": NAME,
        "file": target.name,
        "bytes": size,
        "sha256": file_sha256(target),
        "command": " ".join(["python src/train.py", *info.get("overrides", [])]),
        "commit": info.get("git_commit"),
        "git_dirty": info.get("git_dirty"),
        "run_folder": str(run_dir),
        "checkpoint": str(ckpt),
        "choices": info.get("choices"),
        "config": info.get("experiment"),
        "training": {"fit_time_s": run.get("fit_time_s"), "resumed_from": run.get("resumed_from"),
                     "epochs": run.get("epochs"), "steps": run.get("steps"), "machine": info.get("devices"),
                     "cpu_threads": info.get("cpu_threads"), "torch": info.get("torch"),
                     "platform": info.get("platform"), "created": info.get("created")},
        "transfer": {"data": _test_data(results), "pretrained": _figures(results, str(run_dir / "results.json")),
                     **{name: _figures(_json(path), str(path)) for name, path in baselines}},
        "baselines": {name: _origin(_json(path), path) for name, path in baselines},
        "fixed_sample": {**FIXED_SAMPLE, "figures": sample_figures(net)},
    }
    recorded = slim.get(RECORD_KEY) or {}
    started = (recorded.get("run") or {}).get("initialised_from")
    if started:  # a recipe that continues another network: whose weights it started from
        record["training"]["initialised_from"] = started
    # for readers: the photo-fusion thresholds (mvsmamba-fusion-thresholds) and a fitted confidence head's fit
    # (mvsmamba-fit-confidence) that the checkpoint carries
    record.update({key: recorded[key] for key in ("fusion", "confidence_head") if recorded.get(key)})
    sidecar_path(output).write_text(json.dumps(record, indent=1) + "\n")
    return record


def _baseline(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"--baseline takes NAME=RESULTS_JSON, got {text!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="mvsmamba-export-pretrained",
                                     description="Export a pretraining run as the package's pretrained checkpoint.",
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("run_dir", type=Path, help="the run folder of `python src/train.py experiment=pretrain_synthetic`")
    parser.add_argument("--checkpoint", default="last",
                        help="which of the run's checkpoints/<name>.ckpt to export (or a path)")
    parser.add_argument("--baseline", type=_baseline, action="append", default=[],
                        help="NAME=results.json of eval.py on the same test scenes, for comparison (repeatable)")
    parser.add_argument("--output", type=Path, default=None,
                        help="the folder to write the two files into; none given: the package's src/mvsmamba/pretrained")
    args = parser.parse_args(argv)
    record = export(args.run_dir, args.output, args.checkpoint, args.baseline)
    from mvsmamba.pretrained import FOLDER  # imported by export already

    output = FOLDER if args.output is None else args.output
    print(f"wrote {output / record['file']} ({record['bytes'] / 2**20:.2f} MiB) and {record['name']}.json")
    for name, figures in record["transfer"].items():
        if name != "data":
            print(f"{name:>12}: " + ", ".join(f"{k} {v:.4g}" for k, v in figures.items()))
    return record


def cli() -> int:
    """The console script ``mvsmamba-export-pretrained``: :func:`main` on the command line, exit status 0 once both
    files are written."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
