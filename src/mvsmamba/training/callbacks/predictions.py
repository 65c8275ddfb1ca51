"""Write what the test loop predicts into prediction folders (layout, names and readers:
:mod:`mvsmamba.data.predictions`), with what produced every view.

Samples that carry ``image_name`` (photos, COLMAP scenes) are named by the photo's stem instead of ``{ref:08d}``
(``views.json``); samples that carry ``image_size`` (a photo padded to the network's size) are cropped back to it:
maps, image and cameras at the photo's size at the network's scale (the padding is at the right and bottom, so K
holds as it is).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Sequence

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback

from mvsmamba.data.colmap import photo_stem
from mvsmamba.data.io import Camera
from mvsmamba.data.predictions import write_view, write_view_record, write_view_stems
from mvsmamba.evaluation.view_reliability import judge, view_figures
from mvsmamba.metrics import view_sums

log = logging.getLogger(__name__)


class PredictionWriter(Callback):
    """Writes depth, confidence, cameras, images and the view's record of every test sample under
    ``output_dir/{scan}``.

    png: also write colour-mapped PNGs of depth and confidence (with colour bars). producer: the id of what
    produces the maps (:func:`claim_output_dir`). thresholds: the precision thresholds of the per-view sums.
    ``written``: {scan: set of reference ids} written by this run; ``seconds``: the test loop's wall time. Views
    named after photos log a line each (``depth 3/10: IMG_5``), for the log file where no progress bar shows.
    reliability_threshold: the ranking-confidence threshold fusion will apply; with it, every view with few
    pixels above it is named in a warning with its cause (:mod:`mvsmamba.evaluation.view_reliability`) and kept in
    ``unreliable`` {"scan/view": {"scan", "line", "figures"}} (view: the photo's name, else the 8-digit id; scenes of
    one run may hold photos of the same name).
    """

    def __init__(self, output_dir: str | Path, png: bool = True, producer: str = "",
                 thresholds: Sequence[float] = (1.0, 2.0, 4.0), reliability_threshold: float | None = None):
        self.output_dir = Path(output_dir)
        self.png = bool(png)
        self.producer = producer
        self.thresholds = tuple(thresholds)
        self.reliability_threshold = reliability_threshold
        self.unreliable: dict[str, dict] = {}
        self.written: dict[str, set[int]] = {}
        self.seconds: float | None = None
        self._start = 0.0

    def scan_dir(self, scan: str) -> Path:
        return self.output_dir / scan

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.written, self.unreliable, self._start = {}, {}, time.perf_counter()

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.seconds = time.perf_counter() - self._start

    def on_test_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: dict,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        depth = outputs["depth"].detach().float().cpu()
        stages = outputs["confidence_stages"].detach().float().cpu().numpy()
        ranking = outputs.get("ranking_confidence")
        ranking = ranking.detach().float().cpu().numpy() if ranking is not None else None
        extrinsics = batch["proj_matrices"]["stage4"][:, 0, 0].double().cpu().numpy()
        intrinsics = batch["proj_matrices"]["stage4"][:, 0, 1, :3, :3].double().cpu().numpy()
        ranges = batch["depth_values"].double().cpu().numpy()
        images = batch["imgs"][:, 0].permute(0, 2, 3, 1).float().cpu().numpy()
        for i, (scan, ref) in enumerate(zip(batch["scan"], batch["ref_view"].tolist())):
            scan_dir, ref = self.scan_dir(scan), int(ref)
            if "image_name" in batch:  # named after the photo, before any of its files is written
                write_view_stems(scan_dir, {ref: photo_stem(batch["image_name"][i])})
                done = sum(map(len, self.written.values())) + 1
                total = int(sum(trainer.num_test_batches)) * len(batch["scan"])
                log.info("depth %d/%d: %s (%.1f s)", done, total, batch["image_name"][i],
                         time.perf_counter() - self._start)
            h, w = (int(v) for v in batch["image_size"][i]) if "image_size" in batch else depth.shape[1:]
            view_depth, view_stages = depth[i, :h, :w].numpy(), stages[i, :, :h, :w]
            lo, hi = float(ranges[i, 0]), float(ranges[i, -1])
            paths = write_view(scan_dir, ref, view_depth, view_stages,
                               Camera(extrinsics[i], intrinsics[i], lo, (hi - lo) / 192, 192, hi),
                               images[i, :h, :w], ranking[i, :h, :w] if ranking is not None else None)
            if self.reliability_threshold is not None and ranking is not None:
                name = f"{scan}/{batch['image_name'][i] if 'image_name' in batch else f'{ref:08d}'}"
                self._judge(name, scan, batch, i, images[i, :h, :w], view_depth, ranking[i, :h, :w], (lo, hi))
            if self.png:
                from mvsmamba.visualization import depth_to_rgb, save_confidence_png  # matplotlib: for PNGs only
                from mvsmamba.visualization.colormaps import save_png  # matplotlib: for PNGs only

                unit = batch["depth_unit"][i] if "depth_unit" in batch else "mm"
                save_png(paths["depth_png"], depth_to_rgb(view_depth, (lo, hi), label=f"depth ({unit})"))
                save_confidence_png(paths["confidence_png"], view_stages[-1])
            sums = None
            if "depth_gt" in outputs:
                sums = view_sums(depth[i], outputs["depth_gt"][i].detach().cpu(), outputs["mask"][i].detach().cpu(),
                                 self.thresholds)
            write_view_record(scan_dir, ref, self.producer, sums)
            self.written.setdefault(scan, set()).add(ref)

    def _judge(self, name: str, scan: str, batch: dict, i: int, image, depth, confidence, depth_range) -> None:
        projections = batch["proj_matrices"]["stage4"][i].double().cpu()  # (V, 2, 4, 4)
        size = tuple(batch["imgs"].shape[-2:])
        sources = [(projections[v, 1, :3, :3], projections[v, 0], size) for v in range(1, len(projections))]
        figures = view_figures(torch.from_numpy(image), torch.from_numpy(depth), torch.from_numpy(confidence),
                               self.reliability_threshold, depth_range, projections[0, 1, :3, :3], projections[0, 0],
                               sources)
        verdict = judge(figures)
        if not verdict.reliable:
            log.warning(verdict.line(name))
            self.unreliable[name] = {"scan": scan, "line": verdict.line(name), "figures": figures}


__all__ = ["PredictionWriter"]
