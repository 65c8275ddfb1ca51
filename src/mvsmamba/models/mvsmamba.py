"""The MVSMamba network: FPN with aggregation, then a four-stage coarse-to-fine inverse-depth cascade."""
from __future__ import annotations

from typing import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from mvsmamba.models.aggregation.base import FeatureAggregation
from mvsmamba.models.confidence import RANKING_CONFIDENCES
from mvsmamba.models.confidence_head import LEARNED_HEAD, LearnedConfidence
from mvsmamba.models.cost_volume import fused_cost_volume, projection
from mvsmamba.models.depth_hypotheses import initial_inverse_hypotheses, inverse_range_around, refined_inverse_hypotheses
from mvsmamba.models.fpn import FeatureNet
from mvsmamba.models.regularizer import CostRegularizer
from mvsmamba.utils.stages import SIZE_MULTIPLE, STAGE_SCALES, STAGES


class MVSMambaNet(nn.Module):
    """Multi-view stereo network; knows nothing of Lightning or Hydra.

    num_hypotheses: inverse-depth hypotheses per stage (paper 32-16-8-4); interval_ratios: next range = previous depth
    +- ratio x previous inverse interval (2-1-1-0.5); groups: correlation groups per stage (4-4-4-4).
    clamp_to_range: keep every stage's range inside the given depth range. Off, as in the authors' code, a stage
    whose estimate is near the far end searches beyond it: harmless at DTU's 2.2x range, up to 6x the far depth at
    a 14x range (the synthetic transfer scenes, sparse-point ranges of real photographs).
    ranking_confidence: which per-pixel confidence the network emits beside the paper's ``photometric_confidence``
    (:data:`mvsmamba.models.confidence.RANKING_CONFIDENCES`; a record without the key emits "deviation_flatness"), or
    "learned_head": a :class:`~mvsmamba.models.confidence_head.LearnedConfidence` whose weights the checkpoint holds
    (``mvsmamba-fit-confidence`` fits it after training).
    """

    def __init__(self, aggregation: FeatureAggregation | Callable[..., FeatureAggregation] | None = None,
                 base_channels: int = 8, num_hypotheses: Sequence[int] = (32, 16, 8, 4),
                 interval_ratios: Sequence[float] = (2.0, 1.0, 1.0, 0.5), groups: Sequence[int] = (4, 4, 4, 4),
                 regularizer_channels: int = 8, attention_temperature: float = 2.0, clamp_to_range: bool = False,
                 ranking_confidence: str = "deviation_flatness"):
        super().__init__()
        if not (len(num_hypotheses) == len(interval_ratios) == len(groups) == len(STAGES)):
            raise ValueError("num_hypotheses, interval_ratios and groups need one entry per stage (4)")
        self.feature = FeatureNet(base_channels, aggregation)
        for stage, (g, c) in enumerate(zip(groups, self.feature.out_channels)):
            if c % g:
                raise ValueError(f"stage {stage + 1}: {g} correlation groups do not divide {c} feature channels")
        self.num_hypotheses = tuple(int(n) for n in num_hypotheses)
        self.interval_ratios = tuple(float(r) for r in interval_ratios)
        self.groups = tuple(int(g) for g in groups)
        self.attention_temperature = float(attention_temperature)
        self.clamp_to_range = bool(clamp_to_range)
        if ranking_confidence not in (*RANKING_CONFIDENCES, LEARNED_HEAD):
            raise ValueError(f"ranking_confidence must be one of {sorted((*RANKING_CONFIDENCES, LEARNED_HEAD))}, "
                             f"got {ranking_confidence!r}")
        self.ranking_confidence = ranking_confidence
        self.confidence_head = LearnedConfidence() if ranking_confidence == LEARNED_HEAD else None
        self.reg = nn.ModuleList(CostRegularizer(g, regularizer_channels) for g in self.groups)

    @staticmethod
    def check_inputs(imgs: torch.Tensor, proj_matrices: dict[str, torch.Tensor], depth_values: torch.Tensor) -> None:
        if imgs.dim() != 5 or imgs.shape[2] != 3:
            raise ValueError(f"imgs must be (B, V, 3, H, W), got {tuple(imgs.shape)}")
        batch, views, _, height, width = imgs.shape
        if views < 2:
            raise ValueError(f"need a reference and at least one source view, got {views} view(s)")
        if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
            raise ValueError(f"image size {height}x{width} is not a multiple of {SIZE_MULTIPLE} "
                             "(stage 1 is 1/8 resolution and its regularizer has three stride-2 levels)")
        missing = [s for s in STAGES if s not in proj_matrices]
        if missing:
            raise ValueError(f"proj_matrices lacks {missing}")
        for s in STAGES:
            if tuple(proj_matrices[s].shape) != (batch, views, 2, 4, 4):
                raise ValueError(f"proj_matrices[{s!r}] must be {(batch, views, 2, 4, 4)}, got {tuple(proj_matrices[s].shape)}")
        if depth_values.dim() != 2 or depth_values.shape[0] != batch:
            raise ValueError(f"depth_values must be (B, D), got {tuple(depth_values.shape)}")
        near, far = depth_values[:, 0], depth_values[:, -1]
        if torch.compiler.is_compiling():  # a check of values would break the graph; eager runs check them
            return
        if not (torch.isfinite(depth_values).all() and (near > 0).all() and (far > near).all()):
            bad = int(torch.nonzero(~(torch.isfinite(near) & torch.isfinite(far) & (near > 0) & (far > near)))[0])
            raise ValueError(f"depth range of sample {bad} must satisfy 0 < min < max, got "
                             f"[{float(near[bad]):g}, {float(far[bad]):g}]")

    def forward(self, imgs: torch.Tensor, proj_matrices: dict[str, torch.Tensor],
                depth_values: torch.Tensor) -> dict[str, torch.Tensor | dict[str, torch.Tensor]]:
        """imgs (B, V, 3, H, W) in [0, 1], view 0 the reference; proj_matrices stage1..4 (B, V, 2, 4, 4) with K scaled
        to each stage; depth_values (B, D) whose first and last entries bound the depth (mm).

        Returns ``depth`` and ``photometric_confidence`` (B, H, W) of the last stage (the paper's confidence, which
        its DTU and Tanks fusion read), ``ranking_confidence`` (B, H, W) in [0, 1] (higher = the depth more likely
        right; :mod:`mvsmamba.models.confidence`, no gradient), and per stage a dict with
        ``depth`` (B, H_s, W_s), ``hypo_depth`` and ``attn_weight`` (B, D_s, H_s, W_s), ``photometric_confidence``
        (B, H, W) upsampled to full size, and the next range ``inverse_min_depth``/``inverse_max_depth``.
        """
        self.check_inputs(imgs, proj_matrices, depth_values)
        features = self.feature(imgs, proj_matrices)
        outputs: dict = {}
        previous = None
        for index, stage in enumerate(STAGES):
            feats = features[stage]
            height, width = feats.shape[-2:]
            num = self.num_hypotheses[index]
            if previous is None:
                hypotheses = initial_inverse_hypotheses(depth_values.to(feats.dtype), num, height, width)
            else:
                hypotheses = refined_inverse_hypotheses(previous["inverse_min_depth"].detach(),
                                                        previous["inverse_max_depth"].detach(), num)
            projections = [projection(p) for p in proj_matrices[stage].to(feats.dtype).unbind(1)]
            volume = fused_cost_volume(feats[:, 0], list(feats[:, 1:].unbind(1)), projections[0], projections[1:],
                                       hypotheses, self.groups[index], self.attention_temperature)
            probability = torch.softmax(self.reg[index](volume), dim=1)
            confidence, best = probability.max(dim=1, keepdim=True)
            depth = torch.gather(hypotheses, 1, best).squeeze(1)
            with torch.no_grad():
                confidence = F.interpolate(confidence.detach(), scale_factor=1 / STAGE_SCALES[stage],
                                           mode="bilinear", align_corners=True).squeeze(1)
            inv_near, inv_far = inverse_range_around(depth, hypotheses, self.interval_ratios[index])
            if self.clamp_to_range:  # the estimate lies inside the range, so the clamped range still holds it
                inv_near = torch.minimum(inv_near, (1.0 / depth_values[:, 0]).to(inv_near.dtype)[:, None, None])
                inv_far = torch.maximum(inv_far, (1.0 / depth_values[:, -1]).to(inv_far.dtype)[:, None, None])
            previous = {"depth": depth, "photometric_confidence": confidence, "hypo_depth": hypotheses,
                        "attn_weight": probability, "inverse_min_depth": inv_near, "inverse_max_depth": inv_far}
            outputs[stage] = previous
        outputs["depth"] = previous["depth"]
        outputs["photometric_confidence"] = previous["photometric_confidence"]
        with torch.no_grad():
            if self.confidence_head is not None:
                ranking = self.confidence_head(outputs, imgs, proj_matrices, depth_values)
            else:
                ranking = RANKING_CONFIDENCES[self.ranking_confidence](outputs)
            outputs["ranking_confidence"] = ranking.detach()
        return outputs


def depth_parameters(net: nn.Module) -> int:
    """The network's parameter count, the paper's figure: a fitted confidence head (``confidence_head``, about 2k
    weights fitted after training) is not part of the depth network."""
    return sum(p.numel() for name, p in net.named_parameters() if not name.startswith("confidence_head."))
