"""Write what the test loop predicts in the MVSNet output layout that :mod:`mvsmamba.fusion.scan` reads
(its :func:`~mvsmamba.fusion.scan.view_paths` names the files).

Per scan folder under ``output_dir``: ``depth_est/{ref:08d}.pfm`` (depth, scene units) and ``.png`` (colour map with
a colour bar), ``confidence/{ref:08d}.pfm`` (final stage) and ``_stage1..3.pfm`` (earlier stages at full size, for
Tanks' confidence product) and ``.png``, ``cams/{ref:08d}_cam.txt`` (K at the depth map's resolution),
``images/{ref:08d}.jpg`` (the network's input image: the points' colours); :func:`write_scan_pairs` adds
``pair.txt`` (the data set's pair list restricted to the views written). Every file is written atomically.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import Callback

from mvsmamba.data.io import Camera, write_cam_file, write_image, write_pair_file, write_pfm
from mvsmamba.fusion.scan import CONFIDENCE_FILES, confidence_path, view_paths

#: the four stages' confidence files, coarsest first (the last stage's has no suffix)
STAGE_SUFFIXES = CONFIDENCE_FILES["stage_product"]


def is_written(scan_dir: str | Path, ref: int) -> bool:
    """Whether an earlier run already wrote view ``ref`` (the files fusion needs)."""
    paths = view_paths(scan_dir, ref)
    return all(paths[k].is_file() for k in ("depth", "confidence", "cam", "image"))


class PredictionWriter(Callback):
    """Writes depth, confidence, cameras and images of every test sample under ``output_dir/{scan}``.

    png: also write colour-mapped PNGs of depth and confidence (with colour bars).
    ``written``: {scan: set of reference ids} written by this run.
    """

    def __init__(self, output_dir: str | Path, png: bool = True):
        self.output_dir = Path(output_dir)
        self.png = bool(png)
        self.written: dict[str, set[int]] = {}

    def scan_dir(self, scan: str) -> Path:
        return self.output_dir / scan

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.written = {}

    def on_test_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: dict,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        depth = outputs["depth"].detach().float().cpu().numpy()
        stages = outputs["confidence_stages"].detach().float().cpu().numpy()
        extrinsics = batch["proj_matrices"]["stage4"][:, 0, 0].double().cpu().numpy()
        intrinsics = batch["proj_matrices"]["stage4"][:, 0, 1, :3, :3].double().cpu().numpy()
        ranges = batch["depth_values"].double().cpu().numpy()
        images = batch["imgs"][:, 0].permute(0, 2, 3, 1).float().cpu().numpy()
        for i, (scan, ref) in enumerate(zip(batch["scan"], batch["ref_view"].tolist())):
            paths = view_paths(self.scan_dir(scan), int(ref))
            write_pfm(paths["depth"], depth[i])
            for suffix, confidence in zip(STAGE_SUFFIXES, stages[i]):
                write_pfm(confidence_path(self.scan_dir(scan), int(ref), suffix), confidence)
            lo, hi = float(ranges[i, 0]), float(ranges[i, -1])
            write_cam_file(paths["cam"], Camera(extrinsics[i], intrinsics[i], lo, (hi - lo) / 192, 192, hi))
            write_image(paths["image"], images[i])
            if self.png:
                from mvsmamba.visualization import save_confidence_png, save_depth_png

                save_depth_png(paths["depth_png"], depth[i], depth_range=(lo, hi))
                save_confidence_png(paths["confidence_png"], stages[i, -1])
            self.written.setdefault(scan, set()).add(int(ref))


def write_scan_pairs(scan_dir: Path, pairs: list[tuple[int, list[tuple[int, float]]]]) -> Path:
    """pair.txt of a prediction folder: the references written (by this run or earlier ones), each with its sources
    that were written too."""
    done = {ref for ref, _ in pairs if is_written(scan_dir, ref)}
    kept = [(ref, [(s, score) for s, score in sources if s in done]) for ref, sources in pairs if ref in done]
    path = scan_dir / "pair.txt"
    write_pair_file(path, kept)
    return path


__all__ = ["PredictionWriter", "is_written", "write_scan_pairs"]
