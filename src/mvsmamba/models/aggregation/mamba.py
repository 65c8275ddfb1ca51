"""The DM-module (pair scan of reference and source) and SDM-module (single-view skip scan) of MVSMamba."""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from mvsmamba.models import fast_paths
from mvsmamba.models.aggregation.base import FeatureAggregation
from mvsmamba.models.aggregation.scans import (OVERLAP_MERGES, PAIR_SCANS, PEER_PAIR_SCANS, SINGLE_DIRECTIONS,
                                               ScanDirection, merge, pair_directions, scan, scan_indices)
from mvsmamba.ssm import MambaBlock, parallel_blocks, rescale_prenorm_residual_

NUM_DIRECTIONS = 4


class DirectionalMamba(nn.Module):
    """Four Mamba blocks (one per scan direction, or one shared) followed by ``S + LayerNorm(MLP(S))``.

    Submodule names follow the authors' release (``layers.i.mixer``, ``layers.i.norm``, ``mlp``, ``norm``).
    """

    def __init__(self, channels: int, *, mlp: bool = True, shared: bool = False, mlp_ratio: int = 4,
                 d_state: int = 16, d_conv: int = 4, expand: int = 2, scan_backend: str = "auto"):
        super().__init__()
        blocks = 1 if shared else NUM_DIRECTIONS
        self.layers = nn.ModuleList(
            MambaBlock(channels, norm="rms", d_state=d_state, d_conv=d_conv, expand=expand, scan_backend=scan_backend)
            for _ in range(blocks)
        )
        rescale_prenorm_residual_(self.layers, n_layer=NUM_DIRECTIONS)
        self.mlp = (
            nn.Sequential(nn.Linear(channels, channels * mlp_ratio, bias=False), nn.GELU(),
                          nn.Linear(channels * mlp_ratio, channels, bias=False))
            if mlp else None
        )
        self.norm = nn.LayerNorm(channels) if mlp else None

    def forward(self, sequences: torch.Tensor) -> torch.Tensor:
        """(B, 4, L, C) -> (B, 4, L, C)."""
        blocks = [self.layers[k % len(self.layers)] for k in range(sequences.shape[1])]
        outputs = parallel_blocks(blocks, sequences)
        if self.mlp is not None:
            fast = fast_paths.enabled() and fast_paths.needs_grad(outputs)
            outputs = outputs + self.norm(self.mlp_fast(outputs) if fast else self.mlp_plain(outputs))
        return outputs

    def mlp_plain(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)

    def mlp_fast(self, x: torch.Tensor) -> torch.Tensor:
        """The MLP checkpointed: the backward recomputes the 4x wider hidden layer (one matmul and a GELU) instead of
        keeping it and its GELU, about a quarter of the aggregation's training memory."""
        return checkpoint(self.mlp, x, use_reentrant=False)


def _tokens(feature: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, H*W, C)."""
    return feature.flatten(2).transpose(1, 2)


def _image(tokens: torch.Tensor, h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    """(B, H*W, C) -> (B, C, H, W) in the memory format of ``like`` (the module's input): a format that changed here
    would be inherited by every later convolution, upsampling and sum of the FPN, and paid for in strided copies."""
    image = tokens.transpose(1, 2).reshape(tokens.shape[0], -1, h, w)
    channels_last = like.is_contiguous(memory_format=torch.channels_last) and not like.is_contiguous()
    return image.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)


class DMModule(DirectionalMamba):
    """Dynamic Mamba module: reference-centred dynamic scan of one reference-source pair.

    scan: "mvsmamba" (the paper's) or a peer's pair scan in the same blocks ("vmamba", "evmamba", "jamma").
    reference_first / dynamic select the concatenation ablation of the "mvsmamba" scan; see :func:`pair_directions`.
    overlap: how the directions visiting one token are merged (:data:`~.scans.OVERLAP_MERGES`); it matters only for
    the full-resolution "vmamba" scan, whose sum carries each token four times per pair (so the reference, refined
    pair after pair, grows about fourfold per source at initialisation), so ``aggregation=vmamba`` takes "mean".
    """

    def __init__(self, channels: int, *, scan: str = "mvsmamba", reference_first: bool = True, dynamic: bool = True,
                 subgrid_table: str = "released", overlap: str = "sum", **kwargs):
        super().__init__(channels, **kwargs)
        if scan not in PAIR_SCANS:
            raise ValueError(f"scan must be one of {PAIR_SCANS}, got {scan!r}")
        if overlap not in OVERLAP_MERGES:
            raise ValueError(f"overlap must be one of {OVERLAP_MERGES}, got {overlap!r}")
        self.scan = scan
        self.overlap = overlap
        self.reference_first = reference_first
        self.dynamic = dynamic
        self.subgrid_table = subgrid_table
        self.directions(0)  # validate the table name now

    def directions(self, source_index: int) -> tuple[ScanDirection, ...]:
        if self.scan in PEER_PAIR_SCANS:
            return PEER_PAIR_SCANS[self.scan]
        return pair_directions(source_index, reference_first=self.reference_first, dynamic=self.dynamic,
                               subgrid_table=self.subgrid_table)

    def forward(self, reference: torch.Tensor, source: torch.Tensor, source_index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """reference, source (B, C, H, W) with H, W even -> enhanced (reference, source), same shapes."""
        _, _, h, w = reference.shape
        if h % 2 or w % 2:
            raise ValueError(f"the DM skip scan needs an even feature size, got {h}x{w}")
        indices = scan_indices(h, w, self.directions(source_index))
        tokens = torch.cat([_tokens(reference), _tokens(source)], dim=1)
        # a full-resolution scan (VMamba) visits each token in all four directions: see ``overlap``
        merged = merge(super().forward(scan(tokens, indices)), indices, tokens.shape[1], self.overlap)
        return _image(merged[:, : h * w], h, w, reference), _image(merged[:, h * w:], h, w, source)


class SDMModule(DirectionalMamba):
    """Simplified DM module: single-view skip scan in four directions.

    token_layout="paper" feeds the blocks true (token, channel) sequences. "authors" reproduces the released code,
    which reinterprets the (4, C, L) scan as (4, L, C) with ``view`` (each token then holds consecutive positions of one
    channel); it is needed to run the authors' weights exactly.
    """

    def __init__(self, channels: int, *, token_layout: str = "paper", **kwargs):
        super().__init__(channels, **kwargs)
        if token_layout not in ("paper", "authors"):
            raise ValueError(f"token_layout must be 'paper' or 'authors', got {token_layout!r}")
        self.token_layout = token_layout

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, C, H, W)."""
        _, channels, h, w = feature.shape
        padded = F.pad(feature, (0, w % 2, 0, h % 2))
        hp, wp = padded.shape[-2:]
        indices = scan_indices(hp, wp, SINGLE_DIRECTIONS)
        sequences = scan(_tokens(padded), indices)  # (N, 4, L, C)
        if self.token_layout == "authors":
            sequences = sequences.transpose(2, 3).reshape(sequences.shape)
        outputs = super().forward(sequences)
        if self.token_layout == "authors":
            n, k, length, _ = outputs.shape
            outputs = outputs.reshape(n, k, channels, length).transpose(2, 3)
        return _image(merge(outputs, indices, hp * wp), hp, wp, feature)[:, :, :h, :w]


def _dm_option(name: str) -> property:
    """An option of the DM modules as an attribute of :class:`MambaAggregation`: read from the first DM module
    (they are built alike), set on every one."""

    def read(self):
        modules = list(self.dm.values())
        return getattr(modules[0], name) if modules else self._dm_options[name]

    def write(self, value) -> None:
        for module in self.dm.values():
            setattr(module, name, value)
        self._dm_options[name] = value

    return property(read, write, doc=f"The DM modules' ``{name}`` (:class:`DMModule`).")


class MambaAggregation(FeatureAggregation):
    """MVSMamba's aggregation: DM modules on encoder scales, one SDM module shared by the decoder scales.

    encoder_channels[s] is the FPN encoder width at scale s (64, 32, 16, 8 for base 8); decoder_channels the decoder
    width (64). The full model is dm_scales=(0,), sdm_scales=(1,). scan, reference_first, dynamic, subgrid_table and
    overlap configure the DM modules (:class:`DMModule`), sdm_token_layout the SDM module (:class:`SDMModule`).
    """

    #: one SDM module serves every scale of sdm_scales, the DM modules' blocks do not depend on the scan's order,
    #: and the token layout and backend are no weights; each is an attribute of the built module
    WEIGHT_FREE_OPTIONS = ("sdm_scales", "scan", "reference_first", "dynamic", "subgrid_table", "overlap",
                           "sdm_token_layout", "scan_backend")
    INTERCHANGEABLE_OPTIONS = ("scan_backend",)

    def __init__(self, encoder_channels: Sequence[int], decoder_channels: int, *, dm_scales: Sequence[int] = (0,),
                 sdm_scales: Sequence[int] = (1,), mlp: bool = True, shared: bool = False, scan: str = "mvsmamba",
                 reference_first: bool = True, dynamic: bool = True, subgrid_table: str = "released",
                 sdm_token_layout: str = "paper", scan_backend: str = "auto", overlap: str = "sum"):
        super().__init__()
        common = dict(mlp=mlp, scan_backend=scan_backend)
        self.dm_scales = tuple(int(s) for s in dm_scales)
        self.sdm_scales = tuple(int(s) for s in sdm_scales)
        # the DM modules hold these; kept here too for a network without DM modules (dm_scales=())
        self._dm_options = dict(scan=scan, reference_first=reference_first, dynamic=dynamic,
                                subgrid_table=subgrid_table, overlap=overlap)
        self.scan_backend = scan_backend
        valid = tuple(range(len(encoder_channels)))
        for name, scales in (("dm_scales", self.dm_scales), ("sdm_scales", self.sdm_scales)):
            bad = [s for s in scales if s not in valid]
            if bad or len(set(scales)) != len(scales):
                raise ValueError(f"{name}={list(scales)}: scales must be distinct values of {list(valid)} "
                                 "(0 is the coarsest, 1/8)")
        self.dm = nn.ModuleDict({
            str(s): DMModule(encoder_channels[s], shared=shared, scan=scan, reference_first=reference_first,
                             dynamic=dynamic, subgrid_table=subgrid_table, overlap=overlap, **common)
            for s in self.dm_scales
        })
        self.sdm = SDMModule(decoder_channels, token_layout=sdm_token_layout, **common) if self.sdm_scales else None
        self._sdm_token_layout = sdm_token_layout

    scan = _dm_option("scan")
    reference_first = _dm_option("reference_first")
    dynamic = _dm_option("dynamic")
    subgrid_table = _dm_option("subgrid_table")
    overlap = _dm_option("overlap")

    @property
    def sdm_token_layout(self) -> str:
        """The SDM module's token layout (:class:`SDMModule`); setting it switches the module."""
        return self.sdm.token_layout if self.sdm is not None else self._sdm_token_layout

    @sdm_token_layout.setter
    def sdm_token_layout(self, layout: str) -> None:
        if self.sdm is not None:
            self.sdm.token_layout = layout
        self._sdm_token_layout = layout

    def encoder(self, features: list[torch.Tensor],
                proj_matrices: dict[str, torch.Tensor] | None = None) -> list[torch.Tensor]:
        features = list(features)
        for s in self.dm_scales:
            views = features[s].unbind(1)
            reference, sources = views[0], []
            # The reference is refined source after source: the output of pair k is the input of pair k+1.
            for index, source in enumerate(views[1:]):
                reference, source = self.dm[str(s)](reference, source, index)
                sources.append(source)
            features[s] = torch.stack([reference, *sources], dim=1)
        return features

    def decoder(self, scale: int, features: torch.Tensor) -> torch.Tensor:
        return self.sdm(features) if scale in self.sdm_scales else features
