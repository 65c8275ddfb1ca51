"""The ranking-confidence thresholds that suit a checkpoint for photo fusion, one per number of views, written into
the checkpoint's record so that they travel with it: ``python -m mvsmamba.tools.fusion_thresholds CKPT --write``.

The ranking confidence (:func:`mvsmamba.models.confidence.ranking_confidence`) is lower with fewer views, so one
threshold cannot serve a stereo pair and a multi-view set. The threshold at the reference view count is the chosen
one (:data:`mvsmamba.models.confidence.RANKING_REFERENCE`: 0.5 at 5 views, docs/confidence.md); at V views it is
the confidence quantile that keeps
the share of pixels the reference keeps at its views, measured per checkpoint on the held-out *validation* scenes
of data=synthetic_transfer (never the test scenes, never real calibrated photographs). Fusion configs whose
``confidence_threshold`` is ``checkpoint`` read them (``fusion=colmap``, ``photos``, ``synthetic_transfer``).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from mvsmamba.tools.confidence import heldout_batches

#: the held-out validation scenes of data=synthetic_transfer (the test scenes are heldout_0012-0035)
VALIDATION_SCENES = tuple(f"heldout_{i:04d}" for i in range(12))


def confidence_values(net, batches: Iterable[tuple[str, Mapping[str, Any]]],
                      names: Sequence[str] = ("emitted",)) -> dict[str, Any]:
    """{name: 1-D float64 tensor}: every valid pixel's value of each confidence of
    :data:`mvsmamba.models.confidence.CONFIDENCES` named (``emitted``: the ranking confidence the network emits),
    over ``batches`` ((scene, batch) pairs), one pass of the network per batch."""
    import torch  # start-up time: the command's --help loads none of this

    from mvsmamba.models.confidence import CONFIDENCES

    values = {name: [] for name in names}
    for _, batch in batches:
        with torch.no_grad():
            outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        valid = batch["mask"]["stage4"] > 0.5
        for name in names:
            values[name].append(CONFIDENCES[name](outputs)[valid].double())
    return {name: torch.cat(parts) for name, parts in values.items()}


def recorded_clearance(record: Mapping[str, Any]) -> float:
    """The generator's ``camera_clearance`` of the data a checkpoint records (0: the version-1 scenes)."""
    from mvsmamba.checkpoints.records import recorded_data  # start-up time, as above

    return float(((recorded_data(record)[1].get("generator") or {}).get("camera_clearance")) or 0.0)


def write_into(path: Path, fusion: Mapping[str, Any]) -> None:
    """Put ``fusion`` into the native checkpoint's record (``record["fusion"]``), its content digest renewed, the
    file replaced atomically."""
    # start-up time: the command's --help loads none of this
    import torch

    from mvsmamba.checkpoints import RECORD_KEY, CheckpointError, read_checkpoint
    from mvsmamba.checkpoints.digest import stamp
    from mvsmamba.utils.atomic import atomic_path

    checkpoint = read_checkpoint(path, allow_pickle=True)
    if not isinstance(checkpoint.get(RECORD_KEY), dict):
        raise CheckpointError(f"{path}: not a native checkpoint with a record")
    checkpoint[RECORD_KEY]["fusion"] = dict(fusion)
    with atomic_path(path) as tmp:
        torch.save(stamp(checkpoint), tmp)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="mvsmamba-fusion-thresholds", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("checkpoint", help="a native checkpoint (a run's last.ckpt), or 'pretrained': the shipped "
                                           "one, whose sidecar then records the new size and SHA-256")
    parser.add_argument("--views", type=int, nargs="+", default=[2, 3, 4, 5], help="view counts to calibrate")
    parser.add_argument("--scenes", type=int, default=len(VALIDATION_SCENES), help="the first N validation scenes")
    parser.add_argument("--camera-clearance", type=float, default=None,
                        help="the generator's camera_clearance; None: the one the checkpoint's data options record")
    parser.add_argument("--data-dir", type=Path, default=Path("data/synthetic_transfer"),
                        help="where data=synthetic_transfer keeps its scenes (generated there when missing)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--write", action="store_true", help="write the thresholds into the checkpoint's record")
    args = parser.parse_args(argv)

    # start-up time: the command's --help loads none of this
    import torch

    from mvsmamba.checkpoints import RECORD_KEY, load_network, read_checkpoint
    from mvsmamba.models.confidence import RANKING_REFERENCE
    from mvsmamba.training.confidence_fit import fusion_record

    if RANKING_REFERENCE[0] not in args.views:
        parser.error(f"--views must include the reference, {RANKING_REFERENCE[0]}")

    torch.set_num_threads(args.threads)
    shipped = args.checkpoint == "pretrained"
    if shipped:
        from mvsmamba.pretrained import recorded_checkpoint  # start-up time, as above

        args.checkpoint = recorded_checkpoint()  # checked against its sidecar first
    args.checkpoint = Path(args.checkpoint)
    checkpoint = read_checkpoint(args.checkpoint, allow_pickle=True)
    clearance = args.camera_clearance
    if clearance is None:
        clearance = recorded_clearance(checkpoint.get(RECORD_KEY) or {})
    net = load_network(checkpoint)
    scenes = VALIDATION_SCENES[:args.scenes]
    values = {v: confidence_values(net, heldout_batches(args.data_dir, scenes, v, camera_clearance=clearance))
              ["emitted"] for v in args.views}
    fusion = fusion_record(values, scenes, clearance)
    print(json.dumps(fusion, indent=1))
    if args.write:
        write_into(args.checkpoint, fusion)
        print(f"written into {args.checkpoint}'s record")
        if shipped:
            from mvsmamba.pretrained import renew_sidecar  # start-up time, as above

            print(f"renewed {renew_sidecar({'fusion': dict(fusion)}, args.checkpoint.parent).name}")
    return fusion


def cli() -> int:
    main()
    return 0


if __name__ == "__main__":
    main()
