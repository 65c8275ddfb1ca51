"""The losses against hand computations."""
import math

import pytest
import torch

from mvsmamba.models.losses import DepthCrossEntropyLoss, DepthL1Loss, stage_cross_entropy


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
    for loss in (DepthCrossEntropyLoss(), DepthL1Loss()):
        total, per_stage = loss(out, gt, mask)
        assert total.item() == 0.0 and all(torch.isfinite(v) for v in per_stage.values())


def test_l1_uses_the_regressed_depth():
    out = stage_outputs()
    gt = {s: torch.full((1, 2 ** i, 2 ** i), 700.0) for i, s in enumerate(out)}
    mask = {s: torch.ones_like(g) for s, g in gt.items()}
    total, per_stage = DepthL1Loss()(out, gt, mask)
    assert per_stage["stage1"].item() == pytest.approx(50.0, rel=1e-5)  # mean of hypotheses is 750
    assert total.item() == pytest.approx(200.0, rel=1e-5)
