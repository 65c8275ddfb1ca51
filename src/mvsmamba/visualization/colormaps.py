"""Depth, error and confidence colour maps with colour bars: numpy in, (H, W, 3) uint8 out (matplotlib's Agg canvas,
never pyplot, so they run in callbacks, worker processes and tests without a display)."""
from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import matplotlib
import matplotlib.image
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

#: colour of pixels without a value (NaN, inf, outside the mask): white, which none of the maps below ends on
INVALID_COLOR = (255, 255, 255)
DEPTH_CMAP = "viridis"
ERROR_CMAP = "magma"
CONFIDENCE_CMAP = "inferno"
#: the error map's default upper end: this percentile of the valid errors (a few outliers would wash it out)
ERROR_PERCENTILE = 95.0


def to_numpy(array) -> np.ndarray:
    """A torch tensor (any device, with grad) or array-like -> float64 numpy array."""
    if hasattr(array, "detach"):
        array = array.detach().float().cpu().numpy()
    return np.asarray(array, dtype=np.float64)


def valid_pixels(values: np.ndarray, mask=None) -> np.ndarray:
    """(H, W) bool: finite and, where a mask is given, mask > 0.5."""
    valid = np.isfinite(values)
    if mask is not None:
        valid &= to_numpy(mask) > 0.5
    return valid


def value_range(values, mask=None) -> tuple[float, float]:
    """(min, max) over the valid pixels; (0, 1) when there are none."""
    values = to_numpy(values)
    chosen = values[valid_pixels(values, mask)]
    if chosen.size == 0:
        return 0.0, 1.0
    return float(chosen.min()), float(chosen.max())


def colorize(values, value_range: Sequence[float], cmap: str = DEPTH_CMAP, mask=None,
             invalid_color: Sequence[int] = INVALID_COLOR) -> np.ndarray:
    """(H, W) values -> (H, W, 3) uint8: ``value_range[0]`` gets the map's first colour, ``value_range[1]`` its last,
    values outside are clipped; NaN/inf and masked-out pixels get ``invalid_color``."""
    values = to_numpy(values)
    low, high = (float(v) for v in value_range)
    valid = valid_pixels(values, mask)
    scaled = np.clip((np.where(valid, values, low) - low) / max(high - low, 1e-12), 0.0, 1.0)
    lut = (matplotlib.colormaps[cmap](np.linspace(0.0, 1.0, 256))[:, :3] * 255).round().astype(np.uint8)
    rgb = lut[np.round(scaled * 255).astype(np.int64)]
    rgb[~valid] = np.asarray(invalid_color, dtype=np.uint8)
    return rgb


def render(figure: Figure) -> np.ndarray:
    """A matplotlib figure -> (H, W, 3) uint8 at its own size and dpi."""
    canvas = figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else FigureCanvasAgg(figure)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def figure_png(figure: Figure) -> bytes:
    """A matplotlib figure as PNG bytes at its own size and dpi (for ``IPython.display.Image``: a Figure made
    without pyplot shows as text in Jupyter otherwise)."""
    buffer = io.BytesIO()
    canvas = figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else FigureCanvasAgg(figure)
    canvas.print_png(buffer)
    return buffer.getvalue()


def colorbar_strip(height: int, value_range: Sequence[float], cmap: str, label: str | None = None) -> np.ndarray:
    """(height, w, 3) uint8: a vertical colour bar with tick labels, to sit right of an image of that height."""
    font_px = float(np.clip(height / 18, 7, 18))
    dpi = 100
    bar_px = max(6, height // 20)
    label_px = int(font_px * (3.6 + (1.4 if label else 0.0)))
    width = bar_px + label_px + 6
    figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
    margin = min(0.45, font_px / height)  # room for the half-height of the top and bottom tick labels
    axis = figure.add_axes((2 / width, margin, bar_px / width, 1 - 2 * margin))
    low, high = (float(v) for v in value_range)
    gradient = np.linspace(0.0, 1.0, 256)[::-1, None]
    axis.imshow(gradient, aspect="auto", cmap=cmap, extent=(0, 1, low, high if high > low else low + 1))
    axis.set_xticks([])
    axis.yaxis.tick_right()
    axis.tick_params(labelsize=font_px * 72 / dpi, length=2, pad=1)
    if label:  # placed by hand: the automatic label position overlaps the tick labels on so narrow a figure
        figure.text((width - 1) / width, 0.5, label, rotation=90, ha="right", va="center",
                    fontsize=font_px * 72 / dpi)
    return render(figure)


#: maps shorter than this get their colour bar below them (a bar at their side would take a third of their width)
SIDE_BAR_MIN_HEIGHT = 160


def colorbar_below(width: int, value_range: Sequence[float], cmap: str, label: str | None = None) -> np.ndarray:
    """(h, width, 3) uint8: a horizontal colour bar with two or three tick labels and the label under them, to sit
    below an image of that width (for small maps)."""
    font_px = 7.0
    dpi = 100
    if label and width < 64 and "(" in label:  # too narrow for the words: the unit only
        label = label[label.index("(") + 1:label.rindex(")")]
    bar_px, ticks_px = 5, int(font_px * 1.5)
    height = bar_px + ticks_px + (int(font_px * 1.5) if label else 0) + 3
    figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
    side = min(0.3, 2.2 * font_px / width)  # room for half a tick label at each end
    axis = figure.add_axes((side, 1 - (bar_px + 1) / height, 1 - 2 * side, bar_px / height))
    low, high = (float(v) for v in value_range)
    axis.imshow(np.linspace(0.0, 1.0, 256)[None, :], aspect="auto", cmap=cmap,
                extent=(low, high if high > low else low + 1, 0, 1))
    axis.set_yticks([])
    for spine in axis.spines.values():  # a frame would hide the end colours of so short a bar
        spine.set_visible(False)
    axis.xaxis.set_major_locator(MaxNLocator(nbins=1 if width < 64 else 2 if width < 120 else 3, min_n_ticks=1))
    axis.tick_params(labelsize=font_px * 72 / dpi, length=2, pad=1)
    if label:
        figure.text(0.5, 1 / height, label, ha="center", va="bottom", fontsize=font_px * 72 / dpi)
    return render(figure)


def with_colorbar(rgb: np.ndarray, value_range: Sequence[float], cmap: str, label: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 -> the image with its colour bar: on the right, (H, W + w, 3), for maps at least
    SIDE_BAR_MIN_HEIGHT tall; below, (H + h, W, 3), for smaller ones. The image's pixels are unchanged."""
    if rgb.shape[0] >= SIDE_BAR_MIN_HEIGHT:
        return np.concatenate([rgb, colorbar_strip(rgb.shape[0], value_range, cmap, label)], axis=1)
    return np.concatenate([rgb, colorbar_below(rgb.shape[1], value_range, cmap, label)], axis=0)


def depth_to_rgb(depth, depth_range: Sequence[float] | None = None, mask=None, cmap: str = DEPTH_CMAP,
                 colorbar: bool = True, label: str | None = "depth (mm)") -> np.ndarray:
    """depth (H, W) mm -> (H, W[+bar], 3) uint8; depth_range (min, max) mm, default the valid pixels' range (pass
    one range to several maps to share the colour scale)."""
    depth = to_numpy(depth)
    depth_range = tuple(depth_range) if depth_range is not None else value_range(depth, mask)
    rgb = colorize(depth, depth_range, cmap, mask)
    return with_colorbar(rgb, depth_range, cmap, label) if colorbar else rgb


def error_range(error, mask=None) -> tuple[float, float]:
    """(0, the ERROR_PERCENTILE-th percentile of the valid errors) (mm)."""
    error = to_numpy(error)
    chosen = error[valid_pixels(error, mask)]
    high = float(np.percentile(chosen, ERROR_PERCENTILE)) if chosen.size else 1.0
    return 0.0, max(high, 1e-6)


def error_to_rgb(depth, depth_gt, mask=None, max_error: float | None = None, cmap: str = ERROR_CMAP,
                 colorbar: bool = True, label: str | None = "|error| (mm)") -> np.ndarray:
    """|depth - depth_gt| (H, W) mm over the mask -> (H, W[+bar], 3) uint8, from 0 to ``max_error`` (default: see
    :func:`error_range`); pixels outside the mask get INVALID_COLOR."""
    error = np.abs(to_numpy(depth) - to_numpy(depth_gt))
    scale = (0.0, float(max_error)) if max_error is not None else error_range(error, mask)
    rgb = colorize(error, scale, cmap, mask)
    return with_colorbar(rgb, scale, cmap, label) if colorbar else rgb


def confidence_to_rgb(confidence, cmap: str = CONFIDENCE_CMAP, colorbar: bool = True,
                      label: str | None = "confidence") -> np.ndarray:
    """confidence (H, W) in [0, 1] (the final-stage max probability) -> (H, W[+bar], 3) uint8 on the range 0..1."""
    rgb = colorize(confidence, (0.0, 1.0), cmap)
    return with_colorbar(rgb, (0.0, 1.0), cmap, label) if colorbar else rgb


def image_to_rgb(image) -> np.ndarray:
    """An image (3, H, W) or (H, W, 3) float in [0, 1] -> (H, W, 3) uint8."""
    image = to_numpy(image)
    if image.ndim == 3 and image.shape[0] == 3 and image.shape[-1] != 3:
        image = image.transpose(1, 2, 0)
    return (np.clip(np.nan_to_num(image), 0.0, 1.0) * 255).round().astype(np.uint8)


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write (H, W, 3) uint8 as PNG (creating the folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, rgb)
    return path


def save_depth_png(path: str | Path, depth, depth_range: Sequence[float] | None = None, mask=None,
                   cmap: str = DEPTH_CMAP, colorbar: bool = True) -> Path:
    """Depth map (H, W) mm -> PNG with a colour bar (see :func:`depth_to_rgb`); returns the path."""
    return save_png(path, depth_to_rgb(depth, depth_range, mask, cmap, colorbar))


def save_confidence_png(path: str | Path, confidence, cmap: str = CONFIDENCE_CMAP, colorbar: bool = True) -> Path:
    """Confidence map (H, W) in [0, 1] -> PNG with a colour bar; returns the path."""
    return save_png(path, confidence_to_rgb(confidence, cmap, colorbar))
