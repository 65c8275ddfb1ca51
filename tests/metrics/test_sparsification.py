"""The sparsification curve and AUSE against a plain sort, at their limits (oracle, random, reversed), pooled over
batches and processes, and the callback that reports them per split."""
import numpy as np
import pytest
import torch

from mvsmamba.metrics import FRACTIONS, SparsificationMetric, sparsification
from mvsmamba.metrics.sparsification import CONFIDENCE_BINS, LOG_CONFIDENCE_RANGE, sparsification_from_histograms


def numpy_curve(error: np.ndarray, confidence: np.ndarray) -> list[float]:
    """Mean error of the f x N most confident pixels, by a plain stable sort (the reference)."""
    order = np.argsort(-confidence, kind="stable")
    return [float(error[order][:int(round(f * len(error)))].mean()) for f in FRACTIONS]


def scene(n: int, seed: int = 0):
    """One (1, 1, n) 'view': depth, ground truth, mask, and errors (%) spread over 3 decades, each distinct."""
    rng = np.random.default_rng(seed)
    error = rng.permutation(np.logspace(-1.5, 1.5, n))  # %: 0.03 - 30, 0.003 decades apart (> an error bin)
    depth_gt = rng.uniform(1.0, 50.0, n)
    depth = depth_gt * (1 + np.where(rng.uniform(size=n) < 0.5, 1, -1) * error / 100)
    t = lambda a: torch.tensor(a, dtype=torch.float64).reshape(1, 1, n)  # noqa: E731
    return t(depth), t(depth_gt), torch.ones(1, 1, n), error


def distinct_confidence(score: np.ndarray) -> np.ndarray:
    """A confidence in (0, 1] in the order of ``score`` (highest first), each value in a bin of its own."""
    rank = np.argsort(np.argsort(-score, kind="stable"), kind="stable")
    return np.exp(-LOG_CONFIDENCE_RANGE * (rank + 0.5) / CONFIDENCE_BINS)


def test_curve_and_oracle_equal_a_plain_sort():
    depth, depth_gt, mask, error = scene(1000)
    score = np.random.default_rng(1).normal(size=1000) - 0.02 * error  # ranks the errors, loosely
    confidence = distinct_confidence(score)
    result = sparsification(depth, depth_gt, mask, torch.tensor(confidence).reshape(1, 1, -1))
    assert result["curve"] == pytest.approx(numpy_curve(error, confidence), rel=1e-9)
    assert result["oracle"] == pytest.approx(numpy_curve(error, -error), rel=1e-9)
    gap = np.array(result["curve"]) - np.array(result["oracle"])
    assert result["ause"] == pytest.approx(np.sum(0.1 * (gap[1:] + gap[:-1]) / 2), rel=1e-9)
    assert result["top50_over_all"] == pytest.approx(result["curve"][5] / result["curve"][0])
    assert result["curve"][0] == pytest.approx(error.mean(), rel=1e-9)
    assert result["pixels"] == 1000


def test_an_oracle_confidence_has_no_area_and_a_reversed_one_the_most():
    depth, depth_gt, mask, error = scene(1000)
    oracle = sparsification(depth, depth_gt, mask, torch.tensor(distinct_confidence(-error)).reshape(1, 1, -1))
    assert oracle["ause"] == pytest.approx(0.0, abs=1e-9)
    assert oracle["top50_over_all"] == pytest.approx(oracle["oracle_top50_over_all"])
    reversed_ = sparsification(depth, depth_gt, mask, torch.tensor(distinct_confidence(error)).reshape(1, 1, -1))
    assert reversed_["ause"] > 5.0 and reversed_["top50_over_all"] > 1.5
    assert np.all(np.diff(reversed_["curve"]) > 0)  # keeping the most confident keeps the worst


def test_a_random_confidence_gives_a_flat_curve():
    rng = np.random.default_rng(2)
    depth_gt = torch.tensor(rng.uniform(1, 10, (4, 100, 100)))
    depth = depth_gt * (1 + torch.tensor(rng.exponential(0.02, (4, 100, 100))))
    result = sparsification(depth, depth_gt, torch.ones(4, 100, 100), torch.tensor(rng.uniform(size=(4, 100, 100))))
    assert max(abs(c / result["curve"][0] - 1) for c in result["curve"]) < 0.05
    assert result["oracle"][5] < 0.4 * result["oracle"][0]


def test_pixels_of_one_bin_are_split_at_their_mean_error():
    # every pixel equally confident: any kept fraction has the mean error of all, as any order of ties would on average
    depth, depth_gt, mask, error = scene(1000)
    result = sparsification(depth, depth_gt, mask, torch.full((1, 1, 1000), 0.7))
    assert result["curve"] == pytest.approx([error.mean()] * len(FRACTIONS), rel=1e-9)


def test_batches_and_processes_pool_exactly():
    depth, depth_gt, mask, error = scene(1000)
    confidence = torch.tensor(distinct_confidence(np.random.default_rng(3).normal(size=1000))).reshape(1, 1, -1)
    whole = sparsification(depth, depth_gt, mask, confidence)
    halves = [SparsificationMetric(), SparsificationMetric()]  # two processes, each with half the pixels
    for metric, part in zip(halves, (slice(0, 400), slice(400, 1000))):
        metric.update(depth[..., part], depth_gt[..., part], mask[..., part], confidence[..., part])
    names = ("confidence_count", "confidence_error", "error_count", "error_total")
    summed = [getattr(halves[0], n) + getattr(halves[1], n) for n in names]  # what the DDP reduction does
    pooled = sparsification_from_histograms(*summed)
    for key in ("curve", "oracle"):
        assert pooled[key] == pytest.approx(whole[key], rel=1e-12)
    assert pooled["ause"] == pytest.approx(whole["ause"], rel=1e-12)


def test_masked_pixels_do_not_count_and_shapes_must_agree():
    depth, depth_gt, mask, error = scene(1000)
    mask[..., 500:] = 0
    confidence = torch.tensor(distinct_confidence(-error)).reshape(1, 1, -1)
    result = sparsification(depth, depth_gt, mask, confidence)
    assert result["pixels"] == 500 and result["curve"][0] == pytest.approx(error[:500].mean(), rel=1e-9)
    with pytest.raises(ValueError, match="one shape"):
        SparsificationMetric().update(depth, depth_gt, mask, confidence[..., :10])
    empty = sparsification(depth, depth_gt, torch.zeros_like(mask), confidence)
    assert empty["pixels"] == 0 and np.isnan(empty["ause"])


def test_the_callback_reports_each_confidence_per_split():
    from types import SimpleNamespace

    from mvsmamba.training.callbacks import DepthMetricsCallback

    depth, depth_gt, mask, error = scene(1000)
    outputs = {"depth": depth.float(), "depth_gt": depth_gt.float(), "mask": mask,
               "ranking_confidence": torch.tensor(distinct_confidence(-error)).reshape(1, 1, -1).float(),
               "confidence": torch.tensor(distinct_confidence(error)).reshape(1, 1, -1).float()}
    callback = DepthMetricsCallback(per_scene=False)
    trainer = SimpleNamespace(sanity_checking=False)
    module = SimpleNamespace(device=torch.device("cpu"), log_dict=lambda *a, **k: None)
    callback.setup(trainer, module)
    callback.on_validation_batch_end(trainer, module, outputs, {}, 0)
    callback.on_validation_epoch_end(trainer, module)
    ranked = callback.sparsification["val"]
    assert set(ranked) == {"ranking_confidence", "confidence"}
    assert ranked["ranking_confidence"]["ause"] < 0.01 < 5 < ranked["confidence"]["ause"]
    assert "test" not in callback.sparsification


def test_the_callback_ranks_each_test_scene_within_itself():
    """Scene "sorted" has a confidence that orders its errors, scene "reversed" one that inverts them; each scene's
    figures are those of its own views alone, over its two batches."""
    from types import SimpleNamespace

    from mvsmamba.training.callbacks import DepthMetricsCallback

    callback = DepthMetricsCallback()
    trainer = SimpleNamespace(sanity_checking=False)
    module = SimpleNamespace(device=torch.device("cpu"), log_dict=lambda *a, **k: None)
    callback.setup(trainer, module)
    callback.on_test_epoch_start(trainer, module)
    views = {}
    for step, (name, sign, seed) in enumerate([("sorted", -1, 0), ("reversed", 1, 1), ("sorted", -1, 2)]):
        depth, depth_gt, mask, error = scene(1000, seed)
        ranking = torch.tensor(distinct_confidence(sign * error)).reshape(1, 1, -1).float()
        outputs = {"depth": depth.float(), "depth_gt": depth_gt.float(), "mask": mask, "ranking_confidence": ranking}
        callback.on_test_batch_end(trainer, module, outputs, {"scan": [name]}, step)
        views.setdefault(name, []).append((depth.float(), depth_gt.float(), mask, ranking))
    callback.on_test_epoch_end(trainer, module)
    for name, parts in views.items():
        alone = sparsification(*(torch.cat(column, dim=-1) for column in zip(*parts)))
        assert callback.scenes[name]["ranking_ause"] == pytest.approx(alone["ause"], rel=1e-9)
        assert callback.scenes[name]["ranking_top50_over_all"] == pytest.approx(alone["top50_over_all"], rel=1e-9)
        assert callback.scenes[name]["views"] == len(parts)
    assert callback.scenes["sorted"]["ranking_top50_over_all"] < 1 / 3 < callback.scenes["reversed"]["ranking_top50_over_all"]


def test_the_panel_shows_the_ranking_confidence_and_the_curves():
    from mvsmamba.visualization import depth_panel

    depth, depth_gt, mask, error = scene(96 * 128)
    shape = (96, 128)
    depth, depth_gt, mask = (t.reshape(shape).float() for t in (depth, depth_gt, mask))
    ranking = torch.tensor(distinct_confidence(-error)).reshape(shape).float()
    curves = {"ranking": sparsification(depth, depth_gt, mask, ranking)}
    plain = depth_panel(torch.rand(3, *shape), depth, depth_gt, mask, ranking)
    full = depth_panel(torch.rand(3, *shape), depth, depth_gt, mask, ranking, ranking_confidence=ranking,
                       sparsification=curves)
    assert full.shape[0] == plain.shape[0] and full.shape[1] > plain.shape[1] + 2 * shape[1]
    assert full.dtype == np.uint8
