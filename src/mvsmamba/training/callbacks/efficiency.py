"""Time per test sample and peak memory, recorded beside the metrics of every run (for the ablation report)."""
from __future__ import annotations

import resource
import statistics
import sys
import time

import lightning as L
import torch


def peak_memory_gb(device: torch.device) -> float:
    """CUDA: max allocated on ``device``; CPU: the process's peak resident set size (GB)."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 1024 ** 3
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return peak / (1024 ** 3 if sys.platform == "darwin" else 1024 ** 2)


class EfficiencyCallback(L.Callback):
    """Median seconds per sample over the test batches (the first ``warmup`` excluded) and peak memory; and the
    fit's wall time (:meth:`fit_seconds`), summed over the runs a resumed run continues (it travels in checkpoints)."""

    def __init__(self, warmup: int = 1):
        self.warmup = int(warmup)
        self.times: list[float] = []
        self.results: dict[str, float] = {}
        self._start = 0.0
        self._fit_before = 0.0                 # seconds of fitting in the runs this one resumes
        self._fit_started: float | None = None

    def fit_seconds(self) -> float:
        running = time.perf_counter() - self._fit_started if self._fit_started is not None else 0.0
        return self._fit_before + running

    def state_dict(self) -> dict[str, float]:
        return {"fit_seconds": self.fit_seconds()}

    def load_state_dict(self, state_dict: dict[str, float]) -> None:
        self._fit_before = float(state_dict.get("fit_seconds", 0.0))

    def on_fit_start(self, trainer, pl_module):
        self._fit_started = time.perf_counter()

    def on_fit_end(self, trainer, pl_module):
        self._fit_before, self._fit_started = self.fit_seconds(), None

    def _sync(self, pl_module) -> None:
        if pl_module.device.type == "cuda":
            torch.cuda.synchronize(pl_module.device)

    def on_test_epoch_start(self, trainer, pl_module):
        self.times = []
        if pl_module.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(pl_module.device)

    def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        self._sync(pl_module)
        self._start = time.perf_counter()

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._sync(pl_module)
        self.times.append((time.perf_counter() - self._start) / batch["imgs"].shape[0])

    def on_test_epoch_end(self, trainer, pl_module):
        timed = self.times[self.warmup:] or self.times
        if timed:
            self.results = {"time_per_sample_s": statistics.median(timed),
                            "peak_memory_gb": peak_memory_gb(pl_module.device), "device": pl_module.device.type}
