"""Depth losses over the cascade stages: cross-entropy on the probability volume (default) and L1 on regressed depth."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from mvsmamba.models.mvsmamba import STAGES


def stage_cross_entropy(probability: torch.Tensor, hypotheses: torch.Tensor, depth_gt: torch.Tensor,
                        mask: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Cross-entropy against the one-hot nearest hypothesis of the ground truth, mean over valid pixels, then batch.

    probability, hypotheses (B, D, H, W); depth_gt (B, H, W) mm; mask (B, H, W) bool. A sample without a valid pixel
    contributes 0 (no NaN).
    """
    target = (hypotheses - depth_gt.unsqueeze(1)).abs().argmin(dim=1, keepdim=True)
    log_p = torch.log(probability.gather(1, target).squeeze(1) + eps)
    valid = mask.to(probability.dtype)
    per_sample = -(log_p * valid).sum(dim=(1, 2)) / (valid.sum(dim=(1, 2)) + eps)
    return per_sample.mean()


def stage_l1(probability: torch.Tensor, hypotheses: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor,
             eps: float = 1e-6) -> torch.Tensor:
    """L1 between the expectation of the hypotheses and the ground truth (mm), mean over valid pixels, then batch."""
    regressed = (probability * hypotheses).sum(dim=1)
    valid = mask.to(probability.dtype)
    per_sample = ((regressed - depth_gt).abs() * valid).sum(dim=(1, 2)) / (valid.sum(dim=(1, 2)) + eps)
    return per_sample.mean()


class StageLoss(nn.Module):
    """Sum over the four stages of a per-stage loss with weights ``stage_weights``.

    forward(outputs, depth_gt, mask) -> (total, {"stage1": ..., ...}); depth_gt and mask are the batch's per-stage dicts.
    """

    per_stage = staticmethod(stage_cross_entropy)

    def __init__(self, stage_weights: Sequence[float] = (1.0, 1.0, 1.0, 1.0)):
        super().__init__()
        if len(stage_weights) != len(STAGES):
            raise ValueError(f"stage_weights needs {len(STAGES)} entries, got {len(stage_weights)}")
        self.stage_weights = tuple(float(w) for w in stage_weights)

    def forward(self, outputs: dict, depth_gt: dict[str, torch.Tensor], mask: dict[str, torch.Tensor]):
        per_stage = {}
        for stage in STAGES:
            out = outputs[stage]
            per_stage[stage] = self.per_stage(out["attn_weight"], out["hypo_depth"], depth_gt[stage], mask[stage] > 0.5)
        total = sum(w * per_stage[s] for w, s in zip(self.stage_weights, STAGES))
        return total, per_stage


class DepthCrossEntropyLoss(StageLoss):
    """The paper's loss: cross-entropy at every stage."""


class DepthL1Loss(StageLoss):
    """The ablation alternative: L1 on the regressed depth at every stage."""

    per_stage = staticmethod(stage_l1)

