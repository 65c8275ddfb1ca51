"""Validation image panels (reference, prediction, ground truth, |error|, confidence, ranking confidence and the
sample's sparsification curves) for loggers that show images."""
from __future__ import annotations

import lightning as L

from mvsmamba.metrics import sparsification
from mvsmamba.training.loggers import image_loggers, log_images
from mvsmamba.visualization import depth_panel

#: what a validation step returns, per sample (B, H, W); depth_gt/mask are absent on sets without ground truth
PANEL_OUTPUTS = ("depth", "depth_gt", "mask", "confidence", "ranking_confidence")
#: the confidences whose sparsification curve a panel plots: output key -> name in the legend
CURVES = {"ranking_confidence": "ranking", "confidence": "paper (last stage)"}


class ImagePanelCallback(L.Callback):
    """Logs one panel per sample for the first ``n_samples`` validation samples every ``every_n_epochs`` epochs.

    Prediction and ground truth share one colour scale (the ground truth's range); the |error| map goes from 0 to
    ``max_error`` mm (default: the 95th percentile of the sample's errors). Without an image-capable logger (CSV
    only) it does nothing, not even copy tensors. Rank 0 only: its first samples.
    """

    def __init__(self, n_samples: int = 4, every_n_epochs: int = 1, max_error: float | None = None,
                 key: str = "val/panels"):
        self.n_samples = int(n_samples)
        self.every_n_epochs = max(1, int(every_n_epochs))
        self.max_error = max_error
        self.key = key
        self.samples: list[dict] = []

    def _active(self, trainer: L.Trainer) -> bool:
        return (not trainer.sanity_checking and trainer.is_global_zero and self.n_samples > 0
                and trainer.current_epoch % self.every_n_epochs == 0 and bool(image_loggers(trainer.loggers)))

    def on_validation_epoch_start(self, trainer, pl_module):
        self.samples = []

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if len(self.samples) >= self.n_samples or not outputs or not self._active(trainer):
            return
        scans, refs = batch.get("scan"), batch.get("ref_view")
        for i in range(min(batch["imgs"].shape[0], self.n_samples - len(self.samples))):
            sample = {k: outputs[k][i].detach().float().cpu() for k in PANEL_OUTPUTS if k in outputs}
            sample["image"] = batch["imgs"][i, 0].detach().float().cpu()
            sample["caption"] = f"{scans[i]} ref {int(refs[i])}" if scans is not None and refs is not None else str(i)
            self.samples.append(sample)

    @staticmethod
    def _curves(sample: dict) -> dict | None:
        if "depth_gt" not in sample or not (sample["mask"] > 0.5).any():
            return None
        return {name: sparsification(sample["depth"], sample["depth_gt"], sample["mask"], sample[key])
                for key, name in CURVES.items() if key in sample}

    def on_validation_epoch_end(self, trainer, pl_module):
        if not self.samples or not self._active(trainer):
            return
        panels = [depth_panel(s["image"], s["depth"], s.get("depth_gt"), s.get("mask"), s.get("confidence"),
                              max_error=self.max_error, ranking_confidence=s.get("ranking_confidence"),
                              sparsification=self._curves(s)) for s in self.samples]
        log_images(trainer.loggers, self.key, panels, [s["caption"] for s in self.samples], step=trainer.global_step)
        self.samples = []
