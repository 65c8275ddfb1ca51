"""The speed benchmark and the efficiency profile: quick smoke runs at a tiny size, and the full benchmark (slow)."""
import pytest

from mvsmamba.tools import bench, profile, profiling, timing

# --system-allocator: keeping freed memory is process-wide, and these run inside the test process
TINY = ["--height", "64", "--width", "64", "--views", "2", "--repeats", "1", "--warmup", "0", "--system-allocator",
        "--scan-seconds", "0", "--seconds", "0"]


def test_bench_prints_and_returns_the_ratios(capsys):
    result = bench.main([*TINY, "--skip", "memory"])
    printed = capsys.readouterr().out
    for mode in ("inference", "training"):
        assert set(result[mode]) == {"none", "dm_sdm"}
        figures = result[mode]["dm_sdm"]
        assert figures["median_s"] > 0 and figures["median_cpu_s"] > 0 and figures["ratio"] > 0
        assert len(figures["times_s"]) == 1  # one round: --repeats 1 and --seconds 0
        # one round: its ratio is the ratio of the (one-sample) medians
        assert figures["round_ratio"] == pytest.approx(figures["ratio"])
        assert result[mode]["none"]["ratio"] == 1.0 and result[mode]["none"]["round_ratio"] == 1.0
        assert f"{mode} (batch 1)" in printed
        assert figures["finite"] is True and result[mode]["none"]["finite"] is True
    for shape in ("dm_per_source", "sdm_all_views"):
        scan = result["scan"][shape]
        assert scan["speedup_over_loop"] > 0 and scan["bandwidth_estimate_s"] > 0  # a figure, not a target here
    assert result["machine"]["torch_threads"] >= 1
    assert "x the loop" in printed
    assert result["setting"]["retain_freed_memory"] == {"inference": False, "training": False}
    assert "inference glibc default, training glibc default" in printed


def test_bench_scan_shapes_follow_the_modules():
    shapes = timing.scan_shapes(512, 640, 5)
    assert shapes["dm_per_source"] == (1, 512, 2 * 32 * 40, 4)  # pair of 1/8 features, sub-grid of a quarter
    assert shapes["sdm_all_views"] == (5, 512, 64 * 80, 4)


def test_profile_reports_parameters_memory_and_time(capsys):
    result = profile.main(["--aggregation", "none", "--height", "64", "--width", "64", "--views", "2",
                           "--repeats", "1", "--warmup", "0", "--device", "cpu", "--system-allocator"])
    assert result["params"] == 983_228
    assert result["time_per_sample_s"] > 0 and result["peak_memory_gb"] > 0
    assert result["resolution"] == "64x64" and '"params": 983228' in capsys.readouterr().out


def test_every_variant_builds_as_training_composes_it():
    # variants that extend another through a defaults list (the concatenation ablations) get its settings: the
    # configs are composed by Hydra, not read as plain YAML
    counts = {path.stem: sum(p.numel() for p in profiling.build_net(path.stem).parameters())
              for path in sorted(profiling.AGGREGATION_CONFIGS.glob("*.yaml"))}
    assert len(counts) >= 20
    assert counts["dm_sdm"] == counts["concat_reference_static"] == 1_310_652 and counts["none"] == 983_228
    dm = profiling.build_net("concat_reference_static").feature.aggregation.dm["0"]
    assert dm.dynamic is False and dm.reference_first is True


def test_autocast_steps_run_the_mixers_in_half_precision_and_stay_finite(monkeypatch):
    # the GPU check of issue #6 (bf16 / fp16 autocast, training and inference, the loss finite), here on the CPU at a
    # tiny size: the Mamba mixers' projections really run in the half type (the scan gets it), and a few Adam steps
    # stay finite
    import torch

    from mvsmamba.ssm import mamba

    seen = []

    def spy(u, *args, **kwargs):
        seen.append(u.dtype)
        return scan(u, *args, **kwargs)

    scan = mamba.selective_scan
    monkeypatch.setattr(mamba, "selective_scan", spy)
    batch = profiling.synthetic_batch(1, 2, 64, 64)
    # three steps each: fp16's loss scale skips its first two (inf gradients at the initial scale), as Lightning's does
    for precision, dtype, steps in (("bf16", torch.bfloat16, 3), ("fp16", torch.float16, 3)):
        torch.manual_seed(0)
        net = profiling.build_net("dm_sdm")
        seen.clear()
        before = [p.detach().clone() for p in net.parameters()]
        train = profiling.training_step(net, batch, precision)
        losses = [train() for _ in range(steps)]
        assert all(torch.isfinite(loss) for loss in losses), (precision, losses)
        assert all(torch.isfinite(p).all() for p in net.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters()))  # Adam moved them
        depth = profiling.inference_step(net, batch, precision)()
        assert torch.isfinite(depth).all() and depth.shape == (1, 64, 64)
        assert seen and set(seen) == {dtype}, (precision, seen)
    with pytest.raises(ValueError, match="bf16"):
        profiling.inference_step(net, batch, "fp8")()


def test_overrides_reach_the_network_as_on_the_training_command_line():
    mixers = [m for m in profiling.build_net("dm_sdm", ["aggregation.scan_backend=chunked"]).modules()
              if type(m).__name__ == "Mamba"]
    assert mixers and {m.scan_backend for m in mixers} == {"chunked"}
    assert {m.scan_backend for m in profiling.build_net("dm_sdm").modules() if type(m).__name__ == "Mamba"} == {"auto"}


def test_profile_lists_the_configs_on_a_bad_name():
    with pytest.raises(ValueError, match="dm_sdm"):
        profiling.build_net("no_such_variant")


@pytest.mark.slow
def test_full_benchmark_meets_the_targets():
    """Issue #6 on this machine: 512x640, 5 views, inference <= 1.3x and training <= 1.5x none, memory <= 1.2x; the
    scan alone >= 20x the per-step loop and within 3x of its memory-bandwidth estimate."""
    result = bench.main([])
    assert result["inference"]["dm_sdm"]["ratio"] <= 1.3
    assert result["training"]["dm_sdm"]["ratio"] <= 1.5
    for mode in ("inference", "training"):
        assert result["memory"][mode]["dm_sdm"]["ratio"] <= 1.2
    for shape in ("dm_per_source", "sdm_all_views"):
        assert result["scan"][shape]["speedup_over_loop"] >= 20
        assert result["scan"][shape]["over_bandwidth_estimate"] <= 3


def test_the_front_doors_name_the_precisions_and_modes_the_measurements_know():
    assert profile.PRECISIONS == tuple(profiling.AUTOCAST) and set(profile.ENTRY_POINTS) == set(profiling.MODES)
