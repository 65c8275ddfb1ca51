"""Compare per-pixel confidences by how well they rank the depth errors, on held-out synthetic transfer scenes:
``mvsmamba-confidence --scenes 6 --threads 1`` (or ``python -m mvsmamba.tools.confidence``; the shipped network;
``--checkpoint X.ckpt`` for another). Per confidence of :data:`mvsmamba.models.confidence.CONFIDENCES`: the
sparsification curve, AUSE and the ratio rel. MAE(50 % most confident) / rel. MAE(all), per view ranked and pooled,
and with ``--thresholds`` the share of pixels a threshold keeps and how many of those are within 1 % of depth. Never
run on real calibrated photographs: they are how transfer is judged."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

#: the held-out test scenes of data=synthetic_transfer and the generator settings of conf/data/synthetic_transfer.yaml
TEST_SCENES = tuple(f"heldout_{i:04d}" for i in range(12, 36))
IMAGE_SIZES = ((128, 192), (192, 128), (128, 256), (128, 128))


def heldout_batches(parent: Path, scenes: Sequence[str], n_views: int = 5, camera_clearance: float = 0.0):
    """Yield (scene, batch of one sample) for every reference view of ``scenes`` (generated under ``parent`` as
    data=synthetic_transfer does, reused when there; ``camera_clearance`` the generator's: 0, the version-1
    scenes)."""
    # start-up time: the command's --help loads none of this
    from torch.utils.data import default_collate

    from mvsmamba.data.blendedmvs import BlendedMVSDataset
    from mvsmamba.synthetic.transfer import SyntheticTransfer

    folder = SyntheticTransfer(IMAGE_SIZES, camera_clearance=camera_clearance)(parent, list(scenes))
    dataset = BlendedMVSDataset(folder, list(scenes), split="test", n_views=n_views, image_size="per_scene")
    for index in range(len(dataset)):
        sample = dataset[index]
        yield sample["scan"], default_collate([sample])


def measure(net, batches, names: Sequence[str], thresholds: Sequence[float] = ()) -> dict[str, Any]:
    """Per confidence name: the pooled sparsification figures (as :class:`SparsificationMetric` gives them), per
    scene its own (``scenes``: ``ause``, ``top50_over_all``, ``mean_error`` %, ``pixels``: one extreme scene cannot
    hide in the pool), and per threshold the share of valid pixels whose confidence exceeds it (``kept``, %) and of those the
    share within 1 % of depth (``within_1pct``, %)."""
    # start-up time: the command's --help loads none of this
    import torch

    from mvsmamba.metrics.sparsification import (add_histograms, histograms, relative_error,
                                                 sparsification_from_histograms)
    from mvsmamba.models.confidence import CONFIDENCES

    nothing = histograms(*(torch.zeros(0),) * 4)  # the states of no pixel
    pooled = {name: nothing for name in names}  # histogram states, summed
    per_scene: dict[str, dict[str, Any]] = {name: {} for name in names}
    kept = {name: torch.zeros(len(thresholds), 2, dtype=torch.long) for name in names}
    valid_pixels = 0
    for scene, batch in batches:
        with torch.no_grad():
            outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        depth, gt, mask = outputs["depth"], batch["depth"]["stage4"], batch["mask"]["stage4"]
        good = relative_error(depth, gt, mask) < 1.0
        valid_pixels += int(good.numel())
        for name in names:
            confidence = CONFIDENCES[name](outputs)
            states = histograms(depth, gt, mask, confidence)  # once, for the pool and the scene
            pooled[name] = add_histograms(pooled[name], states)
            per_scene[name][scene] = add_histograms(per_scene[name].get(scene), states)
            values = confidence[mask > 0.5]
            for i, t in enumerate(thresholds):
                above = values > t
                kept[name][i] += torch.stack([above.sum(), (above & good).sum()])
    results = {}
    for name in names:
        results[name] = sparsification_from_histograms(*pooled[name])
        results[name]["scenes"] = {scene: {"ause": r["ause"], "top50_over_all": r["top50_over_all"],
                                           "mean_error": r["curve"][0], "pixels": r["pixels"]}
                                   for scene, r in ((scene, sparsification_from_histograms(*states))
                                                    for scene, states in per_scene[name].items())}
        results[name]["thresholds"] = {f"{t:g}": {"kept": 100.0 * int(k) / max(valid_pixels, 1),
                                                  "within_1pct": 100.0 * int(g) / max(int(k), 1)}
                                       for t, (k, g) in zip(thresholds, kept[name].tolist())}
    return results


def fusion_figures(fusion, views: Mapping[int, Any], pairs: Sequence[tuple[int, Sequence[int]]],
                   depths_gt: Mapping[int, Any], tolerance: float = 0.01) -> dict[str, float]:
    """What a fusion keeps of a scene with known depth, as a point-cloud accuracy and completeness at a distance of
    ``tolerance`` x depth: the visible surface is every view's pixels with true depth, back-projected; ``within``
    (%) is the share of fused points within that distance of the surface (of their nearest surface sample, whose
    depth sets the distance), ``coverage`` (%) the share of the surface with a fused point within it; ``points``.
    ``views`` {id: FusionView}, ``pairs`` [(reference, [sources])], ``depths_gt`` {id: (H, W) tensor, 0 =
    unknown}."""
    # start-up time: the command's --help loads none of this
    import numpy as np
    import torch
    from scipy.spatial import cKDTree

    from mvsmamba.fusion.consistency import backproject

    points, surface, surface_depth = [], [], []
    for ref, sources in pairs:
        view, gt = views[ref], depths_gt[ref].to(views[ref].depth)
        fused, mask = fusion.filter_reference(view, [views[s] for s in sources if s in views])
        points.append(backproject(fused, view.intrinsic, view.extrinsic)[mask].double().cpu().numpy())
        surface.append(backproject(gt, view.intrinsic, view.extrinsic)[gt > 0].double().cpu().numpy())
        surface_depth.append(gt[gt > 0].double().cpu().numpy())
    cloud, surface, surface_depth = np.concatenate(points), np.concatenate(surface), np.concatenate(surface_depth)
    within = covered = 0.0
    if len(cloud):
        reach = float(tolerance * surface_depth.max())
        distance, _ = cKDTree(cloud).query(surface, distance_upper_bound=reach)
        covered = float((distance < tolerance * surface_depth).mean())
        distance, nearest = cKDTree(surface).query(cloud, distance_upper_bound=reach)
        within = float((distance < tolerance * surface_depth[np.minimum(nearest, len(surface) - 1)]).mean())
    return {"points": int(len(cloud)), "within": 100.0 * within, "coverage": 100.0 * covered}


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="mvsmamba-confidence", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--checkpoint", default="pretrained", help="a native checkpoint, or the shipped network")
    parser.add_argument("--scenes", type=int, default=6, help="the first N of the 24 held-out test scenes")
    parser.add_argument("--first-scene", type=int, default=0, help="start at this test scene (0 = heldout_0012)")
    parser.add_argument("--views", type=int, default=5, help="views per sample (reference + sources)")
    parser.add_argument("--data-dir", type=Path, default=Path("data/synthetic_transfer"),
                        help="where data=synthetic_transfer keeps its scenes (generated there when missing)")
    parser.add_argument("--confidences", nargs="*", default=None, metavar="NAME",
                        help="which to compare: names of mvsmamba.models.confidence.CONFIDENCES (none given: all)")
    parser.add_argument("--thresholds", nargs="*", type=float, default=[], help="confidence thresholds to tabulate")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--output", type=Path, default=None, help="write the figures as JSON there")
    args = parser.parse_args(argv)
    scenes = TEST_SCENES[args.first_scene:args.first_scene + args.scenes]
    if not scenes:
        parser.error(f"no test scenes in [{args.first_scene}, {args.first_scene + args.scenes})")

    import torch  # start-up time: --help runs without torch and the network

    from mvsmamba.models.confidence import CONFIDENCES

    unknown = sorted(set(args.confidences or ()) - set(CONFIDENCES))
    if unknown:
        parser.error(f"--confidences: no confidence {', '.join(unknown)}; known: {', '.join(CONFIDENCES)}")
    names = args.confidences or list(CONFIDENCES)
    torch.set_num_threads(args.threads)
    if args.checkpoint == "pretrained":
        # start-up time: the command's --help loads none of this
        from mvsmamba.pretrained import load

        net = load(check=False)
    else:
        # start-up time: the command's --help loads none of this
        from mvsmamba.checkpoints import load_network

        net = load_network(args.checkpoint).eval()
    results = measure(net, heldout_batches(args.data_dir, scenes, args.views), names, args.thresholds)
    print(f"{len(scenes)} held-out scenes ({scenes[0]}..{scenes[-1]}), {args.views} views, {args.checkpoint}; "
          "rel. error (%) of the x % most confident pixels, per view ranked, pooled")
    print(f"{'confidence':<18} {'AUSE':>7} {'50/100':>7}  " + " ".join(f"{int(100 * f):>6}" for f in
                                                                        next(iter(results.values()))["fractions"]))
    for name, r in sorted(results.items(), key=lambda item: item[1]["ause"]):
        print(f"{name:<18} {r['ause']:7.3f} {r['top50_over_all']:7.3f}  " + " ".join(f"{c:6.2f}" for c in r["curve"]))
        over = sorted(scene for scene, figures in r["scenes"].items() if figures["top50_over_all"] > 1 / 3)
        print(f"{'':<18} scenes whose most confident half has over a third of their error: {len(over)} of "
              f"{len(r['scenes'])}{': ' + ', '.join(over) if over else ''}")
        for t, row in r["thresholds"].items():
            print(f"{'':<18} > {t}: keeps {row['kept']:.1f} % of pixels, {row['within_1pct']:.1f} % of them within 1 %")
    oracle = next(iter(results.values()))["oracle"]
    print(f"{'oracle':<18} {0:7.3f} {oracle[5] / oracle[0]:7.3f}  " + " ".join(f"{c:6.2f}" for c in oracle))
    if args.output is not None:
        args.output.write_text(json.dumps({"scenes": list(scenes), "views": args.views,
                                           "checkpoint": args.checkpoint, "results": results}, indent=1))
    return results


def cli() -> int:
    """The console script ``mvsmamba-confidence``: :func:`main` on the command line, exit status 0 once it is
    done."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
