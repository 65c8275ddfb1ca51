"""Token orders for Mamba scans over one image or a reference-source pair.

Every scan is a table of directions. A direction names a canvas (one image, or the reference R and the source S
concatenated along the width or the height), a sub-grid of a step-2 skip scan (row offset, column offset), the order
(row- or column-major) and whether the sequence is reversed. From the table we build, once per feature size, integer
indices into the flattened tokens; scanning is one gather and merging one scatter-add, for every variant alike.

Pair tokens are laid out as ``[R tokens (h*w) | S tokens (h*w)]``, row-major inside each image.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch


@dataclass(frozen=True)
class ScanDirection:
    """One scan direction.

    axis: "w" concatenates the pair side by side, "h" one over the other, None scans a single image.
    reference_first: R occupies the left/top half of the canvas (pair scans only).
    order: "row" (Z order) or "col" (N order).
    reverse: read the sequence backwards.
    subgrid: (row offset, column offset) of a step-2 skip scan, or None for every pixel.
    """

    axis: str | None
    reference_first: bool
    order: str
    reverse: bool
    subgrid: tuple[int, int] | None


# Sub-grids of the reference-centred dynamic scan, indexed [source index mod 4][direction]. A Latin square: each row
# covers the four sub-grids (every pixel once per source), each column meets every sub-grid over four sources. These are
# the offsets of the authors' released code (and of their weights).
DYNAMIC_SUBGRIDS: tuple[tuple[tuple[int, int], ...], ...] = (
    ((1, 0), (0, 0), (0, 1), (1, 1)),
    ((0, 0), (1, 0), (1, 1), (0, 1)),
    ((0, 1), (1, 1), (1, 0), (0, 0)),
    ((1, 1), (0, 1), (0, 0), (1, 0)),
)

# (h_j, w_j) of the paper's starting-coordinate equation, indexed by j = (k - 1) mod 4.
_EQUATION_BASE = ((1, 0), (0, 0), (0, 1), (1, 1))


def equation_subgrids(j: int) -> tuple[tuple[int, int], ...]:
    """The paper's equation read literally, direction d = 1..4: h = (floor((d-1)/2) + h_j) mod 2,
    w = ((d-1) mod 2 + w_j) mod 2. Also a Latin square, but not the released code's assignment for directions 2-4."""
    h_j, w_j = _EQUATION_BASE[j % 4]
    return tuple((((d - 1) // 2 + h_j) % 2, ((d - 1) % 2 + w_j) % 2) for d in range(1, 5))


#: where the sub-grid of each direction comes from: the released code (default) or the paper's equation
SUBGRID_TABLES = {
    "released": DYNAMIC_SUBGRIDS,
    "equation": tuple(equation_subgrids(j) for j in range(4)),
}

# The four pair canvases of the DM module: [R|S] N-order, [S|R] reversed N-order, [R;S] Z-order, [S;R] reversed Z-order.
# With the reference first, every direction reads all reference tokens before any source token.
PAIR_CANVASES: tuple[tuple[str, bool, str, bool], ...] = (
    ("w", True, "col", False),
    ("w", False, "col", True),
    ("h", True, "row", False),
    ("h", False, "row", True),
)

# SDM: single-image skip scan, sub-grids (0,0) row, (1,0) column, (0,1) row, (1,1) column; no reversal.
SINGLE_DIRECTIONS: tuple[ScanDirection, ...] = (
    ScanDirection(None, True, "row", False, (0, 0)),
    ScanDirection(None, True, "col", False, (1, 0)),
    ScanDirection(None, True, "row", False, (0, 1)),
    ScanDirection(None, True, "col", False, (1, 1)),
)


def pair_directions(source_index: int, *, reference_first: bool = True, dynamic: bool = True,
                    subgrid_table: str = "released") -> tuple[ScanDirection, ...]:
    """Directions of the DM module for the source with 0-based index ``source_index`` (the paper's k - 1).

    reference_first=False gives the source-centred ablation (canvases mirrored); dynamic=False the static one
    (the sub-grids of source 0 for every source); subgrid_table a key of :data:`SUBGRID_TABLES`.
    """
    if subgrid_table not in SUBGRID_TABLES:
        raise ValueError(f"subgrid_table must be one of {sorted(SUBGRID_TABLES)}, got {subgrid_table!r}")
    subgrids = SUBGRID_TABLES[subgrid_table][source_index % 4 if dynamic else 0]
    return tuple(
        ScanDirection(axis, ref_first == reference_first, order, reverse, subgrid)
        for (axis, ref_first, order, reverse), subgrid in zip(PAIR_CANVASES, subgrids)
    )


# Scans of the peers, applied to the same pair canvases (reference first); none depends on the source index.
# VMamba: cross scan at full resolution, [R|S] row-major (a row of R, then that row of S) and reversed, [R;S]
# column-major and reversed; every pixel four times, merged by summing. EVMamba: skip scan, [R|S] row-major on
# sub-grids (0,0) and (0,1), [R;S] column-major on (1,1) and (1,0), no reversal. JamMa: EVMamba's with its last two
# directions reversed.
PEER_PAIR_SCANS: dict[str, tuple[ScanDirection, ...]] = {
    "vmamba": (
        ScanDirection("w", True, "row", False, None),
        ScanDirection("w", True, "row", True, None),
        ScanDirection("h", True, "col", False, None),
        ScanDirection("h", True, "col", True, None),
    ),
    "evmamba": (
        ScanDirection("w", True, "row", False, (0, 0)),
        ScanDirection("h", True, "col", False, (1, 1)),
        ScanDirection("w", True, "row", False, (0, 1)),
        ScanDirection("h", True, "col", False, (1, 0)),
    ),
    "jamma": (
        ScanDirection("w", True, "row", False, (0, 0)),
        ScanDirection("h", True, "col", False, (1, 1)),
        ScanDirection("w", True, "row", True, (0, 1)),
        ScanDirection("h", True, "col", True, (1, 0)),
    ),
}

#: every pair scan by name; "mvsmamba" is the reference-centred dynamic scan of :func:`pair_directions`
PAIR_SCANS = ("mvsmamba", *PEER_PAIR_SCANS)


def _canvas_token_ids(h: int, w: int, direction: ScanDirection) -> torch.Tensor:
    """Token id of every canvas pixel, (h_c, w_c) int64."""
    image = torch.arange(h * w).view(h, w)
    if direction.axis is None:
        return image
    first, second = (image, image + h * w) if direction.reference_first else (image + h * w, image)
    return torch.cat([first, second], dim=1 if direction.axis == "w" else 0)


@lru_cache(maxsize=256)
def scan_indices(h: int, w: int, directions: tuple[ScanDirection, ...]) -> torch.Tensor:
    """Indices (K, L) into the flattened tokens, one row per direction (CPU int64; cached per size)."""
    # cached tensors outlive the call: never make them inference tensors, whatever mode the first caller is in
    with torch.inference_mode(False):
        return _build_indices(h, w, directions)


def _build_indices(h: int, w: int, directions: tuple[ScanDirection, ...]) -> torch.Tensor:
    rows = []
    for direction in directions:
        canvas = _canvas_token_ids(h, w, direction)
        if direction.subgrid is not None:
            row_offset, col_offset = direction.subgrid
            canvas = canvas[row_offset::2, col_offset::2]
        if direction.order == "col":
            canvas = canvas.t()
        sequence = canvas.reshape(-1)
        rows.append(sequence.flip(0) if direction.reverse else sequence)
    lengths = {len(r) for r in rows}
    if len(lengths) != 1:
        raise ValueError(f"scan directions of unequal length {sorted(lengths)} for a {h}x{w} feature")
    return torch.stack(rows)


def scan(tokens: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Gather sequences: tokens (B, T, C), indices (K, L) -> (B, K, L, C)."""
    batch, _, channels = tokens.shape
    k, length = indices.shape
    flat = indices.to(tokens.device).reshape(-1)
    return tokens.index_select(1, flat).view(batch, k, length, channels)


#: how :func:`merge` combines the directions that visit one token: their sum (the released code's; the skip scans
#: visit each token once, so nothing is added) or their mean (a full-resolution scan visits each token in every
#: direction, and each direction's block carries the token itself on its residual path)
OVERLAP_MERGES = ("sum", "mean")


def merge(sequences: torch.Tensor, indices: torch.Tensor, num_tokens: int, overlap: str = "sum") -> torch.Tensor:
    """Inverse of :func:`scan`: scatter (B, K, L, C) back to (B, num_tokens, C), summing or averaging (``overlap``)
    where directions overlap."""
    if overlap not in OVERLAP_MERGES:
        raise ValueError(f"overlap must be one of {OVERLAP_MERGES}, got {overlap!r}")
    batch, k, length, channels = sequences.shape
    flat = indices.to(sequences.device).reshape(-1)
    out = sequences.new_zeros(batch, num_tokens, channels)
    out = out.index_add_(1, flat, sequences.reshape(batch, k * length, channels))
    if overlap == "mean":
        visits = torch.bincount(flat, minlength=num_tokens).clamp_(min=1).to(sequences.dtype)
        out = out / visits[None, :, None]
    return out
