"""A small learned confidence: an MLP that predicts each pixel's relative depth error from what the cascade and the
images say about it, fitted after training with the network frozen (``mvsmamba-fit-confidence``).

The training-free confidences of :mod:`mvsmamba.models.confidence` each see one cue; with two views none of them
ranks the errors well enough (docs/confidence.md). The head reads :data:`FEATURE_NAMES` per pixel: every stage's
expected deviation from the final depth (also averaged over a 9x9 neighbourhood), entropy, largest probability
and mass on the window's ends, the coarse stages' agreement with the final depth, the last stage's flatness, the
share of sources that see the pixel at its depth, the reference image's local gradient at three scales, where the
depth lies in the range and 1 / the number of sources. It predicts the median of log(1 + error %), turns it into
``c = 1 / (1 + predicted error / ERROR_SCALE)`` (0.5 where it expects the depth 1 % off) and emits the geometric
blend ``ranking_confidence ** (1 - w) x c ** w`` with the training-free
:func:`~mvsmamba.models.confidence.ranking_confidence` (``w`` = :data:`BLEND`, chosen on the validation scenes;
the blend against the head alone and the training-free confidence: docs/confidence.md, "The learned head").
"""
from __future__ import annotations

from typing import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from mvsmamba.models.confidence import (DEVIATION_SCALE, _agreement, _entropy_confidence, _inside,
                                        expected_deviation, last_stage_flatness)
from mvsmamba.utils.cameras import sources_seeing
from mvsmamba.utils.stages import STAGES

#: the ``ranking_confidence`` name of a network that emits the head's confidence (``MVSMambaNet(ranking_confidence=)``)
LEARNED_HEAD = "learned_head"
#: the predicted relative error (% of depth) at which the head's confidence is 0.5
ERROR_SCALE = 1.0
#: the head's weight in the geometric blend with the training-free ranking confidence
BLEND = 0.5
#: the largest relative error (%) the head is fitted to; beyond it every depth is equally wrong
MAX_ERROR = 1000.0
#: the neighbourhood (pixels) over which the pooled deviations average
POOL_WINDOW = 9
#: the windows (pixels) of the reference image's local gradient
TEXTURE_WINDOWS = (3, 7, 15)
#: deviations beyond this (fraction of depth) count as this far off
MAX_DEVIATION = 10.0

FEATURE_NAMES: tuple[str, ...] = (
    *(f"deviation_{s}" for s in STAGES), *(f"peak_{s}" for s in STAGES), *(f"max_{s}" for s in STAGES),
    *(f"inside_{s}" for s in STAGES[1:]), *(f"agree_{s}" for s in STAGES[:3]), "flatness", "seen",
    *(f"texture_{w}" for w in TEXTURE_WINDOWS), "depth_position", "inverse_sources",
    *(f"deviation_{s}_pooled" for s in STAGES),
)


def seen_share(depth: torch.Tensor, proj_matrices: torch.Tensor) -> torch.Tensor:
    """(B, H, W) in [0, 1]: the share of the sources in whose image (and in front of which) each reference pixel
    falls, placed at ``depth`` (B, H, W); ``proj_matrices`` (B, V, 2, 4, 4) at full size (extrinsic, intrinsic)."""
    height, width = depth.shape[-2:]
    views = proj_matrices.shape[1]
    shares = []
    for sample_depth, proj in zip(depth, proj_matrices):
        sources = [(proj[s, 1, :3, :3], proj[s, 0], (height, width)) for s in range(1, views)]
        shares.append(sources_seeing(sample_depth, proj[0, 1, :3, :3], proj[0, 0], sources) / max(views - 1, 1))
    return torch.stack(shares).to(depth.dtype)


def local_gradient(image: torch.Tensor, window: int) -> torch.Tensor:
    """(B, H, W): the grey image's gradient magnitude (forward differences) averaged over ``window`` x ``window``;
    ``image`` (B, 3, H, W) in [0, 1]."""
    grey = image.float().mean(1, keepdim=True)
    dx = F.pad(grey[..., :, 1:] - grey[..., :, :-1], (0, 1, 0, 0))
    dy = F.pad(grey[..., 1:, :] - grey[..., :-1, :], (0, 0, 0, 1))
    magnitude = (dx ** 2 + dy ** 2).sqrt()
    return F.avg_pool2d(magnitude, window, 1, window // 2, count_include_pad=False)[:, 0]


def confidence_columns(outputs: Mapping, imgs: torch.Tensor, proj_matrices: Mapping[str, torch.Tensor],
             depth_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """((B, H, W, F) :func:`confidence_features`, (B, H, W) the training-free
    :func:`~mvsmamba.models.confidence.ranking_confidence`): the stages' deviations and the flatness computed once
    for both."""
    depth = outputs["depth"].float()
    raw = [expected_deviation(outputs, s) for s in STAGES]
    flatness = last_stage_flatness(outputs)
    deviations = [d.clamp(max=MAX_DEVIATION).log1p() for d in raw]
    near, far = depth_values[:, 0].float(), depth_values[:, -1].float()
    position = (depth / near[:, None, None]).clamp_min(1e-12).log() / (far / near).log()[:, None, None]
    columns = [
        *deviations,
        *(_entropy_confidence(outputs, s) for s in STAGES),
        *(outputs[s]["photometric_confidence"].float() for s in STAGES),
        *(_inside(outputs, s) for s in STAGES[1:]),
        *(_agreement(outputs, s) for s in STAGES[:3]),
        flatness,
        seen_share(depth, proj_matrices[STAGES[-1]]),
        *(local_gradient(imgs[:, 0], w).clamp_min(1e-4).log() for w in TEXTURE_WINDOWS),
        position,
        torch.full_like(depth, 1.0 / (imgs.shape[1] - 1)),
        *(F.avg_pool2d(d[:, None], POOL_WINDOW, 1, POOL_WINDOW // 2, count_include_pad=False)[:, 0]
          for d in deviations),
    ]
    training_free = 1.0 / (1.0 + sum(raw) / DEVIATION_SCALE) * flatness  # deviation_confidence x flatness
    return torch.stack([c.float() for c in columns], -1), training_free


def confidence_features(outputs: Mapping, imgs: torch.Tensor, proj_matrices: Mapping[str, torch.Tensor],
                        depth_values: torch.Tensor) -> torch.Tensor:
    """(B, H, W, F) float32, F = len(:data:`FEATURE_NAMES`), in that order: the network's outputs (see
    :mod:`mvsmamba.models.confidence`) and its inputs, imgs (B, V, 3, H, W), proj_matrices stage1..4, depth_values
    (B, D)."""
    return confidence_columns(outputs, imgs, proj_matrices, depth_values)[0]


class LearnedConfidence(nn.Module):
    """Per-pixel MLP over :data:`FEATURE_NAMES` (standardised by the fit's mean and spread): ``hidden`` units in
    two layers, one output, the predicted log(1 + relative error %). ``fitted`` stays False until
    :func:`mvsmamba.training.confidence_fit.fit_head` has fitted it; an unfitted head refuses to run. ``blend``: the
    head's weight against the training-free confidence (kept with the weights)."""

    def __init__(self, hidden: int = 32, blend: float = BLEND):
        super().__init__()
        features = len(FEATURE_NAMES)
        self.mlp = nn.Sequential(nn.Linear(features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 1))
        self.register_buffer("feature_mean", torch.zeros(features))
        self.register_buffer("feature_std", torch.ones(features))
        self.register_buffer("fitted", torch.tensor(False))
        self.register_buffer("blend", torch.tensor(float(blend)))
        # fitted by its own command, never by the network's optimiser (and no unused parameters under DDP)
        self.mlp.requires_grad_(False)

    def log_error(self, features: torch.Tensor) -> torch.Tensor:
        """(...,) predicted log(1 + relative error %) of features (..., F)."""
        return self.mlp((features - self.feature_mean) / self.feature_std)[..., 0]

    def forward(self, outputs: Mapping, imgs: torch.Tensor, proj_matrices: Mapping[str, torch.Tensor],
                depth_values: torch.Tensor) -> torch.Tensor:
        """(B, H, W) in [0, 1]: the training-free ranking confidence ** (1 - blend) x (1 / (1 + predicted relative
        error (%) / :data:`ERROR_SCALE`)) ** blend."""
        if not bool(self.fitted):
            raise RuntimeError("this network's learned confidence head is not fitted: fit it with "
                               "`mvsmamba-fit-confidence CHECKPOINT --output FITTED.ckpt` (docs/confidence.md)")
        return self.blended(*confidence_columns(outputs, imgs, proj_matrices, depth_values))

    def blended(self, features: torch.Tensor, training_free: torch.Tensor) -> torch.Tensor:
        """(...,) the emitted confidence of features (..., F) whose training-free confidence is ``training_free``
        (...,): what :meth:`forward` gives, from :func:`confidence_columns`' two parts."""
        head = 1.0 / (1.0 + self.log_error(features).expm1().clamp_min(0.0) / ERROR_SCALE)
        blend = self.blend.to(head.dtype)
        return training_free.clamp_min(0.0) ** (1 - blend) * head ** blend


def target_log_error(error: torch.Tensor) -> torch.Tensor:
    """What the head is fitted to predict: log(1 + min(error %, :data:`MAX_ERROR`))."""
    return error.clamp(max=MAX_ERROR).log1p()


__all__ = ["BLEND", "ERROR_SCALE", "FEATURE_NAMES", "LEARNED_HEAD", "LearnedConfidence", "confidence_columns", "confidence_features",
           "local_gradient", "seen_share", "target_log_error"]
