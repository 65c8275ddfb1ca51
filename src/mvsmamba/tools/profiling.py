"""What the efficiency profile (``mvsmamba-profile``) and the speed benchmark (``mvsmamba-bench``) measure: the
network of an aggregation config, a synthetic batch, inference and training steps, their times and peak memory.

:func:`efficiency_profile` returns the dict ``mvsmamba-profile`` prints. Peak memory is CUDA's max allocated on a GPU
and the process's peak RSS on CPU (:func:`mvsmamba.training.callbacks.efficiency.peak_memory_gb`); on CPU it is
measured in a fresh subprocess (``mvsmamba-profile --memory-child``) so that nothing run before inflates it. Warm-up
runs are excluded.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from torch.utils.data import default_collate

from mvsmamba.data.sample import make_sample
from mvsmamba.models import MVSMambaNet
from mvsmamba.models.losses import DepthCrossEntropyLoss
from mvsmamba.tools.profile import AGGREGATION_CONFIGS, PRECISIONS, retains_freed_memory
from mvsmamba.training.callbacks.efficiency import peak_memory_gb

__all__ = ["AUTOCAST", "MODES", "build_net", "efficiency_profile", "measure_peak_memory", "memory_child",
           "synthetic_batch", "time_steps", "timed"]


def build_net(aggregation: str = "dm_sdm", overrides: Sequence[str] = ()) -> MVSMambaNet:
    """The network of ``python src/train.py aggregation=<aggregation> <overrides>``: the training config composed by
    Hydra (so variants that extend another through a defaults list get its settings too) and its ``model.net`` built.
    ``overrides``: more Hydra overrides, e.g. ``aggregation.scan_backend=chunked``."""
    path = AGGREGATION_CONFIGS / f"{aggregation}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in AGGREGATION_CONFIGS.glob("*.yaml"))
        raise ValueError(f"unknown aggregation {aggregation!r}; configs in {AGGREGATION_CONFIGS}: {known}")
    overrides = [f"aggregation={aggregation}", *overrides]
    if GlobalHydra.instance().is_initialized():  # inside a Hydra application: its config search path
        config = compose(config_name="train", overrides=overrides)
    else:
        with initialize_config_dir(config_dir=str(AGGREGATION_CONFIGS.parent), version_base=None):
            config = compose(config_name="train", overrides=overrides)
    return instantiate(config.model.net)


def synthetic_batch(batch: int = 1, views: int = 5, height: int = 512, width: int = 640,
                    device: str | torch.device = "cpu") -> dict[str, torch.Tensor | dict[str, torch.Tensor]]:
    """Random images seen by rectified cameras 20 mm apart along x, with the per-stage cameras, depth range (mm) and
    a ground-truth depth plane and mask per stage: the inputs and targets of one training/test batch, made of
    samples of the data sets' own contract (:func:`~mvsmamba.data.sample.make_sample`)."""

    generator = torch.Generator().manual_seed(0)
    K = np.array([[1.2 * width, 0, width / 2], [0, 1.2 * width, height / 2], [0, 0, 1.0]])
    extrinsics = np.repeat(np.eye(4)[None], views, axis=0)
    extrinsics[:, 0, 3] = -20.0 * np.arange(views)
    samples = [make_sample(torch.rand(views, 3, height, width, generator=generator), extrinsics,
                           np.repeat(K[None], views, axis=0), (425.0, 935.0), "synthetic", 0, range(1, views),
                           depth=np.full((height, width), 700.0, np.float32),
                           mask=np.ones((height, width), np.float32)) for _ in range(batch)]
    collated = default_collate(samples)
    return {key: {s: v.to(device) for s, v in value.items()} if isinstance(value, dict) else value.to(device)
            for key, value in collated.items() if key in ("imgs", "proj_matrices", "depth_values", "depth", "mask")}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


#: ``--precision`` -> the autocast dtype (None: float32 throughout), as Lightning's "bf16-mixed" / "16-mixed"
AUTOCAST = dict(zip(PRECISIONS, (None, torch.bfloat16, torch.float16)))


def _autocast(batch: dict, precision: str):
    if precision not in AUTOCAST:
        raise ValueError(f"precision must be one of {', '.join(AUTOCAST)}, got {precision!r}")
    dtype = AUTOCAST[precision]
    return torch.autocast(batch["imgs"].device.type, dtype=dtype, enabled=dtype is not None)


def inference_step(net: MVSMambaNet, batch: dict, precision: str = "32") -> Callable[[], torch.Tensor]:
    """One test forward (eval mode, inference_mode, autocast to ``precision``); the step returns the depth map."""
    net.eval()

    def step() -> torch.Tensor:
        with torch.inference_mode(), _autocast(batch, precision):
            return net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])["depth"]

    return step


def training_step(net: MVSMambaNet, batch: dict, precision: str = "32") -> Callable[[], torch.Tensor]:
    """One training step: forward (autocast to ``precision``), the paper's cross-entropy loss, backward, Adam (lr
    1e-3); float16 scales the loss as Lightning's "16-mixed" does. The step returns the loss."""
    net.train()
    loss_fn = DepthCrossEntropyLoss()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    scaler = torch.amp.GradScaler(batch["imgs"].device.type, enabled=precision == "fp16")

    def step() -> torch.Tensor:
        optimizer.zero_grad(set_to_none=True)
        with _autocast(batch, precision):
            outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
            loss, _ = loss_fn(outputs, batch["depth"], batch["mask"])
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
        return loss.detach()

    return step


MODES = {"inference": inference_step, "training": training_step}


def timed(step: Callable[[], None], device: torch.device) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) of one call."""
    _sync(device)
    wall, cpu = time.perf_counter(), time.process_time()
    step()
    _sync(device)
    return time.perf_counter() - wall, time.process_time() - cpu


def time_steps(net: MVSMambaNet, batch: dict, repeats: int = 3, warmup: int = 1,
               mode: str = "inference", precision: str = "32") -> list[float]:
    """Wall seconds of ``repeats`` steps of ``mode`` after ``warmup`` untimed ones."""
    device = batch["imgs"].device
    step = MODES[mode](net, batch, precision)
    for _ in range(warmup):
        step()
    return [timed(step, device)[0] for _ in range(repeats)]


def _proc_status_gb(field: str) -> float | None:
    """A memory field of /proc/self/status (VmRSS, VmHWM) in GB; None off Linux."""
    try:
        with open("/proc/self/status", encoding="utf-8") as status:
            line = next(line for line in status if line.startswith(field + ":"))
    except (OSError, StopIteration):
        return None
    return int(line.split()[1]) / 1024 ** 2  # kB


def _peak_rss_gb() -> float:
    """Peak RSS of this process. VmHWM, where there is one: ru_maxrss (:func:`peak_memory_gb`) of a process started
    by a large parent keeps the parent's RSS at the fork, so it would hide the child's own peak."""
    peak = _proc_status_gb("VmHWM")
    return peak_memory_gb(torch.device("cpu")) if peak is None else peak


def memory_child(aggregation: str, mode: str, views: int, height: int, width: int, batch_size: int,
                  precision: str = "32", overrides: Sequence[str] = ()) -> dict:
    """Peak memory of two steps of ``mode`` in this (fresh) process: RSS peak, and its rise over the RSS before."""
    torch.manual_seed(0)
    net = build_net(aggregation, overrides)
    batch = synthetic_batch(batch_size, views, height, width)
    step = MODES[mode](net, batch, precision)
    before = _proc_status_gb("VmRSS")
    step()
    step()
    peak = _peak_rss_gb()
    return {"peak_memory_gb": peak, "peak_above_start_gb": None if before is None else peak - before}


def measure_peak_memory(aggregation: str, mode: str = "inference", views: int = 5, height: int = 512,
                        width: int = 640, batch_size: int = 1, device: str = "cpu",
                        retain: bool | None = None, precision: str = "32", overrides: Sequence[str] = ()) -> dict:
    """Peak memory (GB) of ``mode`` for one config: CUDA max allocated, or on CPU the peak RSS of a subprocess
    (``peak_memory_gb``) and its rise over the RSS just before the first step (``peak_above_start_gb``). ``retain``:
    whether the subprocess keeps freed memory (:mod:`mvsmamba.utils.host_memory`); None, as the mode's entry point does."""
    if retain is None:
        retain = retains_freed_memory(mode)
    if torch.device(device).type == "cuda":
        torch.manual_seed(0)
        net = build_net(aggregation, overrides).to(device)
        batch = synthetic_batch(batch_size, views, height, width, device)
        step = MODES[mode](net, batch, precision)
        torch.cuda.reset_peak_memory_stats(device)
        step()
        return {"peak_memory_gb": peak_memory_gb(torch.device(device))}
    command = [sys.executable, "-m", "mvsmamba.tools.profile", "--memory-child", "--aggregation", aggregation,
               "--mode", mode, "--views", str(views), "--height", str(height), "--width", str(width),
               "--batch-size", str(batch_size), "--precision", precision,
               "--keep-freed-memory" if retain else "--system-allocator",
               *(f"--override={override}" for override in overrides)]
    # the child imports this very package, also when it is not installed but on sys.path
    package_root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")])))
    result = subprocess.run(command, capture_output=True, text=True, check=True, env=env)
    return json.loads(result.stdout.strip().splitlines()[-1])


def efficiency_profile(aggregation: str = "dm_sdm", views: int = 5, height: int = 832, width: int = 1152,
                       repeats: int = 3, warmup: int = 1, device: str = "cpu", mode: str = "inference",
                       retain: bool | None = None, precision: str = "32", overrides: Sequence[str] = ()) -> dict:
    """Parameters, peak memory (GB) and median seconds per 5-view sample (warm-up excluded) of one config; the
    times are taken in this process, whose allocator the caller has set (``retain`` is for the memory child)."""
    torch.manual_seed(0)
    net = build_net(aggregation, overrides).to(device)
    times = time_steps(net, synthetic_batch(1, views, height, width, device), repeats, warmup, mode, precision)
    return {
        "aggregation": aggregation, "overrides": list(overrides), "mode": mode, "precision": precision,
        "device": torch.device(device).type,
        "resolution": f"{height}x{width}", "views": views, "threads": torch.get_num_threads(),
        "params": sum(p.numel() for p in net.parameters()),
        "time_per_sample_s": statistics.median(times), "times_s": times,
        **measure_peak_memory(aggregation, mode, views, height, width, 1, device, retain, precision, overrides),
    }
