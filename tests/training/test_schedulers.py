"""The learning-rate schedule against hand computations."""

import pytest
import torch

from mvsmamba.training.schedulers import warmup_multistep, warmup_multistep_factor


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
