"""One image per sample: reference image, predicted depth, ground truth, |error| and confidence side by side, the
prediction and the ground truth on one colour scale; without ground truth, what there is. With the network's ranking
confidence and the sample's sparsification curves, a tile of each: how well each confidence orders the errors."""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from mvsmamba.visualization.colormaps import (confidence_to_rgb, depth_to_rgb, error_range, error_to_rgb,
                                              image_to_rgb, render, to_numpy, value_range)

GAP_PX = 4


def title_strip(width: int, title: str, height: int | None = None) -> np.ndarray:
    """(h, width, 3) uint8 white strip with ``title`` centred."""
    height = height or 18
    figure = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor="white")
    figure.text(0.5, 0.5, title, ha="center", va="center", fontsize=height * 0.55 * 72 / 100)
    return render(figure)


def _pad_to_height(tile: np.ndarray, height: int) -> np.ndarray:
    pad = height - tile.shape[0]
    return np.pad(tile, ((0, pad), (0, 0), (0, 0)), constant_values=255) if pad > 0 else tile


def hstack_tiles(tiles: Sequence[tuple[str, np.ndarray]]) -> np.ndarray:
    """[(title, (H, W_i, 3) uint8)] -> one (18 + H, sum W_i + gaps, 3) uint8 image with a title above each tile."""
    height = max(t.shape[0] for _, t in tiles)
    title_px = int(np.clip(height / 8, 12, 28))
    columns = []
    for title, tile in tiles:
        column = np.concatenate([title_strip(tile.shape[1], title, title_px), _pad_to_height(tile, height)], axis=0)
        columns += [column, np.full((column.shape[0], GAP_PX, 3), 255, np.uint8)]
    return np.concatenate(columns[:-1], axis=1)


#: line colours of the sparsification plot, by confidence name (the oracle dashed in black)
CURVE_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


def sparsification_plot(curves: Mapping[str, Mapping], height: int, width: int | None = None) -> np.ndarray:
    """(height, width, 3) uint8: mean relative error (%) of the x % most confident pixels against x, one line per
    confidence of ``curves`` ({name: {"fractions", "curve", "oracle", "ause"}}, as
    :func:`mvsmamba.metrics.sparsification` gives them) and the oracle (the first curve's), AUSE in the legend. A
    confidence that ranks the errors falls from right to left, towards the oracle."""
    width = width or int(1.3 * height)
    dpi = 100
    font = float(np.clip(height / 22, 5, 10))
    figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
    axis = figure.add_axes((0.2, 0.2, 0.76, 0.74))
    oracle = None
    for (name, values), color in zip(curves.items(), CURVE_COLORS):
        kept = [100 * f for f in values["fractions"]]
        axis.plot(kept, values["curve"], color=color, lw=1.2, label=f"{name} (AUSE {values['ause']:.2g})")
        oracle = oracle or (kept, values["oracle"])
    if oracle is not None:
        axis.plot(*oracle, color="black", lw=1.0, ls="--", label="oracle")
    axis.set_xlim(100, 10)
    axis.set_ylim(bottom=0)
    axis.set_xlabel("most confident pixels kept (%)", fontsize=font)
    axis.set_ylabel("rel. error (%)", fontsize=font)
    axis.tick_params(labelsize=font * 0.9, length=2, pad=1)
    axis.legend(fontsize=font * 0.8, frameon=False, loc="upper right")
    return render(figure)


def depth_panel(image, depth, depth_gt=None, mask=None, confidence=None, depth_range: Sequence[float] | None = None,
                max_error: float | None = None, ranking_confidence=None,
                sparsification: Mapping[str, Mapping] | None = None) -> np.ndarray:
    """(H', W', 3) uint8 panel of one sample.

    image (3, H, W) in [0, 1]; depth, depth_gt, mask, confidence (H, W) (depth in mm). The prediction and the ground
    truth share ``depth_range`` (default: the ground truth's valid range, or the prediction's when there is no
    ground truth). Without ``depth_gt`` (test sets) the panel shows image, prediction and confidence only.
    ``ranking_confidence`` (H, W): the network's ranking confidence, a tile beside the paper's; ``sparsification``
    ({name: curve}, see :func:`sparsification_plot`): a plot of the sample's curves as the last tile.
    """
    has_gt = depth_gt is not None
    if has_gt and mask is None:
        mask = np.isfinite(to_numpy(depth_gt)) & (to_numpy(depth_gt) > 0)
    if depth_range is None:
        depth_range = value_range(depth_gt, mask) if has_gt else value_range(depth)
    tiles = [("reference image", image_to_rgb(image)), ("prediction", depth_to_rgb(depth, depth_range))]
    if has_gt:
        if max_error is None:  # from the data: the ERROR_PERCENTILE-th percentile, named in the tile's title
            max_error = error_range(np.abs(to_numpy(depth) - to_numpy(depth_gt)), mask)[1]
        tiles += [("ground truth", depth_to_rgb(depth_gt, depth_range, mask)),
                  (f"|error| 0-{max_error:.3g} mm", error_to_rgb(depth, depth_gt, mask, max_error))]
    if confidence is not None:
        tiles.append(("confidence", confidence_to_rgb(confidence)))
    if ranking_confidence is not None:
        tiles.append(("ranking confidence", confidence_to_rgb(ranking_confidence, label="ranking confidence")))
    if sparsification:
        tiles.append(("sparsification", sparsification_plot(sparsification, max(tiles[0][1].shape[0], 96))))
    return hstack_tiles(tiles)
