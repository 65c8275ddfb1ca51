"""Depth, error and confidence colour maps: the ends of the scale, invalid pixels, colour bars, PNG files."""
import matplotlib
import matplotlib.image
import numpy as np
import pytest
import torch

from mvsmamba.visualization import (
    INVALID_COLOR,
    colorize,
    confidence_to_rgb,
    depth_to_rgb,
    error_to_rgb,
    save_confidence_png,
    save_depth_png,
)


def map_colour(cmap, at):
    return (np.asarray(matplotlib.colormaps[cmap](at)[:3]) * 255).round().astype(np.uint8)


def ramp(h=32, w=48, low=425.0, high=935.0):
    return np.tile(np.linspace(low, high, w), (h, 1))


@pytest.mark.parametrize("cmap", ["viridis", "magma", "inferno", "turbo"])
def test_range_ends_get_the_maps_first_and_last_colours(cmap):
    rgb = colorize(ramp(), (425.0, 935.0), cmap)
    assert rgb.dtype == np.uint8 and rgb.shape == (32, 48, 3)
    assert (rgb[:, 0] == map_colour(cmap, 0.0)).all()
    assert (rgb[:, -1] == map_colour(cmap, 1.0)).all()
    clipped = colorize(np.array([[0.0, 1e6]]), (425.0, 935.0), cmap)  # outside the range: clipped to the ends
    assert (clipped[0, 0] == map_colour(cmap, 0.0)).all() and (clipped[0, 1] == map_colour(cmap, 1.0)).all()


def test_depth_map_defaults_to_the_valid_range_and_takes_tensors():
    depth = torch.from_numpy(ramp()).float()
    rgb = depth_to_rgb(depth, colorbar=False)
    assert (rgb[:, 0] == map_colour("viridis", 0.0)).all() and (rgb[:, -1] == map_colour("viridis", 1.0)).all()
    mask = np.ones((32, 48))
    mask[:, -8:] = 0  # the masked-out end does not stretch the range
    assert (depth_to_rgb(depth, mask=mask, colorbar=False)[:, -9] == map_colour("viridis", 1.0)).all()


def test_nan_inf_and_masked_pixels_get_the_invalid_colour():
    depth = ramp()
    depth[0, 0], depth[1, 1], depth[2, 2] = np.nan, np.inf, -np.inf
    mask = np.ones_like(depth)
    mask[3, 3] = 0
    rgb = depth_to_rgb(depth, (425.0, 935.0), mask=mask, colorbar=False)
    for r in range(4):
        assert tuple(rgb[r, r]) == INVALID_COLOR
    assert (rgb[4:, 4:] != np.asarray(INVALID_COLOR)).any(axis=-1).all()
    assert tuple(depth_to_rgb(np.full((4, 4), np.nan), colorbar=False)[0, 0]) == INVALID_COLOR  # nothing valid


@pytest.mark.parametrize("height,width,side", [(200, 48, True), (128, 160, False), (64, 64, False), (48, 56, False)])
def test_colour_bar_sits_beside_tall_maps_and_below_small_ones_and_leaves_the_pixels_alone(height, width, side):
    depth = ramp(height, width)
    plain = depth_to_rgb(depth, colorbar=False)
    with_bar = depth_to_rgb(depth)
    if side:
        assert with_bar.shape[0] == height and with_bar.shape[1] > width + 5
        bar = with_bar[:, width:]
    else:  # below: the map keeps its whole width, and the strip is shorter than the map is tall
        assert with_bar.shape[1] == width and height < with_bar.shape[0] <= height + 30
        bar = with_bar[height:]
    assert (with_bar[:height, :width] == plain).all()
    for end in (0.0, 1.0):  # the bar shows both ends of the map (resampled, so nearly)
        assert (np.abs(bar.astype(int) - map_colour("viridis", end)).max(axis=-1) <= 16).any()
    # nothing drawn touches the strip's outer edges: no tick label or axis label is clipped
    outer = np.concatenate([bar[-1], bar[:, -1]] + ([bar[:, 0]] if not side else []))
    assert (outer >= 200).all(), "a label runs off the strip"


def test_error_map_runs_from_zero_to_max_error_over_the_mask():
    gt = ramp()
    depth = gt.copy()
    depth[:, -1] += 10.0
    mask = np.ones_like(gt)
    mask[0] = 0
    rgb = error_to_rgb(depth, gt, mask, max_error=10.0, colorbar=False)
    assert (rgb[1:, 0] == map_colour("magma", 0.0)).all() and (rgb[1:, -1] == map_colour("magma", 1.0)).all()
    assert (rgb[0] == np.asarray(INVALID_COLOR)).all()
    assert error_to_rgb(depth, gt, mask).shape[0] > 48  # default range (a percentile) and colour bar (below)


def test_confidence_map_is_on_zero_to_one():
    confidence = np.array([[0.0, 1.0, 0.5]])
    rgb = confidence_to_rgb(confidence, colorbar=False)
    assert (rgb[0, 0] == map_colour("inferno", 0.0)).all() and (rgb[0, 1] == map_colour("inferno", 1.0)).all()


def test_pngs_with_colour_bars_are_written(tmp_path):
    depth_png = save_depth_png(tmp_path / "depth" / "00000000.png", ramp(64, 80), depth_range=(425.0, 935.0))
    confidence_png = save_confidence_png(tmp_path / "confidence.png", np.random.default_rng(0).random((64, 80)))
    for path in (depth_png, confidence_png):
        image = matplotlib.image.imread(path)
        assert image.shape[0] > 64 and image.shape[1] == 80  # a small map: its colour bar below it
