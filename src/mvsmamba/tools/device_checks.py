"""The steps of the one-shot device check (``mvsmamba-gpu-check``; what each measures: that command's module,
:mod:`mvsmamba.tools.gpu_check`). Imports torch, triton, the network and Hydra, nothing of Lightning, OpenCV, SciPy
or the data readers, so that it runs on a bare machine with PyTorch and Triton.
"""
from __future__ import annotations

import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import torch

from mvsmamba.ssm import available_backends, mamba, triton_kernel
from mvsmamba.ssm.scan_backends import auto_backend_choices, selective_scan

__all__ = ["SETTINGS", "check_pytest_gpu", "run_check"]

_CONF = Path(__file__).resolve().parents[3] / "conf"
_TESTS = Path(__file__).resolve().parents[3] / "tests"
#: the shapes of each mode: Table 1 (height, width, views), the training step (height, width, views, batch)
SETTINGS = {
    "gpu": {"table1": (832, 1152, 5), "train": (512, 640, 5, 2), "repeats": 3, "warmup": 1},
    "tiny": {"table1": (64, 64, 2), "train": (64, 64, 2, 1), "repeats": 1, "warmup": 0},
}
#: the tiny check times one scan shape, cut to batch 1 and at most these channels and steps (Triton's interpreter
#: is slow)
_TINY_SCAN = {"dim": 8, "length": 64}
_BASELINE, _VARIANT = "none", "dm_sdm"


# --------------------------------------------------------------------------------------------------------------------
# inputs and measurement
# --------------------------------------------------------------------------------------------------------------------

def build_net(aggregation: str) -> torch.nn.Module:
    """The network of ``train.py aggregation=<aggregation>`` from the repository's configs (Hydra compose)."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    import mvsmamba.utils.resolvers  # noqa: F401  (the configs' resolvers)

    with initialize_config_dir(config_dir=str(_CONF), version_base=None):
        config = compose(config_name="train", overrides=[f"aggregation={aggregation}"])
    return instantiate(config.model.net)


def camera_batch(batch: int, views: int, height: int, width: int, device: torch.device) -> dict[str, Any]:
    """A textured plane 700 mm in front of rectified cameras 20 mm apart along x (focal length 1.2 W), in the
    batch layout of docs/architecture.md: imgs (B, V, 3, H, W) (view v is the reference shifted by the plane's
    disparity), proj_matrices stage1..4 (B, V, 2, 4, 4), depth_values (B, 2) in mm, the plane's depth and its mask
    per stage (B, H_s, W_s)."""
    generator = torch.Generator().manual_seed(0)
    plane_mm, baseline_mm, focal = 700.0, 20.0, 1.2 * width
    shifts = [round(focal * baseline_mm * v / plane_mm) for v in range(views)]
    coarse = torch.rand(1, 3, max(2, height // 8), max(2, (width + shifts[-1]) // 8), generator=generator)
    canvas = torch.nn.functional.interpolate(coarse, size=(height, width + shifts[-1]), mode="bicubic",
                                             align_corners=False).clamp(0, 1)[0]
    imgs = torch.stack([canvas[:, :, s:s + width] for s in shifts])
    extrinsics = torch.eye(4).repeat(views, 1, 1)
    extrinsics[:, 0, 3] = -baseline_mm * torch.arange(views)
    proj, depth, mask = {}, {}, {}
    for stage, scale in (("stage1", 8), ("stage2", 4), ("stage3", 2), ("stage4", 1)):
        h, w = height // scale, width // scale
        intrinsics = torch.eye(4)
        intrinsics[:3, :3] = torch.tensor([[focal / scale, 0, w / 2], [0, focal / scale, h / 2], [0, 0, 1.0]])
        matrices = torch.stack([extrinsics, intrinsics.repeat(views, 1, 1)], dim=1)
        proj[stage] = matrices.repeat(batch, 1, 1, 1, 1).to(device)
        depth[stage] = torch.full((batch, h, w), plane_mm, device=device)
        mask[stage] = torch.ones(batch, h, w, device=device)
    return {"imgs": imgs.repeat(batch, 1, 1, 1, 1).to(device), "proj_matrices": proj,
            "depth_values": torch.tensor([[425.0, 935.0]] * batch, device=device), "depth": depth, "mask": mask}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def _peak_gb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 1e9
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # Linux reports kB


def timed(step: Callable[[], Any], device: torch.device, settings: dict) -> dict[str, Any]:
    """Median and all wall seconds of ``repeats`` calls after ``warmup`` untimed ones, and the peak GB over them."""
    for _ in range(settings["warmup"]):
        step()
    _sync(device)
    _reset_peak(device)
    seconds = []
    for _ in range(settings["repeats"]):
        start = time.perf_counter()
        step()
        _sync(device)
        seconds.append(time.perf_counter() - start)
    return {"seconds": statistics.median(seconds), "times_s": seconds, "peak_gb": _peak_gb(device)}


def _depth(net, batch, autocast: torch.dtype | None = None) -> torch.Tensor:
    device = batch["imgs"].device
    with torch.inference_mode(), torch.autocast(device.type, dtype=autocast or torch.bfloat16,
                                                enabled=autocast is not None):
        return net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])["depth"].float()


# --------------------------------------------------------------------------------------------------------------------
# the steps
# --------------------------------------------------------------------------------------------------------------------

def check_table1(device: torch.device, settings: dict, nets: dict) -> dict[str, Any]:
    height, width, views = settings["table1"]
    batch = camera_batch(1, views, height, width, device)
    result: dict[str, Any] = {"height": height, "width": width, "views": views, "batch": 1, "precision": "float32"}
    for name in (_BASELINE, _VARIANT):
        net = nets[name]
        result[name] = timed(lambda: _depth(net, batch), device, settings)
    result["seconds_ratio"] = result[_VARIANT]["seconds"] / result[_BASELINE]["seconds"]
    result["peak_gb_ratio"] = result[_VARIANT]["peak_gb"] / result[_BASELINE]["peak_gb"]
    return result


def network_scan_shapes(net, batch) -> list[dict[str, Any]]:
    """The (batch, dim, L, groups, N) of every distinct scan call of one forward of ``net``."""
    seen: dict[tuple, dict] = {}
    original = mamba.selective_scan

    def recording(u, delta, A, B, C, *args, **kwargs):
        groups = B.shape[1] if B.dim() == 4 else 1
        key = (*u.shape, groups, A.shape[1])
        seen.setdefault(key, dict(zip(("batch", "dim", "length", "groups", "d_state"), key), calls=0))["calls"] += 1
        return original(u, delta, A, B, C, *args, **kwargs)

    mamba.selective_scan = recording
    try:
        _depth(net, batch)
    finally:
        mamba.selective_scan = original
    return list(seen.values())


def _scan_inputs(shape: dict, device: torch.device, grad: bool) -> dict[str, torch.Tensor]:
    """Scan arguments as the network makes them: softplus steps around 0.1, A = -(1..N), 4 groups of B and C."""
    generator = torch.Generator().manual_seed(0)
    batch, dim, length, groups, d_state = (shape[k] for k in ("batch", "dim", "length", "groups", "d_state"))

    def randn(*size, scale=1.0):
        return (scale * torch.randn(*size, generator=generator)).to(device).requires_grad_(grad)

    A = -torch.arange(1, d_state + 1, dtype=torch.float32).repeat(dim, 1).to(device).requires_grad_(grad)
    return {"u": randn(batch, dim, length), "delta": randn(batch, dim, length), "A": A,
            "B": randn(batch, groups, d_state, length), "C": randn(batch, groups, d_state, length), "D": randn(dim),
            "z": randn(batch, dim, length), "delta_bias": randn(dim, scale=0.1) - 2.0}


def check_scan_backends(device: torch.device, settings: dict, nets: dict, tiny: bool) -> dict[str, Any]:
    height, width, views = settings["table1"]
    shapes = network_scan_shapes(nets[_VARIANT], camera_batch(1, views, height, width, device))
    backends = [b for b in available_backends() if b != "reference"]
    if device.type == "cuda":
        backends = [b for b in backends if b != "cpu"]
    elif not triton_kernel.interpreted():
        backends = [b for b in backends if b != "triton"]
    result: dict[str, Any] = {"backends": backends, "auto": auto_backend_choices(), "shapes": []}
    if tiny:
        smallest = min(shapes, key=lambda s: s["dim"] * s["length"])
        shapes = [dict(smallest, batch=1, **{k: min(smallest[k], v) for k, v in _TINY_SCAN.items()})]
    for shape in shapes:
        entry: dict[str, Any] = dict(shape)
        reference = None
        for backend in ["chunked", *[b for b in backends if b != "chunked"]]:
            inputs = _scan_inputs(shape, device, grad=False)
            forward = timed(lambda: selective_scan(**inputs, delta_softplus=True, backend=backend), device,
                            settings)
            y = selective_scan(**inputs, delta_softplus=True, backend=backend)
            leaves = _scan_inputs(shape, device, grad=True)

            def step():
                out = selective_scan(**leaves, delta_softplus=True, backend=backend)
                out.square().mean().backward()

            both = timed(step, device, settings)
            reference = y if reference is None else reference
            entry[backend] = {"forward_s": forward["seconds"], "forward_backward_s": both["seconds"],
                              "peak_gb": both["peak_gb"],
                              "max_difference_from_chunked": (y.float() - reference.float()).abs().max().item()}
        result["shapes"].append(entry)
    return result


def check_training_step(device: torch.device, settings: dict, nets: dict) -> dict[str, Any]:
    # only this check needs it: the device check runs where Lightning, OpenCV and SciPy are absent
    from mvsmamba.models.losses import DepthCrossEntropyLoss

    height, width, views, batch_size = settings["train"]
    batch = camera_batch(batch_size, views, height, width, device)
    net = nets[_VARIANT]
    net.train()
    loss_fn = DepthCrossEntropyLoss()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []

    def step():
        optimizer.zero_grad(set_to_none=True)
        outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        loss, _ = loss_fn(outputs, batch["depth"], batch["mask"])
        loss.backward()
        optimizer.step()
        losses.append(loss.item())

    result = timed(step, device, settings)
    net.eval()
    return {"height": height, "width": width, "views": views, "batch": batch_size, **result,
            "loss_finite": all(math.isfinite(v) for v in losses)}


def check_bf16(device: torch.device, settings: dict) -> dict[str, Any]:
    """The shipped pretrained network (trained weights: an untrained one's depth is noise under any precision) on
    the textured plane at the Table 1 setting, under bf16 autocast against float32."""
    # only this check needs it: the device check runs where Lightning, OpenCV and SciPy are absent
    from mvsmamba.pretrained import load

    height, width, views = settings["table1"]
    batch = camera_batch(1, views, height, width, device)
    net = load(check=False).to(device).eval()
    exact = _depth(net, batch)
    mixed = _depth(net, batch, torch.bfloat16)
    error = (mixed - exact).abs()
    return {"height": height, "width": width, "views": views, "network": "pretrained synthetic_transfer",
            "within_1_percent": (error <= 0.01 * exact.abs()).float().mean().item(),
            "max_error_mm": error.max().item(), "mean_error_mm": error.mean().item(),
            "float32_mean_error_to_the_plane_mm": (exact - 700.0).abs().mean().item()}


def check_pytest_gpu(run: bool) -> dict[str, Any]:
    if not run:
        return {"status": "not run (--no-pytest)"}
    try:
        import pytest  # noqa: F401
    except ImportError:
        return {"status": "not run (pytest is not installed)"}
    if not _TESTS.is_dir():
        return {"status": f"not run (no tests at {_TESTS})"}
    # only the modules that hold GPU tests: collecting the whole suite would import Lightning and the data readers,
    # which a bare GPU machine lacks (a module that cannot be imported there is reported, the others run)
    modules = sorted(str(p) for p in _TESTS.rglob("test_*.py") if "mark.gpu" in p.read_text(encoding="utf-8"))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-m", "gpu", "-q", "-p", "no:cacheprovider",
                           "--continue-on-collection-errors", *modules],
                          cwd=_TESTS.parent, capture_output=True, text=True, timeout=240)
    lines = done.stdout.strip().splitlines()
    return {"status": "passed" if done.returncode in (0, 5) else "failed", "returncode": done.returncode,
            "modules": [str(Path(m).relative_to(_TESTS.parent)) for m in modules],
            "summary": lines[-1] if lines else "", "seconds": time.perf_counter() - start,
            "output_tail": done.stdout[-3000:] if done.returncode not in (0, 5) else ""}


# --------------------------------------------------------------------------------------------------------------------
# the check
# --------------------------------------------------------------------------------------------------------------------

def device_record(device: torch.device) -> dict[str, Any]:
    record = {"type": device.type, "torch": torch.__version__, "python": platform.python_version(),
              "cuda": torch.version.cuda, "triton": None, "triton_interpreted": None}
    try:
        # optional dependency
        import triton

        record.update(triton=triton.__version__, triton_interpreted=triton_kernel.interpreted())
    except ImportError:
        pass
    if device.type == "cuda":
        properties = torch.cuda.get_device_properties(device)
        record.update(name=properties.name, memory_gb=properties.total_memory / 1e9,
                      capability=f"{properties.major}.{properties.minor}")
    else:
        record.update(name=platform.processor() or platform.machine(), cpu_count=os.cpu_count(),
                      torch_threads=torch.get_num_threads())
    return record


def run_check(tiny: bool | None = None, pytest_gpu: bool = True, budget_s: float = 420.0) -> dict[str, Any]:
    """Every step; ``tiny`` None: tiny exactly when there is no CUDA device. A step that would start after
    ``budget_s`` seconds is skipped (and says so), so that the check ends within a lent machine's minutes."""
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    tiny = device.type != "cuda" if tiny is None else tiny
    settings = SETTINGS["tiny" if tiny else "gpu"]
    started = time.perf_counter()
    report: dict[str, Any] = {"device": device_record(device), "mode": "tiny" if tiny else "gpu", "errors": {}}
    torch.manual_seed(0)
    nets = {}
    try:
        nets = {name: build_net(name).to(device).eval() for name in (_BASELINE, _VARIANT)}
    except Exception as error:  # noqa: BLE001 - recorded; the scan steps still run
        report["errors"]["build"] = f"{type(error).__name__}: {error}"
    steps = {"table1": lambda: check_table1(device, settings, nets),
             "scan_backends": lambda: check_scan_backends(device, settings, nets, tiny),
             "training_step": lambda: check_training_step(device, settings, nets),
             "bf16_agreement": lambda: check_bf16(device, settings),
             "pytest_gpu": lambda: check_pytest_gpu(pytest_gpu)}
    for name, step in steps.items():
        step_start = time.perf_counter()
        if step_start - started > budget_s:
            report[name] = {"status": f"skipped (the time budget of {budget_s:.0f} s was spent)"}
            continue
        try:
            report[name] = step()
        except Exception as error:  # noqa: BLE001 - one failing step must not lose the others' figures
            report["errors"][name] = f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=3)}"
        report.setdefault("step_seconds", {})[name] = time.perf_counter() - step_start
    report["seconds"] = time.perf_counter() - started
    return report
