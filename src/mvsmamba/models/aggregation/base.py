"""The seam between the FPN and every feature-aggregation variant (configs choose a variant by ``_target_``)."""
from __future__ import annotations

import torch
from torch import nn

class FeatureAggregation(nn.Module):
    """Hooks the FPN calls at fixed points; this base class changes nothing (the paper's "w/o aggregation").

    Scale s follows the paper: s=0 is the coarsest (1/8), s=3 full resolution. Every variant is built by the FPN
    with ``encoder_channels`` (widths at s = 0..3) and ``decoder_channels``; the base class ignores them.
    """

    def __init__(self, encoder_channels=None, decoder_channels=None):
        super().__init__()

    def encoder(self, features: list[torch.Tensor],
                proj_matrices: dict[str, torch.Tensor] | None = None) -> list[torch.Tensor]:
        """Cross-view aggregation of encoder features; features[s] is (B, V, C_s, H_s, W_s), view 0 the reference.

        proj_matrices: the batch's cameras, ``stage1..stage4`` (B, V, 2, 4, 4) (see the network's contract), for
        variants that need geometry (e.g. epipolar attention); None when the FPN runs without cameras.
        """
        return features

    def decoder(self, scale: int, features: torch.Tensor) -> torch.Tensor:
        """Per-view aggregation of the 64-channel decoder feature at ``scale`` (B*V, C, H_s, W_s), before its output conv."""
        return features

    def outputs(self, outputs: dict[str, torch.Tensor], views: int) -> dict[str, torch.Tensor]:
        """Post-processing of the FPN outputs ``stage1..stage4`` (B*V, C_s, H_s, W_s)."""
        return outputs
