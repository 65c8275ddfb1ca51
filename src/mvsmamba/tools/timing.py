"""What the speed benchmark (``mvsmamba-bench``) measures: the interleaved rounds of the aggregation variants
(:func:`time_variants`), the selective scan alone at the shapes the DM and SDM modules produce against a per-step
Python loop and a memory-bandwidth estimate (:func:`scan_shapes`, :func:`time_scan`), and the machine they ran on.
"""
from __future__ import annotations

import os
import platform
import statistics
import time
from typing import Sequence

import torch

from mvsmamba.ssm.scan_backends import selective_scan
from mvsmamba.tools.profiling import MODES, build_net, synthetic_batch, timed

__all__ = ["BASELINE", "machine", "scan_shapes", "time_scan", "time_variants"]

#: the variant every other is compared with
BASELINE = "none"


def machine() -> dict:
    """What the figures were measured on."""
    model = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            model = next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), model)
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": platform.python_version(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def _medians(samples: list[tuple[float, float]]) -> dict:
    walls, cpus = zip(*samples)
    return {"median_s": statistics.median(walls), "median_cpu_s": statistics.median(cpus),
            "min_s": min(walls), "times_s": list(walls)}


def _keeping_last(step, last: dict, name: str):
    """``step``, whose output each call also stores in ``last[name]``."""
    def run() -> None:
        last[name] = step()

    return run


def time_variants(variants: list[str], mode: str, views: int, height: int, width: int, repeats: int,
                  warmup: int = 1, device: str = "cpu", seconds: float = 0.0, precision: str = "32",
                  overrides: Sequence[str] = ()) -> dict:
    """Per variant: median wall and CPU seconds of one ``mode`` step, the variants interleaved in every round, for at
    least ``repeats`` rounds and ``seconds`` of them; the ratios of those medians to ``none``'s, and the median of the
    per-round ratios (each taken within seconds, so slow drifts of a shared host cancel in it). "finite": whether the
    last step's output (the loss when training, the depth map otherwise) is finite, for the autocast precisions."""
    batch = synthetic_batch(1, views, height, width, device)
    steps, last = {}, {}
    for name in variants:
        torch.manual_seed(0)
        steps[name] = _keeping_last(MODES[mode](build_net(name, overrides).to(device), batch, precision), last, name)
    for _ in range(warmup):
        for step in steps.values():
            step()
    samples = {name: [] for name in variants}
    start = time.perf_counter()
    while len(samples[variants[0]]) < repeats or time.perf_counter() - start < seconds:
        for name, step in steps.items():
            samples[name].append(timed(step, torch.device(device)))
    result = {name: {**_medians(s), "finite": bool(torch.isfinite(last[name]).all())} for name, s in samples.items()}
    if BASELINE in result:
        base = result[BASELINE]
        for name, figures in result.items():
            figures["ratio"] = figures["median_s"] / base["median_s"]
            figures["ratio_cpu"] = figures["median_cpu_s"] / base["median_cpu_s"]
            figures["round_ratio"] = statistics.median(
                wall / base_wall for (wall, _), (base_wall, _) in zip(samples[name], samples[BASELINE]))
    return result


def scan_shapes(height: int = 512, width: int = 640, views: int = 5, channels: int = 64, expand: int = 2,
                d_state: int = 16) -> dict[str, tuple[int, int, int, int]]:
    """(batch, dim, L, groups) of the one scan call per DM source and the one SDM call over all views.

    DM at 1/8 resolution: a reference-source pair, four directions of h*w/4 * 2 tokens batched as 4 groups of
    channels; SDM at 1/4: every view, four directions of h*w/4 tokens.
    """
    inner = expand * channels
    dm = (1, 4 * inner, 2 * (height // 16) * (width // 16), 4)
    sdm = (views, 4 * inner, (height // 8) * (width // 8), 4)
    return {"dm_per_source": dm, "sdm_all_views": sdm}


def _scan_inputs(batch: int, dim: int, length: int, groups: int, d_state: int = 16) -> dict:
    generator = torch.Generator().manual_seed(0)

    def randn(*shape):
        return torch.randn(*shape, generator=generator)

    return {"u": randn(batch, dim, length), "delta": randn(batch, dim, length) - 2.0,
            "A": -torch.rand(dim, d_state, generator=generator) * d_state, "B": randn(batch, groups, d_state, length),
            "C": randn(batch, groups, d_state, length), "D": randn(dim), "z": randn(batch, dim, length),
            "delta_bias": 0.1 * randn(dim)}


def _repeat_for(measure, repeats: int, seconds: float) -> list[float]:
    """Call ``measure`` (which returns its own seconds) at least ``repeats`` times and until ``seconds`` have passed:
    a 3 ms call gets over a hundred samples, so one busy moment of a shared host cannot move its median."""
    samples = []
    while len(samples) < repeats or sum(samples) < seconds:
        samples.append(measure())
    return samples


_COPY_BYTES = 256 * 1024 * 1024


def _copy_seconds(seconds: float = 0.5) -> list[float]:
    """Seconds of copies of a 256 MB tensor (too large for any cache), at least 3 and ``seconds`` of them."""
    source = torch.ones(_COPY_BYTES // 4)
    target = torch.empty_like(source)
    return _repeat_for(lambda: _seconds(lambda: target.copy_(source)), 3, seconds)


def _gb_s(copy_seconds: float) -> float:
    """Copy bandwidth, read + write bytes per second, counted as STREAM's Copy counts them (not the read for
    ownership of the target's lines; the scan streams a large y past the caches and has none)."""
    return 2 * _COPY_BYTES / copy_seconds / 1e9


def _seconds(work) -> float:
    start = time.perf_counter()
    work()
    return time.perf_counter() - start


def _time_once(inputs: dict, backend: str, threads: int) -> float:
    default = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _seconds(lambda: selective_scan(**inputs, delta_softplus=True, backend=backend))
    finally:
        torch.set_num_threads(default)


def time_scan(shape: tuple[int, int, int, int], backends: tuple[str, ...], repeats: int,
              seconds: float = 0.5) -> dict:
    """Seconds of one selective scan (inference) per backend at ``shape`` (batch, dim, L, groups): the median of at
    least ``repeats`` calls and ``seconds`` of them, and their best under "best_s"; the per-step Python loop
    ("reference") among them. And a memory-bandwidth estimate, the time the scan's own traffic (read u, delta, z, B, C
    once, write y once) would take at the copy bandwidth measured for ``seconds`` right before and right after the
    fast backends, so that both sample the same minutes of a shared host: "bandwidth_estimate_s" at the median copy
    (to compare with the median scan), "best_bandwidth_estimate_s" at the best (with the best scan)."""
    batch, dim, length, groups = shape
    inputs = _scan_inputs(batch, dim, length, groups)
    result, best = {}, {}
    threads = torch.get_num_threads()
    copies = _copy_seconds(seconds)
    with torch.inference_mode():
        for backend in (b for b in backends if b != "reference"):
            _time_once(inputs, backend, threads)  # warm-up
            samples = _repeat_for(lambda: _time_once(inputs, backend, threads), repeats, seconds)
            result[backend], best[backend] = statistics.median(samples), min(samples)
        copies += _copy_seconds(seconds)
        if "reference" in backends:
            # the loop's many small ops can be faster on one thread (no pool wake-up per op on a busy machine): it
            # gets the better of 1 thread and the default, once each
            result["reference"] = best["reference"] = min(_time_once(inputs, "reference", n)
                                                          for n in sorted({1, threads}))
    result["best_s"] = best
    d_state = inputs["A"].shape[1]
    traffic = 4 * (4 * batch * dim * length + 2 * batch * groups * d_state * length)
    result["bandwidth_gb_s"], result["best_bandwidth_gb_s"] = _gb_s(statistics.median(copies)), _gb_s(min(copies))
    result["bandwidth_estimate_s"] = traffic / (result["bandwidth_gb_s"] * 1e9)
    result["best_bandwidth_estimate_s"] = traffic / (result["best_bandwidth_gb_s"] * 1e9)
    # part of every call: the fresh output's first touch (page faults and zeroing by the OS; glibc maps
    # allocations above 32 MB anew each time), measured as filling a new tensor of y's size minus an old one
    old = torch.empty(batch, dim, length)
    fill_new = statistics.median(_seconds(lambda: torch.empty(batch, dim, length).fill_(1.0)) for _ in range(repeats))
    fill_old = statistics.median(_seconds(lambda: old.fill_(1.0)) for _ in range(repeats))
    result["output_first_touch_s"] = max(0.0, fill_new - fill_old)
    result["state_updates"] = batch * dim * length * d_state
    return result
