"""The depth metrics against numpy."""
import numpy as np
import pytest
import torch

from mvsmamba.metrics import DepthMetrics


def test_depth_metrics_against_numpy():
    rng = np.random.default_rng(0)
    depth_gt = rng.uniform(425, 935, size=(3, 8, 8))
    depth = depth_gt + rng.normal(0, 3, size=depth_gt.shape)
    mask = rng.uniform(size=depth_gt.shape) > 0.3
    metric = DepthMetrics()
    for b in range(3):  # accumulation over batches equals one pass over all pixels
        metric.update(torch.tensor(depth[b:b + 1]), torch.tensor(depth_gt[b:b + 1]), torch.tensor(mask[b:b + 1]))
    result = metric.compute()
    err = np.abs(depth - depth_gt)[mask]
    assert result["mae"].item() == pytest.approx(err.mean(), rel=1e-5)
    assert result["rmse"].item() == pytest.approx(np.sqrt((err ** 2).mean()), rel=1e-5)
    for t in (1, 2, 4):
        assert result[f"prec_{t}mm"].item() == pytest.approx(100 * (err < t).mean(), rel=1e-5)


def test_depth_metrics_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="one shape"):
        DepthMetrics().update(torch.zeros(1, 4, 4), torch.zeros(1, 4, 5), torch.ones(1, 4, 4))


def test_relative_metrics_against_numpy_and_free_of_scale():
    rng = np.random.default_rng(1)
    depth_gt = rng.uniform(100, 900, size=(2, 8, 8))
    depth = depth_gt * (1 + rng.normal(0, 0.015, size=depth_gt.shape))
    mask = rng.uniform(size=depth_gt.shape) > 0.2
    results = []
    for scale in (1.0, 37.0):  # the same scene in other units
        metric = DepthMetrics()
        metric.update(torch.tensor(depth * scale), torch.tensor(depth_gt * scale), torch.tensor(mask))
        results.append({k: v.item() for k, v in metric.compute().items()})
    relative = (np.abs(depth - depth_gt) / depth_gt)[mask]
    assert results[0]["rel_mae"] == pytest.approx(100 * relative.mean(), rel=1e-5)
    assert results[0]["prec_1pct"] == pytest.approx(100 * (relative < 0.01).mean(), rel=1e-5)
    assert results[0]["prec_2pct"] == pytest.approx(100 * (relative < 0.02).mean(), rel=1e-5)
    for key in ("rel_mae", "prec_1pct", "prec_2pct"):
        assert results[1][key] == pytest.approx(results[0][key], rel=1e-5)
    assert results[1]["mae"] == pytest.approx(37.0 * results[0]["mae"], rel=1e-5)


def test_scene_metrics_pool_by_pixels_into_the_split_figures():
    from mvsmamba.metrics import metrics_from_views, scene_metrics, view_sums

    rng = np.random.default_rng(2)
    views = []
    for scene, n_views, noise in (("a", 3, 1.0), ("b", 2, 6.0)):  # scenes of unlike error and size
        for _ in range(n_views):
            gt = torch.tensor(rng.uniform(425, 935, size=(6, 7)))
            depth = gt + torch.tensor(rng.normal(0, noise, size=gt.shape))
            mask = torch.tensor(rng.uniform(size=gt.shape) > 0.4)
            views.append((scene, {"sums": view_sums(depth, gt, mask, (1, 2, 4))}, depth, gt, mask))
    views.insert(1, ("c", {"sums": None}, None, None, None))  # a view without ground truth counts nowhere
    scenes = scene_metrics([(scene, record) for scene, record, *_ in views], (1, 2, 4))
    assert list(scenes) == ["a", "b"] and [scenes[s]["views"] for s in scenes] == [3, 2]
    for scene in scenes:  # each scene's figures are those of its pixels alone
        err = torch.cat([(d - g)[m].abs() for s, _, d, g, m in views if s == scene])
        assert scenes[scene]["pixels"] == err.numel()
        assert scenes[scene]["mae"] == pytest.approx(err.mean().item(), rel=1e-6)
        assert scenes[scene]["prec_2mm"] == pytest.approx(100 * (err < 2).double().mean().item(), rel=1e-6)
    assert scenes["b"]["mae"] > 3 * scenes["a"]["mae"]
    split = metrics_from_views([record for _, record, *_ in views], (1, 2, 4))
    pooled = sum(s["mae"] * s["pixels"] for s in scenes.values()) / sum(s["pixels"] for s in scenes.values())
    assert split["mae"] == pytest.approx(pooled, rel=1e-6)
