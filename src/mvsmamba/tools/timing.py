"""Speed benchmark of the aggregation variants against ``aggregation=none``.

``python -m mvsmamba.tools.bench`` times inference and a training step (forward + loss + backward + Adam, batch 1) of every
variant at 512x640 with 5 views, float32 (``--precision bf16|fp16``: autocast), in one process with the variants
interleaved (none, dm_sdm, none, dm_sdm, ...) for at least ``--repeats`` rounds and ``--seconds``, and prints the
median wall and process-CPU seconds, their ratios to ``none`` and the median ratio within a round, whether the last
output was finite, the peak memory of each (a fresh subprocess per variant and mode), and the selective scan alone
at the shapes the DM and SDM modules produce against a per-step Python loop and a memory-bandwidth estimate.
Threads: torch's default (``torch.get_num_threads()``).
The last line is the whole result as JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from typing import Sequence

import torch

from mvsmamba.utils.host_memory import retain_freed_memory
from mvsmamba.tools.profile import (AGGREGATION_CONFIGS, AUTOCAST, MODES, build_net, measure_peak_memory,
                              retains_freed_memory, synthetic_batch, timed)
from mvsmamba.ssm.scan_backends import selective_scan

__all__ = ["machine", "main", "scan_shapes", "time_scan", "time_variants"]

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


def _print_table(title: str, figures: dict) -> None:
    print(f"\n{title}")
    print(f"  {'variant':24s} {'median s':>9s} {'cpu s':>8s} {'ratio':>6s} {'cpu ratio':>9s} {'round ratio':>11s}"
          f" {'rounds':>6s} {'finite':>6s}")
    for name, f in figures.items():
        print(f"  {name:24s} {f['median_s']:9.3f} {f['median_cpu_s']:8.3f} {f.get('ratio', math.nan):6.2f} "
              f"{f.get('ratio_cpu', math.nan):9.2f} {f.get('round_ratio', math.nan):11.2f} {len(f['times_s']):6d} "
              f"{'yes' if f['finite'] else 'NO':>6s}")


def main(argv: list[str] | None = None) -> dict:
    all_variants = sorted(p.stem for p in AGGREGATION_CONFIGS.glob("*.yaml"))
    parser = argparse.ArgumentParser(prog="python -m mvsmamba.tools.bench", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--variants", default="none,dm_sdm",
                        help=f"comma-separated conf/aggregation names or 'all' ({', '.join(all_variants)})")
    parser.add_argument("--height", type=int, default=512, help="input height (px)")
    parser.add_argument("--width", type=int, default=640, help="input width (px)")
    parser.add_argument("--views", type=int, default=5, help="views per sample (reference + sources)")
    parser.add_argument("--repeats", type=int, default=5, help="least rounds of the interleaved variants per mode")
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="least time the rounds of each mode run for (more rounds, a steadier median on a busy "
                             "host)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed runs per variant and mode first")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--precision", choices=list(AUTOCAST), default="32",
                        help="autocast the network to bfloat16 or float16 (training: float16 with loss scaling)")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="a Hydra override for every variant, repeatable (aggregation.scan_backend=chunked)")
    parser.add_argument("--scan-seconds", type=float, default=0.5,
                        help="least time each scan backend is sampled for (its median is over all those calls)")
    parser.add_argument("--skip", default="", help="comma-separated parts to leave out: inference,training,memory,scan")
    parser.add_argument("--system-allocator", action="store_true",
                        help="glibc malloc's default for every part (otherwise each mode as its entry point has it: "
                             "inference keeps freed memory as eval.py does, training not, as train.py)")
    args = parser.parse_args(argv)
    # per mode, as its entry point runs it (the scan as inference)
    retain = {mode: not args.system_allocator and retains_freed_memory(mode) for mode in MODES}
    variants = all_variants if args.variants == "all" else args.variants.split(",")
    if BASELINE not in variants:
        variants = [BASELINE, *variants]
    skip = set(filter(None, args.skip.split(",")))
    setting = dict(views=args.views, height=args.height, width=args.width)
    result = {"machine": machine(), "setting": {**setting, "repeats": args.repeats, "seconds": args.seconds,
                                                "precision": args.precision, "overrides": args.override,
                                                "retain_freed_memory": retain}}
    print(f"{result['machine']['cpu']}, {result['machine']['cores']} cores, torch {result['machine']['torch']} "
          f"({result['machine']['torch_threads']} threads); {args.views} views at {args.height}x{args.width}, "
          f"medians of at least {args.repeats} rounds and {args.seconds:g} s, variants interleaved; freed memory: "
          + ", ".join(f"{mode} {'kept in the process' if kept else 'glibc default'}" for mode, kept in retain.items()))
    # training first: keeping freed memory cannot be undone for the rest of the process
    for mode in ("training", "inference"):
        if mode not in skip:
            if retain[mode]:
                retain_freed_memory()
            result[mode] = time_variants(variants, mode, repeats=args.repeats, warmup=args.warmup,
                                         device=args.device, seconds=args.seconds, precision=args.precision,
                                         overrides=args.override, **setting)
            _print_table(f"{mode} (batch 1)", result[mode])
    if "memory" not in skip:
        result["memory"] = {mode: {name: measure_peak_memory(name, mode, device=args.device, retain=retain[mode],
                                                             precision=args.precision, overrides=args.override,
                                                             **setting)
                                   for name in variants} for mode in MODES}
        print("\npeak memory GB (process peak RSS on CPU; its rise over the RSS before the first step)")
        for mode, per_variant in result["memory"].items():
            base = per_variant[BASELINE]
            for name, m in per_variant.items():
                m["ratio"] = m["peak_memory_gb"] / base["peak_memory_gb"]
                rise = m.get("peak_above_start_gb")
                if rise is not None and base.get("peak_above_start_gb"):
                    m["ratio_above_start"] = rise / base["peak_above_start_gb"]
                print(f"  {mode:9s} {name:24s} {m['peak_memory_gb']:6.2f} (x{m['ratio']:.2f})"
                      + ("" if rise is None else f"  rise {rise:6.2f} (x{m['ratio_above_start']:.2f})"))
    if "scan" not in skip:
        if retain["inference"]:
            retain_freed_memory()
        backends = ("cpu", "chunked", "reference") if args.device == "cpu" else ("auto", "chunked")
        result["scan"] = {}
        print("\nselective scan alone (inference), median (best) of each backend against the copy bandwidth's "
              "median (best)")
        for name, shape in scan_shapes(args.height, args.width, args.views).items():
            figures = time_scan(shape, backends, args.repeats, args.scan_seconds)
            fast = [b for b in backends if b != "reference"]
            fastest, fastest_best = min(figures[b] for b in fast), min(figures["best_s"][b] for b in fast)
            figures["speedup_over_loop"] = figures.get("reference", math.nan) / fastest
            figures["over_bandwidth_estimate"] = fastest / figures["bandwidth_estimate_s"]
            figures["best_over_best_bandwidth_estimate"] = fastest_best / figures["best_bandwidth_estimate_s"]
            result["scan"][name] = figures
            print(f"  {name:14s} (batch, dim, L, groups)={shape}: "
                  + ", ".join(f"{b} {figures[b]:.4f} s" for b in backends)
                  + f" (best {fastest_best:.4f} s); {figures['speedup_over_loop']:.0f}x the loop; "
                  f"{figures['over_bandwidth_estimate']:.2f}x the bandwidth estimate "
                  f"{figures['bandwidth_estimate_s'] * 1e3:.2f} ms at {figures['bandwidth_gb_s']:.1f} GB/s "
                  f"(best: {figures['best_over_best_bandwidth_estimate']:.2f}x "
                  f"{figures['best_bandwidth_estimate_s'] * 1e3:.2f} ms at {figures['best_bandwidth_gb_s']:.1f} GB/s); "
                  f"of the call, {figures['output_first_touch_s'] * 1e3:.1f} ms is the new output's first touch")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
