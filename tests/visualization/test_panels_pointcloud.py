"""Image panels (with and without ground truth) and PLY point clouds for the viewers."""
import numpy as np
import pytest
import torch

from mvsmamba.visualization import depth_panel, load_points, subsample_points
from mvsmamba.visualization.panels import GAP_PX


def sample(h=32, w=40):
    gt = torch.linspace(500, 700, w).repeat(h, 1)
    return {"image": torch.rand(3, h, w), "depth": gt + 3.0, "depth_gt": gt, "mask": torch.ones(h, w),
            "confidence": torch.rand(h, w)}


def find_tile(panel, tile, start):
    """Column where ``tile`` (h, w, 3) appears in the panel's bottom rows at or after ``start``, or None."""
    h, w = tile.shape[:2]
    return next((x for x in range(start, panel.shape[1] - w + 1) if (panel[-h:, x:x + w] == tile).all()), None)


def test_full_panel_has_five_tiles_and_one_depth_scale():
    s = sample()
    perfect = depth_panel(s["image"], s["depth_gt"], s["depth_gt"], s["mask"], s["confidence"])
    assert perfect.dtype == np.uint8 and perfect.ndim == 3 and perfect.shape[0] > 32
    without_confidence = depth_panel(s["image"], s["depth"], s["depth_gt"], s["mask"])
    assert perfect.shape[1] > without_confidence.shape[1] > 4 * 40
    # a perfect prediction and its ground truth share one scale: the ground-truth tile repeats the prediction's
    prediction = perfect[-32:, 40 + GAP_PX:40 + GAP_PX + 40]
    assert find_tile(perfect, prediction, 2 * (40 + GAP_PX)) is not None
    # an offset prediction on the ground truth's scale is brighter than the ground truth, not rescaled onto it
    offset = depth_panel(s["image"], s["depth"], s["depth_gt"], s["mask"])
    assert find_tile(offset, offset[-32:, 40 + GAP_PX:40 + GAP_PX + 40], 2 * (40 + GAP_PX)) is None


def test_panel_without_ground_truth_shows_what_it_has():
    s = sample()
    only_prediction = depth_panel(s["image"], s["depth"])
    with_confidence = depth_panel(s["image"], s["depth"], confidence=s["confidence"])
    full = depth_panel(s["image"], s["depth"], s["depth_gt"], s["mask"], s["confidence"])
    assert only_prediction.shape[1] < with_confidence.shape[1] < full.shape[1]


def test_points_come_from_a_ply_file_or_arrays_and_are_subsampled_for_viewers(tmp_path):
    from mvsmamba.fusion.ply import write_ply

    rng = np.random.default_rng(0)
    points = rng.uniform(-100, 100, (50, 3)).astype(np.float32)
    colours = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    read_points, read_colours = load_points(write_ply(tmp_path / "cloud.ply", points, colours))
    assert np.allclose(read_points, points, atol=1e-4) and (read_colours == colours).all()
    six = load_points(np.concatenate([points, colours.astype(np.float32)], axis=1))
    assert np.allclose(six[0], points) and (six[1] == colours).all()
    assert load_points(points)[1] is None
    kept, kept_colours = subsample_points(read_points, read_colours, 10)
    assert kept.shape == (10, 3) and kept_colours.shape == (10, 3)
    assert subsample_points(points, None, 100)[0] is points
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        load_points(np.zeros((4, 2)))
