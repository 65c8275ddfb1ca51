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
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

#: the first scene of the training setting that training never reads (conf/data/synthetic_transfer.yaml draws
#: train_0000 ... train_0399)
FIRST_UNSEEN_TRAIN_SCENE = 400
#: the planes' photographs: packaged ones that neither the photographed-plane tests (astronaut, coffee) nor the
#: COLMAP scene's texture bank (astronaut, chelsea, coffee, camera) use; never a calibrated stereo pair
PLANE_PHOTOS = ("skimage:coins.png", "skimage:gravel.png", "skimage:grass.png", "skimage:page.png",
                "skimage:ihc.png", "skimage:retina.jpg", "matplotlib:grace_hopper.jpg")
#: the planes' tilts (degrees); the tests' planes are tilted by 30
PLANE_TILTS = (20.0, 40.0)


def collect(net, batches: Iterable[tuple[str, Mapping[str, Any]]], pixels_per_view: int, seed: int = 0):
    """(features (N, F) float32, errors (N,) %): the head's features and the network's relative depth error at up
    to ``pixels_per_view`` valid pixels of every view of ``batches`` ((scene, batch of one sample) pairs), drawn
    with ``seed``."""
    import torch  # start-up time: the command's --help loads none of this

    from mvsmamba.models.confidence_head import confidence_features

    generator = torch.Generator().manual_seed(seed)
    features, errors = [], []
    for _, batch in batches:
        with torch.no_grad():
            outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
            table = confidence_features(outputs, batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        valid = batch["mask"]["stage4"] > 0.5
        gt = batch["depth"]["stage4"]
        error = 100.0 * (outputs["depth"] - gt).abs() / gt.clamp_min(1e-12)
        rows, error = table[valid], error[valid].float()
        keep = torch.randperm(len(rows), generator=generator)[:pixels_per_view]
        features.append(rows[keep])
        errors.append(error[keep])
    return torch.cat(features), torch.cat(errors)


def fit_head(head, features, errors, steps: int = 3000, batch_size: int = 8192, lr: float = 3e-3,
             seed: int = 0) -> dict[str, float]:
    """Fit ``head`` (a :class:`LearnedConfidence`) in place to the median of log(1 + error %): L1 loss, Adam at
    ``lr`` with a cosine decay, ``steps`` batches of ``batch_size`` rows drawn with ``seed``; its standardisation
    is the rows' mean and spread. Returns the first and last batches' losses and the loss over all rows."""
    import torch  # start-up time, as above

    from mvsmamba.models.confidence_head import target_log_error

    if len(features) == 0:
        raise ValueError("no pixels to fit the confidence head to")
    target = target_log_error(errors.float())
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad(), torch.random.fork_rng():
        head.feature_mean.copy_(features.mean(0))
        head.feature_std.copy_(features.std(0).clamp_min(1e-6))
        torch.manual_seed(seed)
        for layer in head.mlp:
            if hasattr(layer, "reset_parameters"):
                layer.reset_parameters()
    head.mlp.requires_grad_(True)
    optimizer = torch.optim.Adam(head.mlp.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    losses = []
    with torch.enable_grad():
        for _ in range(steps):
            rows = torch.randint(len(features), (batch_size,), generator=generator)
            loss = (head.log_error(features[rows]) - target[rows]).abs().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(float(loss.detach()))
    head.mlp.requires_grad_(False)
    with torch.no_grad():
        overall = float((head.log_error(features) - target).abs().mean())
        head.fitted.fill_(True)
    return {"first_loss": round(losses[0], 4), "last_loss": round(losses[-1], 4), "loss": round(overall, 4)}


def with_head(checkpoint: Mapping[str, Any], head, fit: Mapping[str, Any],
              fusion: Mapping[str, Any] | None) -> dict[str, Any]:
    """A copy of the native ``checkpoint`` whose network emits ``head``'s confidence: its weights under
    ``net.confidence_head.``, ``network.net.ranking_confidence`` = "learned_head", the fit in
    ``record["confidence_head"]``, ``fusion`` (None: none) in ``record["fusion"]``, the content digest renewed."""
    from mvsmamba.checkpoints import RECORD_KEY  # start-up time, as above
    from mvsmamba.checkpoints.digest import stamp
    from mvsmamba.models.confidence_head import LEARNED_HEAD

    state = {k: v for k, v in checkpoint["state_dict"].items() if not k.startswith("net.confidence_head.")}
    state.update({f"net.confidence_head.{k}": v.detach().clone() for k, v in head.state_dict().items()})
    record = copy.deepcopy(dict(checkpoint[RECORD_KEY]))
    record.pop("fusion", None)
    record["network"]["net"]["ranking_confidence"] = LEARNED_HEAD
    record["confidence_head"] = dict(fit)
    if fusion is not None:
        record["fusion"] = dict(fusion)
    return stamp({**checkpoint, "state_dict": state, RECORD_KEY: record})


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
    from mvsmamba.tools.fusion_thresholds import (VALIDATION_SCENES, confidence_values, fusion_record,
                                                  recorded_clearance)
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
            rows, error = collect(net, batches(views), per_view, seed=args.seed + offset + views)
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
    reference_views, reference_threshold = RANKING_REFERENCE
    kept = float((values[reference_views]["deviation_flatness"] > reference_threshold).double().mean())
    emitted = {v: found["emitted"] for v, found in values.items()}
    head_threshold = round(float(torch.quantile(emitted[reference_views].float(), 1.0 - kept)), 4)
    fusion = fusion_record(emitted, validation, clearance, (reference_views, head_threshold),
                           kept_as=f"deviation_flatness > {reference_threshold:g}")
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
