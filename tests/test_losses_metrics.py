"""Losses, depth metrics and the learning-rate schedule against hand computations."""
import math

import numpy as np
import pytest
import torch

from mvsmamba.models.losses import CrossEntropyLoss, L1Loss, stage_cross_entropy
from mvsmamba.metrics import DepthMetrics
from mvsmamba.training.schedulers import warmup_multistep, warmup_multistep_factor


def test_cross_entropy_picks_the_nearest_hypothesis():
    hypotheses = torch.tensor([900.0, 800.0, 700.0, 600.0]).view(1, 4, 1, 1).expand(1, 4, 1, 2)
    probability = torch.tensor([[0.1, 0.6], [0.2, 0.2], [0.3, 0.1], [0.4, 0.1]]).view(1, 4, 1, 2)
    gt = torch.tensor([[[690.0, 870.0]]])
    mask = torch.ones(1, 1, 2, dtype=torch.bool)
    expected = -(math.log(0.3 + 1e-6) + math.log(0.6 + 1e-6)) / 2
    assert stage_cross_entropy(probability, hypotheses, gt, mask).item() == pytest.approx(expected, rel=1e-5)
    mask[0, 0, 1] = False
    assert stage_cross_entropy(probability, hypotheses, gt, mask).item() == pytest.approx(-math.log(0.3 + 1e-6), rel=1e-4)


def stage_outputs(prob_value=0.25):
    out = {}
    for i, s in enumerate(("stage1", "stage2", "stage3", "stage4")):
        h = 2 ** i
        hyp = torch.linspace(900, 600, 4).view(1, 4, 1, 1).expand(1, 4, h, h).contiguous()
        out[s] = {"attn_weight": torch.full((1, 4, h, h), prob_value), "hypo_depth": hyp}
    return out


def test_all_masked_batch_gives_zero_loss_not_nan():
    out = stage_outputs()
    gt = {s: torch.full((1, 2 ** i, 2 ** i), 700.0) for i, s in enumerate(out)}
    mask = {s: torch.zeros_like(g) for s, g in gt.items()}
    for loss in (CrossEntropyLoss(), L1Loss()):
        total, per_stage = loss(out, gt, mask)
        assert total.item() == 0.0 and all(torch.isfinite(v) for v in per_stage.values())


def test_l1_uses_the_regressed_depth():
    out = stage_outputs()
    gt = {s: torch.full((1, 2 ** i, 2 ** i), 700.0) for i, s in enumerate(out)}
    mask = {s: torch.ones_like(g) for s, g in gt.items()}
    total, per_stage = L1Loss()(out, gt, mask)
    assert per_stage["stage1"].item() == pytest.approx(50.0, rel=1e-5)  # mean of hypotheses is 750
    assert total.item() == pytest.approx(200.0, rel=1e-5)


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


def test_warmup_multistep_schedule():
    assert warmup_multistep_factor(0, [10], 0.5, 500, 1 / 3) == pytest.approx(1 / 3)
    assert warmup_multistep_factor(250, [1000], 0.5, 500, 1 / 3) == pytest.approx(2 / 3)
    assert warmup_multistep_factor(600, [1000, 1200], 0.5, 500, 1 / 3) == 1.0
    assert warmup_multistep_factor(1100, [1000, 1200], 0.5, 500, 1 / 3) == 0.5
    assert warmup_multistep_factor(1300, [1000, 1200], 0.5, 500, 1 / 3) == 0.25
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    sched = warmup_multistep(opt, milestone_epochs=[10, 12, 14], steps_per_epoch=100, warmup_iters=0)
    lrs = []
    for _ in range(1500):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[999] == pytest.approx(1e-3) and lrs[1000] == pytest.approx(5e-4)
    assert lrs[1400] == pytest.approx(1.25e-4)
