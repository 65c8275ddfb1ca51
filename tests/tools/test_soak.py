"""The soak command: memory sampled over a training run; flat after warm-up (the 2,000-step soak is marked slow)."""
import pytest

from mvsmamba.tools.memory_soak import soak, summarise


def test_summary_measures_growth_and_slope_after_warmup():
    samples = [(s, s * 0.1, 500.0 + (50.0 if s >= 100 else s / 2) + 0.01 * s) for s in range(0, 1001, 50)]
    figures = summarise(samples)
    assert figures["steps"] == 1000 and figures["rss_start_mb"] == 500.0
    assert figures["slope_mb_per_1000_steps"] == pytest.approx(10.0)
    assert figures["growth_after_warmup_mb"] == pytest.approx(0.01 * (1000 - 250))
    assert figures["seconds_per_step"] == pytest.approx(0.1)


def test_a_short_soak_runs_and_samples_memory(tmp_path):
    result = soak(steps=24, every=4, workdir=tmp_path)
    assert result["steps"] == 24 and len(result["samples"]) >= 7
    assert all(rss > 100 for _, _, rss in result["samples"])


@pytest.mark.slow
def test_two_thousand_steps_do_not_grow_memory(tmp_path):
    result = soak(steps=2000, every=50, workdir=tmp_path)
    assert result["slope_mb_per_1000_steps"] < 20, result
