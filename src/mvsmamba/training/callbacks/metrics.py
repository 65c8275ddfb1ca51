"""Depth metrics on validation and test: MAE, RMSE and precision at 1/2/4 mm over all valid pixels, on test the
same metrics per scene, and how well each confidence the network emits ranks the errors (sparsification)."""
from __future__ import annotations

from typing import Sequence

import lightning as L
import torch

from mvsmamba.metrics import DepthMetrics, SparsificationMetric, scene_metrics, view_sums
from mvsmamba.metrics.sparsification import FRACTIONS, add_histograms, histograms, sparsification_from_histograms

#: the confidences of a step's outputs whose sparsification is reported: the network's ranking confidence and the
#: paper's (the last stage's), by output key
RANKED_CONFIDENCES = ("ranking_confidence", "confidence")
#: the confidence ranked within each test scene too
SCENE_RANKED = "ranking_confidence"


def with_scene_ranking(scenes: dict[str, dict[str, float]],
                       ranking: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """``scenes`` (per-scene depth metrics) with each scene's ``ranking_ause`` and ``ranking_top50_over_all`` where
    ``ranking`` ranked every one of its views (a rerun that reuses written views ranks only those it computed)."""
    return {scene: {**values, **{k: v for k, v in ranking[scene].items() if k != "views"}}
            if scene in ranking and ranking[scene]["views"] == values.get("views") else values
            for scene, values in scenes.items()}


class DepthMetricsCallback(L.Callback):
    """Accumulates :class:`DepthMetrics` over the steps' ``depth``/``depth_gt``/``mask`` and logs ``{split}/mae`` etc.

    ``results``: {split: metrics} of the last validation and test; ``scenes``: {scene: metrics + views, pixels,
    and ``ranking_ause``, ``ranking_top50_over_all``: :data:`SCENE_RANKED` ranked within the scene} of the last test
    (over every process), kept when ``per_scene`` (off where the prediction writer's view records hold the same
    sums; those keep no ranking); ``sparsification``: {split: {confidence key: curve, oracle, AUSE, top50_over_all}} of
    the last validation and test (:class:`~mvsmamba.metrics.sparsification.SparsificationMetric`, over every
    process), for each of :data:`RANKED_CONFIDENCES` the steps return.
    """

    def __init__(self, thresholds: Sequence[float] = (1.0, 2.0, 4.0), per_scene: bool = True):
        self.thresholds = tuple(thresholds)
        self.per_scene = bool(per_scene)
        self.metrics: dict[str, DepthMetrics] = {}
        #: the last computed values per split, as floats (for printing)
        self.results: dict[str, dict[str, float]] = {}
        self.scenes: dict[str, dict[str, float]] = {}
        self.sparsification: dict[str, dict[str, dict]] = {}
        self.ranked: dict[str, dict[str, SparsificationMetric]] = {}
        self._scene_records: list[tuple[str, dict]] = []
        self._scene_histograms: dict[str, tuple[int, tuple[torch.Tensor, ...] | None]] = {}
        #: {scene: ranking_ause, ranking_top50_over_all, views} of the test views this process's run computed
        self.scene_ranking: dict[str, dict[str, float]] = {}

    def setup(self, trainer, pl_module, stage=None) -> None:
        # created here, outside the evaluation loops' inference mode, so their states stay ordinary tensors
        for split in ("val", "test"):
            if split not in self.metrics:
                self.metrics[split] = DepthMetrics(self.thresholds)
                self.ranked[split] = {key: SparsificationMetric() for key in RANKED_CONFIDENCES}

    def _metric(self, split: str, pl_module: L.LightningModule) -> DepthMetrics:
        return self.metrics[split].to(pl_module.device)

    def _update(self, split, trainer, pl_module, outputs, batch) -> None:
        if trainer.sanity_checking or not outputs or "depth_gt" not in outputs:
            return
        self._metric(split, pl_module).update(outputs["depth"].detach(), outputs["depth_gt"], outputs["mask"])
        for key, metric in self.ranked.get(split, {}).items():
            if key in outputs:
                metric.to(pl_module.device).update(outputs["depth"].detach(), outputs["depth_gt"], outputs["mask"],
                                                   outputs[key].detach())
        if split != "test" or "scan" not in batch:
            return
        depth, depth_gt, mask = (outputs[k].detach().cpu() for k in ("depth", "depth_gt", "mask"))
        if self.per_scene:
            self._scene_records += [(scan, {"sums": view_sums(depth[i], depth_gt[i], mask[i], self.thresholds)})
                                    for i, scan in enumerate(batch["scan"])]
        if SCENE_RANKED in outputs:  # kept beside the view records too: those hold no histograms
            confidence = outputs[SCENE_RANKED].detach().cpu()
            for i, scan in enumerate(batch["scan"]):
                views, known = self._scene_histograms.get(scan, (0, None))
                states = histograms(depth[i], depth_gt[i], mask[i], confidence[i])
                self._scene_histograms[scan] = (views + 1, add_histograms(known, states))

    def _collect_scenes(self) -> None:
        records, ranked = self._scene_records, [self._scene_histograms]
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            gathered: list = [None] * torch.distributed.get_world_size()
            torch.distributed.all_gather_object(gathered, (records, self._scene_histograms))
            records = [record for rank, _ in gathered for record in rank]
            ranked = [histograms_of_rank for _, histograms_of_rank in gathered]
        summed: dict[str, tuple[int, tuple[torch.Tensor, ...] | None]] = {}
        for of_rank in ranked:  # a scene's views may be split over processes: its states add up
            for scene, (views, states) in of_rank.items():
                views_before, total = summed.get(scene, (0, None))
                summed[scene] = (views_before + views, add_histograms(total, states))
        self.scene_ranking = {}
        for scene, (views, states) in summed.items():
            figures = sparsification_from_histograms(*states, FRACTIONS)
            self.scene_ranking[scene] = {"ranking_ause": figures["ause"],
                                         "ranking_top50_over_all": figures["top50_over_all"], "views": views}
        self.scenes = with_scene_ranking(scene_metrics(records, self.thresholds), self.scene_ranking)
        self._scene_records, self._scene_histograms = [], {}

    def _log(self, split, trainer, pl_module) -> None:
        metric = self.metrics.get(split)
        if trainer.sanity_checking or metric is None or not metric.update_called:
            return
        values = metric.compute()
        metric.reset()
        # the values are already over every process (DepthMetrics sums its states); averaging equal values
        # changes nothing (up to rounding) and tells Lightning that they are synchronised
        pl_module.log_dict({f"{split}/{k}": v for k, v in values.items()}, sync_dist=True)
        self.results[split] = {k: float(v) for k, v in values.items()}
        ranked = {key: metric.compute() for key, metric in self.ranked.get(split, {}).items() if metric.update_called}
        for metric in self.ranked.get(split, {}).values():
            metric.reset()
        if ranked:
            self.sparsification[split] = ranked

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._update("val", trainer, pl_module, outputs, batch)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._update("test", trainer, pl_module, outputs, batch)

    def on_validation_epoch_end(self, trainer, pl_module):
        self._log("val", trainer, pl_module)

    def on_test_epoch_start(self, trainer, pl_module):
        self._scene_records, self._scene_histograms = [], {}

    def on_test_epoch_end(self, trainer, pl_module):
        self._log("test", trainer, pl_module)
        self._collect_scenes()
