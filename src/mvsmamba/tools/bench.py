"""Speed benchmark of the aggregation variants against ``aggregation=none``.

``mvsmamba-bench`` (or ``python -m mvsmamba.tools.bench``) times inference and a training step (forward + loss +
backward + Adam, batch 1) of every variant at 512x640 with 5 views, float32 (``--precision bf16|fp16``: autocast),
in one process with the variants interleaved (none, dm_sdm, none, dm_sdm, ...) for at least ``--repeats`` rounds and
``--seconds``, and prints the median wall and process-CPU seconds, their ratios to ``none`` and the median ratio
within a round, whether the last output was finite, the peak memory of each (a fresh subprocess per variant and
mode), and the selective scan alone at the shapes the DM and SDM modules produce against a per-step Python loop and
a memory-bandwidth estimate (the measurements: :mod:`mvsmamba.tools.timing`).
Threads: torch's default (``torch.get_num_threads()``).
The last line is the whole result as JSON.
"""
from __future__ import annotations

import argparse
import json
import math

from mvsmamba.tools.profile import AGGREGATION_CONFIGS, PRECISIONS, retains_freed_memory
from mvsmamba.utils.host_memory import retain_freed_memory

__all__ = ["cli", "main"]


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
    parser = argparse.ArgumentParser(prog="mvsmamba-bench", description=__doc__.splitlines()[0],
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
    parser.add_argument("--precision", choices=PRECISIONS, default="32",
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
    # start-up time: --help runs without torch and the network
    from mvsmamba.tools.profiling import MODES, measure_peak_memory
    from mvsmamba.tools.timing import BASELINE, machine, scan_shapes, time_scan, time_variants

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


def cli() -> int:
    """The console script ``mvsmamba-bench``: :func:`main` on the command line, exit status 0 once it is done."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
