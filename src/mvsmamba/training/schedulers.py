"""Learning-rate schedules of the paper: linear warm-up, then step decay at given epochs (stepped per iteration)."""
from __future__ import annotations

from bisect import bisect_right
from typing import Sequence

import torch


def warmup_multistep_factor(step: int, milestones: Sequence[int], gamma: float, warmup_iters: int,
                            warmup_factor: float) -> float:
    """LR multiplier at iteration ``step``: warm-up from warmup_factor to 1 over warmup_iters, x gamma per milestone."""
    warmup = 1.0
    if step < warmup_iters:
        alpha = step / warmup_iters
        warmup = warmup_factor * (1 - alpha) + alpha
    return warmup * gamma ** bisect_right(list(milestones), step)


def warmup_multistep(optimizer: torch.optim.Optimizer, *, milestone_epochs: Sequence[int], steps_per_epoch: int,
                     gamma: float = 0.5, warmup_iters: int = 500,
                     warmup_factor: float = 1.0 / 3) -> torch.optim.lr_scheduler.LambdaLR:
    """The authors' WarmupMultiStepLR: milestones are epochs (e.g. 10, 12, 14 with gamma 0.5), counted in iterations."""
    milestones = [int(e) * int(steps_per_epoch) for e in milestone_epochs]
    if milestones != sorted(milestones):
        raise ValueError(f"milestone epochs must increase, got {list(milestone_epochs)}")
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: warmup_multistep_factor(step, milestones, gamma, warmup_iters, warmup_factor))
