"""LightningModule: the network, its loss, optimizer and schedule; train/val/test/predict steps."""
from __future__ import annotations

import math
from typing import Any, Callable

import lightning as L
import torch
from torch import nn

from mvsmamba.losses import CrossEntropyLoss


class MVSMambaModule(L.LightningModule):
    """Wraps :class:`~mvsmamba.models.MVSMambaNet` (attribute ``net``).

    optimizer: factory ``params -> Optimizer`` (Hydra ``_partial_``); scheduler: factory
    ``(optimizer, steps_per_epoch) -> LRScheduler`` stepped every iteration, or None.
    Validation/test steps return ``depth``, ``depth_gt`` and ``mask`` (B, H, W) for the metric callbacks.
    """

    def __init__(self, net: nn.Module, loss: nn.Module | None = None,
                 optimizer: Callable[..., torch.optim.Optimizer] | None = None,
                 scheduler: Callable[..., Any] | None = None):
        super().__init__()
        self.save_hyperparameters(ignore=["net", "loss"], logger=False)
        self.net = net
        self.loss = loss if loss is not None else CrossEntropyLoss()
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler

    def forward(self, batch: dict) -> dict:
        return self.net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])

    def _shared_step(self, batch: dict, split: str) -> tuple[torch.Tensor, dict]:
        outputs = self(batch)
        loss, per_stage = self.loss(outputs, batch["depth"], batch["mask"])
        batch_size = batch["imgs"].shape[0]
        self.log(f"{split}/loss", loss, prog_bar=True, batch_size=batch_size, sync_dist=split != "train")
        self.log_dict({f"{split}/loss_{k}": v for k, v in per_stage.items()}, batch_size=batch_size,
                      sync_dist=split != "train")
        return loss, outputs

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, _ = self._shared_step(batch, "train")
        return loss

    def _evaluation_step(self, batch: dict, split: str) -> dict:
        loss, outputs = self._shared_step(batch, split)
        return {"loss": loss, "depth": outputs["depth"], "depth_gt": batch["depth"]["stage4"],
                "mask": batch["mask"]["stage4"], "confidence": outputs["photometric_confidence"]}

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluation_step(batch, "val")

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluation_step(batch, "test")

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        return self(batch)

    def configure_optimizers(self):
        factory = self.optimizer_factory or (lambda params: torch.optim.Adam(params, lr=1e-3))
        optimizer = factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        epochs = max(1, self.trainer.max_epochs or 1)
        steps_per_epoch = max(1, math.ceil(self.trainer.estimated_stepping_batches / epochs))
        scheduler = self.scheduler_factory(optimizer, steps_per_epoch=steps_per_epoch)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
