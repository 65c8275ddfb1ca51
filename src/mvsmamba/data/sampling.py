"""Training-set order and augmentation as functions of (seed, epoch), and a DataLoader that resumes mid-epoch; what
every training-set reader shares (per-sample randomness, robust source selection, colour jitter, per-stage tensors).

A run killed in the middle of an epoch and resumed from its checkpoint must see the batches the uninterrupted run
would have seen next: :class:`EpochSampler` draws the order from (seed, epoch) alone and yields ``(epoch, index)``
keys, :class:`EpochKeyed` hands the epoch to the data set's randomness before each draw (so this also holds in
persistent DataLoader workers), and :class:`ResumableDataLoader` stores (epoch, batches done) in Lightning's
checkpoint and skips those batches when it is restored.

With ``view_counts`` the sampler also draws each batch's number of source views (one network for a stereo pair and
a multi-view set): one count per batch, so every sample of a batch has the same V, a function of (seed, epoch,
batch) like the order, so a resumed run draws the counts the uninterrupted one drew.
"""
from __future__ import annotations

from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, get_worker_info
from torchvision.transforms import functional as TF

from mvsmamba.data.io import MVSDataError


SOURCE_VIEW_KEYS = ("min", "max", "weights")


def source_view_range(option: Any, most: int) -> tuple[int, int] | None:
    """The data option ``source_views`` (``{min: 1, max: 4}``, optionally ``weights``; or None) as (low, high)
    within 1..``most``."""
    if option is None:
        return None
    if hasattr(option, "keys") and set(option.keys()) - set(SOURCE_VIEW_KEYS):
        raise MVSDataError(f"source_views must be {{min: <int>, max: <int>}}, optionally with weights: a list, one "
                           f"per count; got the keys {sorted(option.keys())}")
    try:
        low, high = int(option["min"]), int(option["max"])
    except (KeyError, TypeError, ValueError):
        raise MVSDataError(f"source_views must be {{min: <int>, max: <int>}}, got {option!r}") from None
    if not 1 <= low <= high <= most:
        raise MVSDataError(f"source_views {{min: {low}, max: {high}}} must satisfy 1 <= min <= max <= n_views-1 "
                           f"= {most}")
    return low, high


def source_view_weights(option: Any, counts: tuple[int, int] | None) -> tuple[float, ...] | None:
    """The probabilities of drawing low, low + 1, ..., high source views from ``source_views.weights`` (one
    non-negative relative weight per count of ``counts`` = (low, high)); None: the uniform draw."""
    weights = None if option is None or counts is None or not hasattr(option, "get") else option.get("weights")
    if weights is None:
        return None
    low, high = counts
    try:
        values = np.asarray([float(w) for w in weights], dtype=np.float64)
    except (TypeError, ValueError):
        raise MVSDataError(f"source_views.weights must be a list of numbers, got {weights!r}") from None
    if len(values) != high - low + 1 or not np.all(np.isfinite(values)) or np.any(values < 0) or values.sum() <= 0:
        raise MVSDataError(f"source_views.weights needs {high - low + 1} non-negative weights, one for each of "
                           f"{low}..{high} sources, not all zero; got {list(weights)!r}")
    return tuple(float(v) for v in values / values.sum())


class EpochSampler(Sampler):
    """``num_samples`` indices of ``range(size)`` per epoch (all of them when None), shuffled by (seed, epoch) or in
    order, yielded as ``(epoch, index)``. Lightning calls :meth:`set_epoch` at the start of every epoch.

    ``view_counts`` (low, high): keys are ``(epoch, index, sources)`` instead, ``sources`` drawn from low..high
    once per ``batch_size`` consecutive samples (:meth:`source_counts`): uniformly, or with the probabilities
    ``view_weights`` (one per count)."""

    def __init__(self, size: int, num_samples: int | None = None, shuffle: bool = True, seed: int = 0,
                 view_counts: tuple[int, int] | None = None, batch_size: int = 1,
                 view_weights: Sequence[float] | None = None):
        if size <= 0:
            raise ValueError("EpochSampler needs a non-empty data set")
        self.size = int(size)
        self.num_samples = self.size if num_samples is None else int(num_samples)
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.view_counts = None if view_counts is None else (int(view_counts[0]), int(view_counts[1]))
        if self.view_counts is not None and not 1 <= self.view_counts[0] <= self.view_counts[1]:
            raise ValueError(f"view_counts must be 1 <= low <= high, got {view_counts}")
        self.view_weights = None if view_weights is None else np.asarray(view_weights, dtype=np.float64)
        if self.view_weights is not None and (self.view_counts is None or len(self.view_weights) !=
                                              self.view_counts[1] - self.view_counts[0] + 1):
            raise ValueError(f"view_weights needs one probability per count of view_counts {view_counts}, got "
                             f"{list(view_weights)}")
        self.batch_size = int(batch_size)
        self.epoch = 0
        self._skip = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, samples_done: int) -> None:
        """The next iteration continues ``epoch`` after its first ``samples_done`` samples."""
        self.epoch, self._skip = int(epoch), int(samples_done)

    def order(self, epoch: int) -> np.ndarray:
        """(num_samples,) indices of ``epoch`` (whole permutations, repeated when num_samples > size)."""
        if not self.shuffle:
            return np.arange(self.num_samples) % self.size
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, 0x5EED]))
        rounds = -(-self.num_samples // self.size)
        return np.concatenate([rng.permutation(self.size) for _ in range(rounds)])[:self.num_samples]

    def source_counts(self, epoch: int) -> np.ndarray:
        """(num_samples,) source views of each sample of ``epoch``: one draw from ``view_counts`` per batch."""
        low, high = self.view_counts
        batches = -(-self.num_samples // self.batch_size)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, 0x71E5]))
        if self.view_weights is None:  # the uniform draw of before, unchanged: runs recorded with it resume alike
            drawn = rng.integers(low, high + 1, size=batches)
        else:
            drawn = rng.choice(np.arange(low, high + 1), size=batches, p=self.view_weights / self.view_weights.sum())
        return np.repeat(drawn, self.batch_size)[:self.num_samples]

    def __iter__(self) -> Iterator[tuple[int, ...]]:
        epoch, skip = self.epoch, self._skip
        self._skip = 0
        order = self.order(epoch)[skip:]
        if self.view_counts is None:
            for index in order:
                yield epoch, int(index)
            return
        for index, sources in zip(order, self.source_counts(epoch)[skip:]):
            yield epoch, int(index), int(sources)

    def __len__(self) -> int:
        return self.num_samples


class DatasetWrapper(Dataset):
    """A data set in front of ``dataset``: same length, and its attributes (samples, scan_pairs, ...) show through."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getattr__(self, name: str) -> Any:
        if name == "dataset":  # not yet set (unpickling in a worker)
            raise AttributeError(name)
        return getattr(self.dataset, name)


class EpochKeyed(DatasetWrapper):
    """Takes the ``(epoch, index)`` or ``(epoch, index, sources)`` keys of :class:`EpochSampler`: sets the wrapped
    data set's epoch (if it has ``set_epoch``) and its number of source views (``set_source_count``, which a data
    set with ``source_views`` has) and returns its sample ``index``; a plain integer key reads the sample as it is."""

    def __getitem__(self, key: int | tuple[int, ...]) -> dict:
        if isinstance(key, tuple):
            epoch, key, *sources = key
            set_epoch = getattr(self.dataset, "set_epoch", None)
            if set_epoch is not None:
                set_epoch(epoch)
            if sources:
                self.dataset.set_source_count(sources[0])
        return self.dataset[key]


class ResumableDataLoader(DataLoader):
    """A DataLoader over an :class:`EpochSampler` whose ``state_dict`` Lightning stores in every checkpoint.

    batches_done: ``() -> int``, the batches of the current epoch that training has consumed (the trainer's
    progress; the loader itself runs ahead by its prefetching)."""

    def __init__(self, *args: Any, batches_done: Callable[[], int], **kwargs: Any):
        super().__init__(*args, **kwargs)
        if not isinstance(self.sampler, EpochSampler):
            raise TypeError("ResumableDataLoader needs an EpochSampler")
        self.batches_done = batches_done

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self.sampler.epoch, "batches_done": int(self.batches_done())}

    def load_state_dict(self, state: dict[str, int]) -> None:
        epoch, done = int(state["epoch"]), int(state["batches_done"])
        if done >= len(self):  # saved at the end of the epoch: the next one starts from its beginning
            epoch, done = epoch + 1, 0
        self.sampler.resume(epoch, done * self.batch_size)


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
