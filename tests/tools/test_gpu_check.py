"""The one-shot device check runs on the CPU on tiny shapes (as it does in CI, so that it keeps working until a GPU
comes) and writes one JSON naming the device, with every figure finite and positive."""
import json
import math
import sys

import pytest
import torch

from mvsmamba.tools import device_checks, gpu_check


def numbers(tree, path=""):
    """(path, value) of every number in a JSON tree (booleans aside)."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from numbers(value, f"{path}.{key}")
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            yield from numbers(value, f"{path}[{i}]")
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield path, tree


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    if torch.cuda.is_available():
        pytest.skip("on a GPU the check measures the real settings: run it by hand")
    output = tmp_path_factory.mktemp("gpu_check") / "gpu.json"
    torch.manual_seed(0)
    returned = gpu_check.main(["--output", str(output), "--no-pytest"])
    written = json.loads(output.read_text())
    assert written == json.loads(json.dumps(returned))
    return written


def test_the_check_names_the_device_and_runs_every_step(report):
    assert report["errors"] == {}
    assert report["mode"] == "tiny" and report["device"]["type"] == "cpu" and report["device"]["name"]
    assert report["device"]["torch"] == torch.__version__
    for step in ("table1", "scan_backends", "training_step", "bf16_agreement", "pytest_gpu"):
        assert step in report and step in report["step_seconds"]
    assert report["pytest_gpu"] == {"status": "not run (--no-pytest)"}


def test_every_figure_is_finite_and_the_measured_ones_positive(report):
    found = dict(numbers(report))
    assert all(math.isfinite(v) for v in found.values()), found
    table = report["table1"]
    for variant in ("none", "dm_sdm"):
        assert table[variant]["seconds"] > 0 and table[variant]["peak_gb"] > 0
    assert table["seconds_ratio"] == table["dm_sdm"]["seconds"] / table["none"]["seconds"]
    assert report["training_step"]["seconds"] > 0 and report["training_step"]["loss_finite"]
    assert 0 <= report["bf16_agreement"]["within_1_percent"] <= 1


def test_every_backend_is_timed_on_a_scan_shape_of_the_network_and_agrees(report):
    scans = report["scan_backends"]
    assert {"chunked", "cpu"} <= set(scans["backends"]) and scans["auto"]["cpu"] == "cpu"
    (shape,) = scans["shapes"]  # tiny: one shape the network calls, cut down
    assert shape["calls"] >= 1 and shape["groups"] == 4 and shape["d_state"] == 16
    for backend in scans["backends"]:
        assert shape[backend]["forward_s"] > 0 and shape[backend]["forward_backward_s"] > 0
        assert shape[backend]["max_difference_from_chunked"] < 1e-4


def test_a_step_past_the_time_budget_is_skipped_and_says_so(monkeypatch):
    monkeypatch.setattr(device_checks, "build_net", lambda name: torch.nn.Identity())
    report = device_checks.run_check(tiny=True, pytest_gpu=False, budget_s=-1.0)
    for step in ("table1", "scan_backends", "training_step", "bf16_agreement", "pytest_gpu"):
        assert report[step] == {"status": "skipped (the time budget of -1 s was spent)"}


def test_without_pytest_the_gpu_tests_are_recorded_as_not_run(monkeypatch):
    monkeypatch.setitem(sys.modules, "pytest", None)  # `import pytest` raises ImportError
    assert device_checks.check_pytest_gpu(True) == {"status": "not run (pytest is not installed)"}
