"""What the memory soak (``mvsmamba-soak``) runs: a CPU training run through the same config, data module,
LightningModule and callbacks as ``src/train.py``, with the resident set size sampled every few steps
(:class:`MemorySampler`), and the growth after warm-up (:func:`summarise`).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Sequence

import lightning as L
import numpy as np
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch.callbacks import Callback
from omegaconf import open_dict

import mvsmamba.utils.resolvers  # noqa: F401  (config resolvers)
from mvsmamba.training.fit import build
from mvsmamba.utils import host_memory

__all__ = ["DEFAULT_OVERRIDES", "MemorySampler", "resident_mb", "soak", "summarise"]

#: a small, fast setting: the full network at 64x64 with 3 views, batch 2, logging and checkpoints as usual
DEFAULT_OVERRIDES = ("data.generator.image_size=[64,64]", "data.generator.n_views=12", "data.train_scans=[scan1,scan2]",
                     "data.val_scans=[scan3]", "data.test_scans=[scan3]", "data.n_views=3", "data.batch_size=2",
                     "trainer.limit_val_batches=2", "test=false", "~callbacks.rich_progress_bar",
                     "trainer.enable_progress_bar=false")


def resident_mb() -> float:
    """Current resident set size of this process in MiB (Linux /proc; psutil elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        import psutil  # optional dependency: only where /proc is missing

        return psutil.Process().memory_info().rss / 2**20


class MemorySampler(Callback):
    """Records (step, seconds since start, resident MiB) every ``every`` training steps."""

    def __init__(self, every: int = 50):
        self.every = int(every)
        self.samples: list[tuple[int, float, float]] = []
        self._start = time.perf_counter()

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = time.perf_counter()
        self.samples = [(0, 0.0, resident_mb())]

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx) -> None:
        if trainer.global_step % self.every == 0:
            self.samples.append((trainer.global_step, time.perf_counter() - self._start, resident_mb()))


def summarise(samples: list[tuple[int, float, float]], warmup_fraction: float = 0.25) -> dict[str, float]:
    """Memory after warm-up vs at the end, the least-squares slope (MiB per 1000 steps) over the post-warm-up samples,
    and the time per step."""
    steps, seconds, rss = (np.array(column, dtype=np.float64) for column in zip(*samples))
    after = steps >= warmup_fraction * steps[-1]
    slope = float(np.polyfit(steps[after], rss[after], 1)[0] * 1000) if after.sum() >= 2 else 0.0
    return {"steps": int(steps[-1]), "rss_start_mb": float(rss[0]), "rss_after_warmup_mb": float(rss[after][0]),
            "rss_end_mb": float(rss[-1]), "rss_peak_mb": float(rss.max()),
            "growth_after_warmup_mb": float(rss[-1] - rss[after][0]), "slope_mb_per_1000_steps": slope,
            "seconds_per_step": float(seconds[-1] / max(steps[-1], 1))}


def soak(steps: int = 2000, every: int = 50, overrides: Sequence[str] = (), workdir: str | Path | None = None) -> dict:
    """Train ``steps`` steps (validation every epoch, checkpoints, CSV logging) and return :func:`summarise`'s
    figures plus the samples."""
    workdir = Path(workdir or tempfile.mkdtemp(prefix="mvsmamba-soak-"))
    conf = Path(__file__).resolve().parents[3] / "conf"
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[*DEFAULT_OVERRIDES, f"trainer.max_steps={steps}",
                                                      "trainer.max_epochs=-1", *overrides], return_hydra_config=True)
    HydraConfig().set_config(cfg)
    with open_dict(cfg):
        cfg.paths.root_dir, cfg.paths.data_dir = str(workdir), str(workdir / "data")
        cfg.paths.log_dir, cfg.paths.output_dir = str(workdir / "logs"), str(workdir / "out")
    host_memory.configure(cfg)  # as src/train.py: the memory a user's training run would show
    datamodule, model, trainer = build(cfg)
    sampler = MemorySampler(every)
    trainer.callbacks.append(sampler)
    trainer.fit(model, datamodule=datamodule)
    sampler.samples.append((trainer.global_step, time.perf_counter() - sampler._start, resident_mb()))
    return {**summarise(sampler.samples), "samples": sampler.samples, "workdir": str(workdir)}
