"""The seam between the FPN and every feature-aggregation variant (configs choose a variant by ``_target_``)."""
from __future__ import annotations

from typing import ClassVar, Sequence

import torch
from torch import nn


class FeatureAggregation(nn.Module):
    """Hooks the FPN calls at fixed points; this base class changes nothing (the paper's "w/o aggregation").

    A variant subclasses it and overrides what it needs; every hook is declared here, and the FPN
    (:class:`~mvsmamba.models.fpn.FeatureNet`) asks for nothing else.

    - **construction**: the FPN calls the class (or the config's ``_partial_`` factory) with the keywords
      ``encoder_channels`` (the encoder's widths at s = 0..3: 64, 32, 16, 8 for base 8) and
      ``decoder_channels`` (the decoder's width, 64); every other option comes from the config.
    - :meth:`encoder`: once per forward, on the four encoder features of every view, before the decoder.
    - :meth:`decoder`: at each scale s = 0..3, coarse to fine, on the decoder feature before its output conv.
    - :meth:`outputs`: once per forward, on the output convs' results ``stage1..stage4``.
    - :attr:`replaces_output_convs`: True drops the FPN's output convs (``out1..out4`` become identities), so
      :meth:`outputs` receives the 64-channel decoder features and must return each stage's output channels.
    - :attr:`WEIGHT_FREE_OPTIONS` and :attr:`INTERCHANGEABLE_OPTIONS`: what the checkpoint loaders may not learn
      from the weights (:mod:`mvsmamba.checkpoints`).

    Scale s follows the paper: s=0 is the coarsest (1/8, ``stage1``), s=3 full resolution (``stage4``).
    """

    #: True: the FPN's output convs are superseded, :meth:`outputs` maps the decoder features (B*V, 64, H_s, W_s)
    #: to each stage's output channels (:attr:`FeatureNet.out_channels`) itself (TransMVSNet's deformable heads)
    replaces_output_convs: ClassVar[bool] = False
    #: constructor options that own no weights: the weights of one value load strictly into a network built with
    #: another, so a loader cannot tell them apart by the weights. Each is also an attribute of the built module
    #: holding its value (the checkpoint loaders compare and restore them by that name)
    WEIGHT_FREE_OPTIONS: ClassVar[tuple[str, ...]] = ()
    #: the weight-free options that change how the result is computed, never the result (a scan backend): a
    #: checkpoint's value of them may be replaced by the running machine's
    INTERCHANGEABLE_OPTIONS: ClassVar[tuple[str, ...]] = ()

    def __init__(self, encoder_channels: Sequence[int] | None = None, decoder_channels: int | None = None):
        super().__init__()

    def encoder(self, features: list[torch.Tensor],
                proj_matrices: dict[str, torch.Tensor] | None = None) -> list[torch.Tensor]:
        """Cross-view aggregation of encoder features; features[s] is (B, V, C_s, H_s, W_s), view 0 the reference;
        returns the list in the same shapes.

        proj_matrices: the batch's cameras, ``stage1..stage4`` (B, V, 2, 4, 4) (see the network's contract), for
        variants that need geometry (e.g. epipolar attention); None when the FPN runs without cameras.
        """
        return features

    def decoder(self, scale: int, features: torch.Tensor) -> torch.Tensor:
        """Per-view aggregation of the decoder feature at ``scale`` (B*V, 64, H_s, W_s), before its output conv;
        returns the same shape. The result also feeds the next, finer scale."""
        return features

    def outputs(self, outputs: dict[str, torch.Tensor], views: int) -> dict[str, torch.Tensor]:
        """Post-processing of the FPN outputs ``stage1..stage4`` (B*V, C_s, H_s, W_s), V = ``views`` per sample,
        view 0 the reference; returns the four stages in the same shapes (with :attr:`replaces_output_convs`,
        the inputs are the decoder features (B*V, 64, H_s, W_s))."""
        return outputs
