"""LightningModule: the network, its loss, optimizer and schedule; train/val/test/predict steps."""
from __future__ import annotations

import logging
import math
from typing import Any, Callable, Mapping

import lightning as L
import torch
from hydra.utils import instantiate
from torch import nn

from mvsmamba.checkpoints import restore_network_switches
from mvsmamba.checkpoints.native import without_head
from mvsmamba.checkpoints.records import RECORD_KEY, build_network
from mvsmamba.models.losses import DepthCrossEntropyLoss
from mvsmamba.models import STAGES

log = logging.getLogger(__name__)


def describe_batch(batch: dict) -> str:
    """'scan1 ref 3 src [1, 2]; ...' for the samples of a batch, for error messages."""
    scans, refs, srcs = batch.get("scan"), batch.get("ref_view"), batch.get("src_views")
    if scans is None or refs is None:
        return "(no metadata)"
    srcs = srcs.tolist() if srcs is not None else [[] for _ in scans]
    return "; ".join(f"{s} ref {int(r)} src {list(v)}" for s, r, v in zip(scans, refs, srcs))


class MVSMambaModule(L.LightningModule):
    """Wraps :class:`~mvsmamba.models.MVSMambaNet` (attribute ``net``).

    optimizer: factory ``params -> Optimizer`` (Hydra ``_partial_``); scheduler: factory
    ``(optimizer, steps_per_epoch) -> LRScheduler`` stepped every iteration, or None.
    Validation/test steps return ``depth``, ``depth_gt`` and ``mask`` (B, H, W) for the metric callbacks.
    A training step whose loss or gradients are NaN/inf is skipped and counted (``skipped_steps``); after
    ``max_nonfinite_in_a_row`` in a row the run stops with the scan and view ids of the last batch.
    Training batches may carry ``bad_samples`` (messages of samples left out, ``data.skip_bad_samples``): they are
    counted (``bad_samples``, per epoch and in all), logged as ``train/bad_samples`` and reported at each epoch's end.
    """

    def __init__(self, net: nn.Module | None = None, loss: nn.Module | None = None,
                 optimizer: Callable[..., torch.optim.Optimizer] | None = None,
                 scheduler: Callable[..., Any] | None = None, max_nonfinite_in_a_row: int = 5,
                 network: Mapping[str, Any] | None = None):
        super().__init__()
        # the optimizer and schedule are Hydra partials, kept out so that checkpoints load with weights_only=True
        self.save_hyperparameters(ignore=["net", "loss", "optimizer", "scheduler", "network"], logger=False)
        if net is None:  # MVSMambaModule.load_from_checkpoint: the network the checkpoint records
            if network is None:
                raise ValueError("MVSMambaModule needs a network: net=, or network= (a checkpoint's record)")
            net = build_network(network)
            loss = loss if loss is not None else instantiate(network["loss"])
        self.net = net
        self.loss = loss if loss is not None else DepthCrossEntropyLoss()
        #: what made this module's weights (:mod:`mvsmamba.checkpoints.records`), written into every checkpoint;
        #: set by the entry points. ``input`` is filled in by the first training batch.
        self.record: dict[str, Any] = {}
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.max_nonfinite_in_a_row = int(max_nonfinite_in_a_row)
        #: training steps skipped because the loss or a gradient was NaN/inf, in all and in a row
        self.skipped_steps = 0
        self._nonfinite_in_a_row = 0
        self._batch_names = ""
        #: training samples left out because their files were broken: in all, and the messages of this epoch
        self.bad_samples = 0
        self._bad_samples_epoch: list[str] = []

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

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor | None:
        bad = batch.pop("bad_samples", None) or []
        self._bad_samples_epoch.extend(bad)
        self.bad_samples += len(bad)
        if "imgs" not in batch:  # every sample of the batch was broken
            return None
        self._batch_names = describe_batch(batch)
        self._note_input(batch)
        loss, _ = self._shared_step(batch, "train")
        if not torch.isfinite(loss):
            self._skip("loss")
            return None  # Lightning skips backward and the optimizer step
        return loss

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        """Re-apply weight-less network switches a checkpoint records (the SDM token layout); a resumed run trains
        without the learned confidence head its checkpoint may carry (fitted anew when it ends)."""
        restore_network_switches(self.net, checkpoint)
        if "state_dict" in checkpoint:
            checkpoint["state_dict"] = without_head(self.net, checkpoint["state_dict"], prefix="net.")

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Every checkpoint records the network and the run that made it (see :attr:`record`)."""
        if self.record:
            checkpoint[RECORD_KEY] = self.record
            checkpoint.setdefault("hyper_parameters", {})["network"] = self.record["network"]

    def _note_input(self, batch: dict) -> None:
        if self.record and "input" not in self.record and "imgs" in batch:
            views, _, height, width = batch["imgs"].shape[1:]
            self.record["input"] = {"n_views": int(views), "height": int(height), "width": int(width)}

    def on_train_epoch_end(self) -> None:
        count = len(self._bad_samples_epoch)
        self.log("train/bad_samples", float(count), reduce_fx="sum", sync_dist=True)
        if count:
            shown = "; ".join(self._bad_samples_epoch[:3]) + ("; ..." if count > 3 else "")
            log.warning("epoch %d: left out %d training sample(s) with broken files (%d in all): %s",
                        self.current_epoch, count, self.bad_samples, shown)
        self._bad_samples_epoch = []

    def _skip(self, what: str) -> None:
        self.skipped_steps += 1
        self._nonfinite_in_a_row += 1
        self.log("train/skipped_steps", float(self.skipped_steps))
        if self._nonfinite_in_a_row >= self.max_nonfinite_in_a_row:
            raise FloatingPointError(f"{self._nonfinite_in_a_row} training steps in a row had a non-finite {what}; "
                                     f"the last batch was {self._batch_names}")

    def on_before_optimizer_step(self, optimizer) -> None:
        """A non-finite gradient skips the step: every grad is dropped, so the optimizer leaves all weights alone."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:
            return
        if torch.isfinite(torch.stack([g.detach().abs().amax() for g in grads])).all():
            self._nonfinite_in_a_row = 0
            return
        for p in self.parameters():
            p.grad = None
        self._skip("gradient")

    def _evaluation_step(self, batch: dict, split: str) -> dict:
        if "depth" not in batch:  # test sets without ground truth (DTU test, Tanks, ETH3D, COLMAP): predictions only
            outputs = self(batch)
            return self._predictions(outputs)
        loss, outputs = self._shared_step(batch, split)
        return {"loss": loss, **self._predictions(outputs), "depth_gt": batch["depth"]["stage4"],
                "mask": batch["mask"]["stage4"]}

    @staticmethod
    def _predictions(outputs: dict) -> dict:
        """depth, confidence (B, H, W) of the last stage, confidence_stages (B, 4, H, W) of all four and, where the
        network emits it, ranking_confidence (B, H, W)."""
        stages = torch.stack([outputs[s]["photometric_confidence"] for s in STAGES], dim=1)
        ranking = {"ranking_confidence": outputs["ranking_confidence"]} if "ranking_confidence" in outputs else {}
        return {"depth": outputs["depth"], "confidence": outputs["photometric_confidence"],
                "confidence_stages": stages, **ranking}

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluation_step(batch, "val")

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluation_step(batch, "test")

    def configure_optimizers(self):
        factory = self.optimizer_factory or (lambda params: torch.optim.Adam(params, lr=1e-3))
        optimizer = factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        epochs = max(1, self.trainer.max_epochs or 1)
        steps_per_epoch = max(1, math.ceil(self.trainer.estimated_stepping_batches / epochs))
        scheduler = self.scheduler_factory(optimizer, steps_per_epoch=steps_per_epoch)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
