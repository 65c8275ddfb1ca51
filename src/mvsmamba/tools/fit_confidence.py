"""Fit a checkpoint's learned confidence head, the network frozen, and calibrate its fusion thresholds:
``mvsmamba-fit-confidence CKPT --output FITTED.ckpt`` (``pretrained --write``: the shipped checkpoint, in place,
its sidecar renewed).

The head (:class:`mvsmamba.models.confidence_head.LearnedConfidence`) learns, per pixel, the network's relative
depth error from :data:`~mvsmamba.models.confidence_head.FEATURE_NAMES`, on generated scenes of the *training*
setting that training never drew (``train_0400`` on: training reads ``train_0000``-``0399``), at several view
counts, and on photographed planes (:func:`mvsmamba.synthetic.photo_plane.plane_batches`: packaged photographs
that no fusion test textures, tilted other than the tests' planes), whose sub-percent errors are the ones a photo
fusion sorts. The held-out scenes stay for judging it: the fusion thresholds are calibrated on the validation scenes
(at every view count, the share of pixels that the training-free confidence keeps above 0.5 at 5 views: the head
changes which pixels fusion keeps, not how many), the figures in docs/confidence.md come from the test scenes. Never run it
on real calibrated photographs.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

#: the first scene of the training setting that training never reads (conf/data/synthetic_transfer.yaml draws
#: train_0000 ... train_0399)
FIRST_UNSEEN_TRAIN_SCENE = 400
#: the planes' photographs: packaged ones that neither the photographed-plane tests (astronaut, coffee) nor the
#: COLMAP scene's texture bank (astronaut, chelsea, coffee, camera) use; never a calibrated stereo pair
PLANE_PHOTOS = ("skimage:coins.png", "skimage:gravel.png", "skimage:grass.png", "skimage:page.png",
                "skimage:ihc.png", "skimage:retina.jpg", "matplotlib:grace_hopper.jpg")
#: the planes' tilts (degrees); the tests' planes are tilted by 30
PLANE_TILTS = (20.0, 40.0)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="mvsmamba-fit-confidence", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("checkpoint", help="a native checkpoint (a run's last.ckpt), or 'pretrained'")
    parser.add_argument("--output", type=Path, default=None, help="where to write the fitted checkpoint")
    parser.add_argument("--write", action="store_true",
                        help="with 'pretrained': replace the shipped checkpoint and renew its sidecar")
    parser.add_argument("--scenes", type=int, default=24, help="unseen training-setting scenes to fit on")
    parser.add_argument("--views", type=int, nargs="+", default=[2, 3, 5], help="view counts to fit on")
    parser.add_argument("--pixels-per-view", type=int, default=8192, help="pixels drawn from each view")
    parser.add_argument("--plane-photos", nargs="*", default=list(PLANE_PHOTOS),
                        help="packaged photographs to fit on as tilted planes (none: synthetic scenes only)")
    parser.add_argument("--plane-tilts", type=float, nargs="+", default=list(PLANE_TILTS),
                        help="the planes' tilts, degrees")
    parser.add_argument("--plane-size", type=int, nargs=2, default=[256, 320], metavar=("H", "W"),
                        help="the planes' image size")
    parser.add_argument("--plane-pixels-per-view", type=int, default=2048, help="pixels drawn from each plane view")
    parser.add_argument("--steps", type=int, default=3000, help="optimiser steps")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pixel draw, the batches and the weights")
    parser.add_argument("--calibration-views", type=int, nargs="+", default=[2, 3, 4, 5],
                        help="view counts whose fusion thresholds are calibrated (validation scenes)")
    parser.add_argument("--validation-scenes", type=int, default=12,
                        help="the first N validation scenes the thresholds are calibrated on")
    parser.add_argument("--data-dir", type=Path, default=Path("data/synthetic_transfer"),
                        help="where data=synthetic_transfer keeps its scenes (generated there when missing)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    shipped = args.checkpoint == "pretrained"
    if not ((shipped and args.write and args.output is None) or (not args.write and args.output is not None)):
        parser.error("give --output FITTED.ckpt, or 'pretrained --write' to replace the shipped checkpoint")

    # start-up time: the command's --help loads none of this
    import torch

    from mvsmamba.checkpoints import RECORD_KEY, load_network, read_checkpoint
    from mvsmamba.models.confidence import RANKING_REFERENCE
    from mvsmamba.models.confidence_head import FEATURE_NAMES, LEARNED_HEAD, LearnedConfidence
    from mvsmamba.synthetic.photo_plane import plane_batches
    from mvsmamba.tools.confidence import heldout_batches
    from mvsmamba.runs.record import environment
    from mvsmamba.tools.fusion_thresholds import VALIDATION_SCENES, confidence_values, recorded_clearance
    from mvsmamba.training.confidence_fit import collect, fit_head, fusion_record, head_reference, with_head
    from mvsmamba.utils.atomic import atomic_path
    from mvsmamba.utils.resolvers import scene_names
    from mvsmamba.utils.stages import SIZE_MULTIPLE

    if any(side % SIZE_MULTIPLE for side in args.plane_size):
        parser.error(f"--plane-size {args.plane_size[0]} {args.plane_size[1]}: each side a multiple of {SIZE_MULTIPLE}")
    if RANKING_REFERENCE[0] not in args.calibration_views:
        parser.error(f"--calibration-views must include the reference, {RANKING_REFERENCE[0]}")
    torch.set_num_threads(args.threads)
    made_by = {"command": " ".join(["mvsmamba-fit-confidence", *(argv if argv is not None else sys.argv[1:])]),
               **{k: v for k, v in environment().items() if k in ("git_commit", "git_dirty", "torch", "devices",
                                                                  "cpu_threads")}}
    if shipped:
        from mvsmamba.pretrained import recorded_checkpoint  # start-up time, as above

        source = recorded_checkpoint()
    else:
        source = Path(args.checkpoint)
    checkpoint = read_checkpoint(source, allow_pickle=True)
    record = checkpoint.get(RECORD_KEY) or {}
    clearance = recorded_clearance(record)
    net = load_network(checkpoint)
    scenes = scene_names("train", args.scenes, FIRST_UNSEEN_TRAIN_SCENE)
    # what the head learns from: (label, batches at V views, pixels per view, seed offset of the pixel draw)
    sources = [("scenes", lambda v: heldout_batches(args.data_dir, scenes, v, camera_clearance=clearance),
                args.pixels_per_view, 0)]
    if args.plane_photos:
        sources.append(("planes", lambda v: plane_batches(args.plane_photos, v, tuple(args.plane_size),
                                                          args.plane_tilts), args.plane_pixels_per_view, 100))
    start = time.perf_counter()
    features, errors, pixels = [], [], {}
    for label, batches, per_view, offset in sources:
        for views in args.views:
            rows, error, _ = collect(net, batches(views), per_view, seed=args.seed + offset + views)
            features.append(rows)
            errors.append(error)
            pixels[label] = pixels.get(label, 0) + len(rows)
            print(f"{views} views, {label}: {len(rows):,} pixels, median error {float(error.median()):.2f} %",
                  flush=True)
    head = LearnedConfidence()
    fit = fit_head(head, torch.cat(features), torch.cat(errors), steps=args.steps, seed=args.seed)
    planes = {"photos": list(args.plane_photos), "tilts": list(args.plane_tilts), "size": list(args.plane_size),
              "pixels": pixels["planes"], "pixels_per_view": args.plane_pixels_per_view} if args.plane_photos else None
    fit.update({"blend": round(float(head.blend), 4), "scenes": f"{scenes[0]}..{scenes[-1]}",
                "camera_clearance": clearance, "views": list(args.views), "planes": planes,
                "pixels": int(sum(len(f) for f in features)), "pixels_per_view": args.pixels_per_view,
                "steps": args.steps, "seed": args.seed, "features": list(FEATURE_NAMES),
                "fit_time_s": round(time.perf_counter() - start, 1), "made_by": made_by})
    print(f"fitted: L1 of log(1 + error %) {fit['first_loss']} -> {fit['last_loss']} ({fit['fit_time_s']} s)")
    net.ranking_confidence, net.confidence_head = LEARNED_HEAD, head
    validation = VALIDATION_SCENES[:max(1, args.validation_scenes)]
    values = {v: confidence_values(net, heldout_batches(args.data_dir, validation, v, camera_clearance=clearance),
                                   ("emitted", "deviation_flatness")) for v in args.calibration_views}
    emitted = {v: found["emitted"] for v, found in values.items()}
    reference = head_reference(emitted, {v: found["deviation_flatness"] for v, found in values.items()})
    fusion = fusion_record(emitted, validation, clearance, reference,
                           kept_as=f"deviation_flatness > {RANKING_REFERENCE[1]:g}")
    print("fusion thresholds:", json.dumps(fusion["thresholds"]))
    fitted = with_head(checkpoint, head, fit, fusion)
    target = source if args.write else args.output  # 'pretrained --output X' leaves the shipped file alone
    with atomic_path(target) as tmp:
        torch.save(fitted, tmp)
    print(f"wrote {target}")
    if args.write:
        from mvsmamba.pretrained import renew_sidecar  # start-up time, as above

        updates = {"fusion": dict(fusion), "confidence_head": dict(fit)}
        print(f"renewed {renew_sidecar(updates, target.parent).name}")
    return {"confidence_head": fit, "fusion": fusion, "path": str(target)}


def cli() -> int:
    main()
    return 0


if __name__ == "__main__":
    main()
