"""How well a confidence ranks the depth errors: the sparsification curve and AUSE.

For a kept fraction x (:data:`FRACTIONS`: 100 %, 90 %, ..., 10 %), the curve is the mean relative depth error (%)
of the x most confident valid pixels of a split; the oracle curve keeps the x pixels of smallest error instead. A
confidence that ranks errors gives a curve falling with x. AUSE (area under the sparsification error) is the
trapezoidal area between the two curves over x in [0.1, 1] (% of depth x fraction: 0 for a perfect ranking);
``top50_over_all`` is the curve at 50 % over the curve at 100 % (the oracle's is the best any confidence can do).

The ranking is over every pixel of the split, as a fusion threshold ranks them. Streaming, in histograms: the
pixels' count and summed error per confidence bin (:data:`CONFIDENCE_BINS` bins uniform in -log(confidence) over
[0, :data:`LOG_CONFIDENCE_RANGE`], so 0.4 % apart in confidence at any level; below exp(-16) one last bin), and per
error bin for the oracle (:data:`ERROR_BINS` bins uniform in log10(error %) over [-4, 6]). A kept fraction that
ends inside a bin takes that bin's mean error for the part it keeps, as a random order of the bin's pixels would
on average: exact when no bin is split, within a bin's width otherwise. The states are sums, so the metric is
exact under DDP (summed across processes) and costs 16k numbers whatever the data.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torchmetrics import Metric

#: the kept fractions of the curve, largest first
FRACTIONS = tuple(round(1.0 - 0.1 * i, 1) for i in range(10))
CONFIDENCE_BINS = 4096
#: -log(confidence) covered by the confidence bins (confidence down to 1.1e-7; anything lower shares the last)
LOG_CONFIDENCE_RANGE = 16.0
ERROR_BINS = 4000
#: log10 of the relative error (%) covered by the oracle's bins
LOG_ERROR_RANGE = (-4.0, 6.0)


def confidence_bin(confidence: torch.Tensor) -> torch.Tensor:
    """(N,) int64 bin of each confidence in [0, 1]: 0 for the most confident (1), CONFIDENCE_BINS - 1 the least."""
    position = -torch.log(confidence.double().clamp(min=1e-300, max=1.0)) / LOG_CONFIDENCE_RANGE
    return (position * CONFIDENCE_BINS).long().clamp(0, CONFIDENCE_BINS - 1)


def error_bin(error: torch.Tensor) -> torch.Tensor:
    """(N,) int64 bin of each relative error (%): 0 for the smallest."""
    low, high = LOG_ERROR_RANGE
    position = (torch.log10(error.double().clamp(min=1e-300)) - low) / (high - low)
    return (position * ERROR_BINS).long().clamp(0, ERROR_BINS - 1)


def _kept_mean(count: torch.Tensor, total: torch.Tensor, fractions: Sequence[float]) -> list[float]:
    """The mean error of the first ``f`` x all pixels taken in bin order, per fraction (a split bin at its mean)."""
    count, total = count.double(), total.double()
    n = float(count.sum())
    upto_count = torch.cumsum(count, 0)
    upto_total = torch.cumsum(total, 0)
    means = []
    for fraction in fractions:
        kept = fraction * n
        last = int(torch.searchsorted(upto_count, torch.tensor(kept, dtype=torch.float64)))  # first bin reaching it
        last = min(last, len(count) - 1)
        before_count = float(upto_count[last - 1]) if last else 0.0
        before_total = float(upto_total[last - 1]) if last else 0.0
        share = (kept - before_count) / float(count[last]) if float(count[last]) > 0 else 0.0
        means.append((before_total + share * float(total[last])) / kept)
    return means


def sparsification_from_histograms(confidence_count: torch.Tensor, confidence_error: torch.Tensor,
                                   error_count: torch.Tensor, error_total: torch.Tensor,
                                   fractions: Sequence[float] = FRACTIONS) -> dict[str, Any]:
    """``fractions``, ``curve`` and ``oracle`` (mean relative error %, per fraction), ``ause``,
    ``top50_over_all``, ``oracle_top50_over_all`` and ``pixels``; NaN figures without pixels."""
    pixels = int(confidence_count.sum())
    if pixels == 0:
        nan = float("nan")
        return {"fractions": list(fractions), "curve": [nan] * len(fractions), "oracle": [nan] * len(fractions),
                "ause": nan, "top50_over_all": nan, "oracle_top50_over_all": nan, "pixels": 0}
    curve = _kept_mean(confidence_count, confidence_error, fractions)
    oracle = _kept_mean(error_count, error_total, fractions)
    gap = [max(c - o, 0.0) for c, o in zip(curve, oracle)]  # the oracle is the lowest any order reaches
    ause = sum(0.5 * (gap[i] + gap[i + 1]) * abs(fractions[i] - fractions[i + 1]) for i in range(len(gap) - 1))
    half = min(range(len(fractions)), key=lambda i: abs(fractions[i] - 0.5))
    full = max(range(len(fractions)), key=lambda i: fractions[i])

    def ratio(values: list[float]) -> float:
        return values[half] / values[full] if values[full] > 0 else float("nan")

    return {"fractions": list(fractions), "curve": curve, "oracle": oracle, "ause": ause,
            "top50_over_all": ratio(curve), "oracle_top50_over_all": ratio(oracle), "pixels": pixels}


def relative_error(depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(N,) |depth - gt| / gt in % over the valid pixels (mask > 0.5), in the pixels' order."""
    valid = mask > 0.5
    return 100.0 * (depth - depth_gt)[valid].double().abs() / depth_gt[valid].double().abs().clamp(min=1e-12)


def histograms(depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor,
               confidence: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The four float64 states of the valid pixels (mask > 0.5) that :func:`sparsification_from_histograms` reads:
    pixel count and summed relative error (%) per confidence bin (``CONFIDENCE_BINS``), the same per error bin
    (``ERROR_BINS``). Sums: the states of two sets of views add up to the states of both."""
    if not (depth.shape == depth_gt.shape == mask.shape == confidence.shape):
        raise ValueError(f"depth {tuple(depth.shape)}, depth_gt {tuple(depth_gt.shape)}, mask "
                         f"{tuple(mask.shape)} and confidence {tuple(confidence.shape)} must have one shape")
    error = relative_error(depth, depth_gt, mask)
    by_confidence, by_error = confidence_bin(confidence[mask > 0.5]), error_bin(error)
    ones = torch.ones_like(error)
    return (torch.bincount(by_confidence, ones, CONFIDENCE_BINS), torch.bincount(by_confidence, error, CONFIDENCE_BINS),
            torch.bincount(by_error, ones, ERROR_BINS), torch.bincount(by_error, error, ERROR_BINS))


def add_histograms(total: tuple[torch.Tensor, ...] | None,
                   states: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
    """``total`` + ``states`` (:func:`histograms`; ``total`` None: nothing yet)."""
    return tuple(states) if total is None else tuple(a + b for a, b in zip(total, states))


class SparsificationMetric(Metric):
    """The sparsification curve of a confidence over every valid pixel seen (histogram states summed across
    processes). update(depth, depth_gt, mask, confidence (B, H, W) or (H, W), confidence in [0, 1]); compute() ->
    see :func:`sparsification_from_histograms` (relative error in %)."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, fractions: Sequence[float] = FRACTIONS, **kwargs):
        super().__init__(**kwargs)
        self.fractions = tuple(float(f) for f in fractions)
        self.add_state("confidence_count", default=torch.zeros(CONFIDENCE_BINS, dtype=torch.float64),
                       dist_reduce_fx="sum")
        self.add_state("confidence_error", default=torch.zeros(CONFIDENCE_BINS, dtype=torch.float64),
                       dist_reduce_fx="sum")
        self.add_state("error_count", default=torch.zeros(ERROR_BINS, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("error_total", default=torch.zeros(ERROR_BINS, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor,
               confidence: torch.Tensor) -> None:
        counts, errors, error_counts, error_totals = histograms(depth, depth_gt, mask, confidence)
        # out of place: Lightning's evaluation loops run in inference mode, other hooks do not
        self.confidence_count = self.confidence_count + counts
        self.confidence_error = self.confidence_error + errors
        self.error_count = self.error_count + error_counts
        self.error_total = self.error_total + error_totals

    def compute(self) -> dict[str, Any]:
        return sparsification_from_histograms(self.confidence_count, self.confidence_error, self.error_count,
                                              self.error_total, self.fractions)


def sparsification(depth: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor, confidence: torch.Tensor,
                   fractions: Sequence[float] = FRACTIONS) -> dict[str, Any]:
    """The curve of one batch of views (any shape, all four alike), as :class:`SparsificationMetric` gives it."""
    metric = SparsificationMetric(fractions)
    metric.update(depth, depth_gt, mask, confidence)
    return metric.compute()


__all__ = ["CONFIDENCE_BINS", "ERROR_BINS", "FRACTIONS", "SparsificationMetric", "add_histograms", "confidence_bin",
           "error_bin", "histograms", "relative_error", "sparsification", "sparsification_from_histograms"]
