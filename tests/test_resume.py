"""A training run killed at any moment (SIGKILL, or SIGTERM/SIGUSR1 as SLURM sends them) and resumed with
ckpt_path=last ends with the same weights and metrics as the uninterrupted run: bit for bit on CPU."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
# 2 epochs of 4 steps; the full network on 64x64, 3 views
RUN = ["data.generator.image_size=[64,64]", "data.generator.n_views=12", "data.train_scans=[scan1]",
       "data.val_scans=[scan2]", "data.test_scans=[scan2]", "data.n_views=3", "data.options.lights=[3]",
       "data.train_samples_per_epoch=8", "data.batch_size=2", "trainer.max_epochs=2", "+trainer.limit_val_batches=2",
       "test=false", "~logger", "~callbacks.rich_progress_bar", "+trainer.enable_progress_bar=false",
       "~callbacks.lr_monitor", "data.train_options.color_jitter=true"]

#: the optimizer step after which the killed runs receive their signal: the middle of the second epoch
STOP_STEP = 6


def start(tmp: Path, name: str, *extra: str) -> subprocess.Popen:
    out = tmp / "logs" / "train" / "runs" / name
    args = [sys.executable, "src/train.py", *RUN, f"paths.data_dir={tmp / 'data'}", f"paths.log_dir={tmp / 'logs'}",
            f"hydra.run.dir={out}", *extra]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests")])}
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(process: subprocess.Popen, timeout: float = 300) -> tuple[int, str]:
    output, _ = process.communicate(timeout=timeout)
    return process.returncode, output


def final_state(tmp: Path, name: str) -> tuple[dict, dict]:
    out = tmp / "logs" / "train" / "runs" / name
    weights = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    return weights, json.loads((out / "results.json").read_text())["metrics"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("resume")
    code, output = finish(start(tmp, "reference"))
    assert code == 0, output[-3000:]
    return tmp, final_state(tmp, "reference")


def wait_for(path: Path, process: subprocess.Popen, timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert process.poll() is None, finish(process)[1][-3000:]
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


def assert_same(resumed: tuple[dict, dict], reference: tuple[dict, dict]) -> None:
    (ckpt, metrics), (ref_ckpt, ref_metrics) = resumed, reference
    assert ckpt["global_step"] == ref_ckpt["global_step"] == 8
    assert ckpt["state_dict"].keys() == ref_ckpt["state_dict"].keys()
    for name, value in ref_ckpt["state_dict"].items():
        assert torch.equal(ckpt["state_dict"][name], value), name
    assert metrics == ref_metrics


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "SIGUSR1"])
def test_a_killed_run_resumes_to_the_uninterrupted_result(uninterrupted, how):
    tmp, reference = uninterrupted
    name = f"killed_{how}"
    # the run parks after step 6 (the middle of epoch 2, after epoch 1's last.ckpt): the signal lands there
    marker = tmp / f"{name}.step"
    process = start(tmp, name, "+callbacks.gate._target_=signal_gate.WaitForSignalAt",
                    f"+callbacks.gate.step={STOP_STEP}", f"+callbacks.gate.marker={marker}")
    wait_for(marker, process)
    process.send_signal(getattr(signal, how))
    code, output = finish(process)
    last = tmp / "logs" / "train" / "runs" / name / "checkpoints" / "last.ckpt"
    saved = torch.load(last, map_location="cpu", weights_only=False)  # never truncated
    if how == "SIGKILL":  # nothing is saved on the way out: the resume starts from epoch 1's last.ckpt
        assert code == -signal.SIGKILL
        assert saved["global_step"] == 4
    else:  # a stop signal saves last.ckpt at the next batch boundary and exits with 143
        assert code == 143, output[-3000:]
        assert "resume with ckpt_path=last" in output
        assert saved["global_step"] == STOP_STEP  # mid-epoch: the resume must restore the data order
    resumed_name = f"resumed_{how}"
    # ckpt_path=last: the newest last.ckpt of this task's runs, i.e. the killed run's
    os.utime(last)
    code, output = finish(start(tmp, resumed_name, "ckpt_path=last"))
    assert code == 0, output[-3000:]
    assert_same(final_state(tmp, resumed_name), reference)
