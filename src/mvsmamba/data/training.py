"""What every training-set reader shares: reproducible per-sample randomness, robust source selection, colour jitter
and per-stage tensors. One implementation, used by each layout's reader."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch.utils.data import get_worker_info
from torchvision.transforms import functional as TF



class SampleRandomness:
    """A generator per sample draw.

    Inside training (the data module's :class:`~mvsmamba.data.sampling.EpochSampler` calls :meth:`set_epoch`
    through :class:`~mvsmamba.data.sampling.EpochKeyed`): ``default_rng(SeedSequence([seed, idx, epoch]))``, a
    function of the seed, the sample and the epoch only, so a resumed run draws what the uninterrupted one drew, with
    any number of workers. Outside it (``epoch`` None, e.g. ``dataset[i]`` in a notebook):
    ``default_rng(SeedSequence([seed, idx, visit, base]))`` with ``visit`` counting earlier draws of ``idx`` and
    ``base`` the DataLoader worker's per-epoch base seed (0 in the main process), so repeated draws differ.
    """

    def __init__(self, seed: int):
        self.seed = int(seed)
        self.epoch: int | None = None
        self._visits: dict[int, int] = {}

    def set_epoch(self, epoch: int | None) -> None:
        self.epoch = None if epoch is None else int(epoch)

    def __call__(self, idx: int) -> np.random.Generator:
        if self.epoch is not None:
            return np.random.default_rng(np.random.SeedSequence([self.seed, idx, self.epoch, 1]))
        visit = self._visits.get(idx, 0)
        self._visits[idx] = visit + 1
        info = get_worker_info()
        base = 0 if info is None else (info.seed - info.id) % 2**64
        return np.random.default_rng(np.random.SeedSequence([self.seed, idx, visit, base]))


def choose_sources(sources: Sequence[int], ranked: Sequence[int], needed: int, rng: np.random.Generator, *,
                   robust: bool, n_candidates: int,
                   scale_range: tuple[float, float] | None) -> tuple[list[int], float]:
    """The sources of one sample and its depth scale: the first ``needed`` in pair order, or under robust training
    ``needed`` drawn from the ``n_candidates`` best-ranked and a scale ~ U(scale_range) (1 when None)."""
    if not robust:
        return list(sources[:needed]), 1.0
    pool = list(ranked[:n_candidates])
    picked = rng.choice(len(pool), size=needed, replace=False)
    scale = 1.0 if scale_range is None else float(rng.uniform(*scale_range))
    return [pool[i] for i in picked], scale


def jitter_colours(img: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """torchvision's ColorJitter(brightness=0.5, contrast=0.5) — factors ~ U(0.5, 1.5), random order — drawn from
    ``rng`` so samples are reproducible. img (3, H, W) in [0, 1]."""
    brightness, contrast = rng.uniform(0.5, 1.5, size=2)
    ops = (lambda x: TF.adjust_brightness(x, float(brightness)), lambda x: TF.adjust_contrast(x, float(contrast)))
    for i in rng.permutation(2):
        img = ops[i](img)
    return img
