"""The network against classical stereo (OpenCV's StereoSGBM) on the rectified pairs of held-out transfer scenes:
``mvsmamba-stereo-baseline --scenes heldout_0012-0035 --rig stereo --threads 2`` (the shipped network;
``--checkpoint X.ckpt`` for another).

For every reference view of each scene whose cameras stand in ``--rig``, the pair is the reference and its best
source (pair.txt order) whose baseline is mostly horizontal; SGBM matches the pair after rectification
(:func:`mvsmamba.evaluation.stereo_baseline.stereo_depth`), the network sees the same two views. Both are scored on
the same pixels: the ground truth's AND SGBM's valid ones ("at SGBM's coverage"); the network also on as many of
its own most confident pixels (its ``ranking_confidence``) per pair as SGBM covers, and on all of the ground
truth's. Writes a JSON record (``--out``) with the command, commit, machine and per-scene figures. Never run it to
tune on real calibrated photographs: they are how transfer is judged.
"""
from __future__ import annotations

import argparse
import json
import platform
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

#: the generator settings of conf/data/synthetic_transfer.yaml (the shipped network's test data)
IMAGE_SIZES = ((128, 192), (192, 128), (128, 256), (128, 128))
#: a source counts as horizontal when its offset along x is at least this many times its y and z offsets
HORIZONTAL = 2.0
METHODS = ("network", "sgbm", "network_all")


def scene_range(text: str) -> list[str]:
    """``heldout_0012-0035`` -> heldout_0012 ... heldout_0035; a comma list of names is taken as it is."""
    match = re.fullmatch(r"([a-z]+)_(\d+)-(\d+)", text)
    if match:
        prefix, first, last = match.group(1), int(match.group(2)), int(match.group(3))
        return [f"{prefix}_{i:04d}" for i in range(first, last + 1)]
    return [name for name in text.split(",") if name]


def horizontal_source(sample: dict) -> int | None:
    """Index (into the sample's views) of the first source whose centre, in the reference's frame, lies mostly
    along x; None when none does."""
    E = sample["proj_matrices"]["stage4"][:, 0].double().numpy()
    for j in range(1, E.shape[0]):
        centre = -E[j, :3, :3].T @ E[j, :3, 3]
        offset = E[0, :3, :3] @ centre + E[0, :3, 3]
        if abs(offset[0]) >= HORIZONTAL * max(abs(offset[1]), abs(offset[2])):
            return j
    return None


def _pair_inputs(sample: dict, j: int):
    proj = sample["proj_matrices"]["stage4"].double().numpy()
    images = sample["imgs"].permute(0, 2, 3, 1).numpy()
    near, far = (float(v) for v in sample["depth_values"])
    return images[0], images[j], proj[0, 1, :3, :3], proj[j, 1, :3, :3], proj[0, 0], proj[j, 0], (near, far)


def compare(net, folders: dict[str, Path], scenes: Sequence[str]) -> dict[str, Any]:
    """Per scene and pooled: each method's :func:`coverage_metrics`, SGBM's coverage (% of the ground truth's
    pixels) and the pairs used."""
    # start-up time: the command's --help loads none of this
    import torch
    from torch.utils.data import default_collate

    from mvsmamba.data.blendedmvs import BlendedMVSDataset
    from mvsmamba.evaluation.stereo_baseline import coverage_metrics, most_confident, stereo_depth

    pooled: dict[str, list] = {"gt": [], "mask": [], "valid": [], "confident": [], "network": [], "sgbm": []}
    per_scene, pairs = {}, []
    for scene in scenes:
        dataset = BlendedMVSDataset(folders[scene], [scene], split="test", n_views=8, image_size="per_scene")
        arrays: dict[str, list] = {key: [] for key in pooled}
        for index in range(len(dataset)):
            sample = dataset[index]
            j = horizontal_source(sample)
            if j is None:
                continue
            pairs.append([scene, int(sample["ref_view"]), int(sample["src_views"][j - 1])])
            sgbm, valid = stereo_depth(*_pair_inputs(sample, j))
            views = [0, j]
            batch = default_collate([{"imgs": sample["imgs"][views], "depth_values": sample["depth_values"],
                                      "proj_matrices": {k: v[views] for k, v in sample["proj_matrices"].items()}}])
            with torch.no_grad():
                outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
            depth, mask = outputs["depth"][0].numpy(), sample["mask"]["stage4"].numpy() > 0.5
            # as many of the network's own most confident pixels as SGBM covers in this pair
            confident = most_confident(outputs["ranking_confidence"][0].numpy(), mask, int((mask & valid).sum()))
            for key, value in (("gt", sample["depth"]["stage4"].numpy()), ("mask", mask), ("valid", valid),
                               ("confident", confident), ("network", depth), ("sgbm", sgbm)):
                arrays[key].append(value.ravel())
        if not arrays["gt"]:
            continue
        joined = {key: np.concatenate(value) for key, value in arrays.items()}
        per_scene[scene] = _figures(joined, coverage_metrics)
        for key in pooled:
            pooled[key].append(joined[key])
    if not per_scene:
        return {"scenes": {}, "pooled": {}, "pairs": []}
    return {"pooled": _figures({k: np.concatenate(v) for k, v in pooled.items()}, coverage_metrics),
            "scenes": per_scene, "pairs": pairs}


def _figures(arrays: dict[str, np.ndarray], coverage_metrics) -> dict[str, Any]:
    mask, covered = arrays["mask"], arrays["mask"] & arrays["valid"]
    return {"sgbm_coverage_pct": float(100.0 * covered.sum() / max(mask.sum(), 1)),
            "network": coverage_metrics(arrays["network"], arrays["gt"], covered),
            "sgbm": coverage_metrics(arrays["sgbm"], arrays["gt"], covered),
            "network_confident": coverage_metrics(arrays["network"], arrays["gt"], arrays["confident"]),
            "network_all": coverage_metrics(arrays["network"], arrays["gt"], mask)}


def _scene_folders(parent: Path, scenes: Sequence[str], clearance: float, rig: str | None) -> dict[str, Path]:
    """The folder of each scene whose rig is ``rig`` (generated as data=synthetic_transfer does, reused)."""
    # start-up time: the command's --help loads none of this
    from mvsmamba.synthetic.transfer import SyntheticTransfer, make_transfer_scene

    generator = SyntheticTransfer(IMAGE_SIZES, camera_clearance=clearance)
    chosen = [s for s in scenes if rig is None or make_transfer_scene(s, generator.seed, IMAGE_SIZES,
                                                                      generator.n_views, clearance).rig == rig]
    folders = {}
    for scene in chosen:
        folder = generator.folder(parent, [scene])  # a complete set that holds the scene serves it
        folders[scene] = folder if generator.is_complete(folder) else generator(parent, [scene])
    return folders


def table(figures: dict[str, Any]) -> str:
    """The pooled figures as a markdown table."""
    pooled = figures["pooled"]
    rows = ["| method | pixels | MAE | rel. MAE (%) | median rel. error (%) | prec 1 % | prec 2 % |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    names = {"sgbm": "StereoSGBM", "network": "network, at SGBM's coverage",
             "network_confident": "network, its most confident pixels, as many as SGBM's",
             "network_all": "network, all pixels"}
    for method in names:
        m = pooled[method]
        rows.append(f"| {names[method]} | {m['pixels']:,} | {m['mae']:.2f} | {m['rel_mae']:.2f} | {m['median_rel']:.2f} | "
                    f"{m['prec_1pct']:.2f} | {m['prec_2pct']:.2f} |")
    return "\n".join(rows) + f"\n\nSGBM's coverage: {pooled['sgbm_coverage_pct']:.1f} % of the ground truth's pixels"


def _machine() -> str:
    try:
        names = [line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                 if line.startswith("model name")]
        return f"{names[0]} ({len(names)} cores)" if names else platform.processor()
    except OSError:
        return platform.processor()


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mvsmamba-stereo-baseline", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--scenes", default="heldout_0012-0035", help="heldout_0012-0035 or a comma list")
    parser.add_argument("--rig", default="stereo", help="only scenes of this rig (stereo, orbit, free; 'any': all)")
    parser.add_argument("--checkpoint", default="pretrained", help="'pretrained' (the shipped network) or a .ckpt")
    parser.add_argument("--data-dir", default="data/synthetic_transfer", help="where the scenes are generated")
    parser.add_argument("--camera-clearance", type=float, default=0.0,
                        help="the generator's camera clearance (0: the shipped data)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", default=None, help="write the JSON record here")
    args = parser.parse_args(argv)

    import torch  # start-up time: --help runs without torch and the network

    from mvsmamba.data.io import MVSDataError

    torch.set_num_threads(max(1, args.threads))
    started = time.time()
    try:
        if args.checkpoint == "pretrained":
            # start-up time: the command's --help loads none of this
            from mvsmamba.pretrained import load

            net = load()
        else:
            # start-up time: the command's --help loads none of this
            from mvsmamba.checkpoints import load_network

            net = load_network(args.checkpoint).eval()
        scenes = scene_range(args.scenes)
        folders = _scene_folders(Path(args.data_dir), scenes, args.camera_clearance,
                                 None if args.rig == "any" else args.rig)
        figures = compare(net, folders, list(folders))
    except (MVSDataError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    if not figures["pooled"]:
        print(f"error: no scene of {args.scenes} has a {args.rig} rig with a horizontal pair", file=sys.stderr)
        return 1
    record = {"command": "mvsmamba-stereo-baseline " + " ".join(sys.argv[1:] if argv is None else argv),
              "commit": _commit(), "machine": _machine(), "threads": args.threads, "checkpoint": args.checkpoint,
              "scenes": list(folders), "seconds": round(time.time() - started, 1), **figures}
    print(table(figures))
    print(f"{len(figures['pairs'])} pairs of {len(figures['scenes'])} scenes ({', '.join(figures['scenes'])})")
    if args.out:
        Path(args.out).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
