"""A training run killed at any moment (SIGKILL, SIGTERM/SIGUSR1 as SLURM sends them, Ctrl-C) and resumed with
ckpt_path=last ends with the same weights and metrics as the uninterrupted run: bit for bit on CPU. And
ckpt_path=last resumes a run of the same experiment only, in a sweep the same job, never another run's weights."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
# 2 epochs of 4 steps; the full network on 64x64, 3 views
# the shared tiny configuration, 2 epochs of 4 steps with colour jitter (every random draw must repeat)
RUN = ["debug=tiny", "data.train_samples_per_epoch=8", "trainer.max_epochs=2", "trainer.limit_val_batches=2",
       "test=false", "~logger", "~callbacks.lr_monitor", "data.train_options.color_jitter=true"]

#: the optimizer step after which the killed runs receive their signal: the middle of the second epoch
STOP_STEP = 6


def _ctrl_c_as_from_a_terminal() -> None:
    # a suite started in the background (`cmd &`, nohup) hands its children an ignored SIGINT, which Python and the
    # trainer rightly keep ignoring; the Ctrl-C case needs the disposition a terminal gives
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(tmp: Path, name: str, *extra: str) -> subprocess.Popen:
    out = tmp / "logs" / "train" / "runs" / name
    args = [sys.executable, "src/train.py", *RUN, f"paths.data_dir={tmp / 'data'}", f"paths.log_dir={tmp / 'logs'}",
            f"hydra.run.dir={out}", *extra]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests")])}
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=_ctrl_c_as_from_a_terminal)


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


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "SIGUSR1", "SIGINT"])
def test_a_killed_run_resumes_to_the_uninterrupted_result(uninterrupted, how):
    tmp, reference = uninterrupted
    name = f"killed_{how}"
    # the run parks after step 6 (the middle of epoch 2, after epoch 1's last.ckpt): the signal lands there
    marker = tmp / f"{name}.step"
    process = start(tmp, name, "+callbacks.gate._target_=helpers.signal_gate.WaitForSignalAt",
                    f"+callbacks.gate.step={STOP_STEP}", f"+callbacks.gate.marker={marker}")
    wait_for(marker, process)
    process.send_signal(getattr(signal, how))
    code, output = finish(process)
    last = tmp / "logs" / "train" / "runs" / name / "checkpoints" / "last.ckpt"
    saved = torch.load(last, map_location="cpu", weights_only=False)  # never truncated
    if how == "SIGKILL":  # nothing is saved on the way out: the resume starts from epoch 1's last.ckpt
        assert code == -signal.SIGKILL
        assert saved["global_step"] == 4
    else:  # a stop signal saves last.ckpt at the next batch boundary and exits with 143 (130 for Ctrl-C)
        assert code == (130 if how == "SIGINT" else 143), output[-3000:]
        assert "resume with ckpt_path=last" in output
        assert saved["global_step"] == STOP_STEP  # mid-epoch: the resume must restore the data order
    resumed_name = f"resumed_{how}"
    # ckpt_path=last: the newest last.ckpt of this task's runs, i.e. the killed run's
    os.utime(last)
    code, output = finish(start(tmp, resumed_name, "ckpt_path=last"))
    assert code == 0, output[-3000:]
    assert_same(final_state(tmp, resumed_name), reference)


# ----------------------------------------------------------------------------------------------- whose checkpoint

TINY = ["debug=tiny", "test=false", "~logger", "~callbacks.lr_monitor"]


def train_run(entry_point, tmp: Path, *overrides: str):
    flags = [o for o in overrides if o.startswith("-")]
    done = entry_point("train", *flags, *TINY, f"paths.root_dir={tmp}", *(o for o in overrides if o not in flags))
    return done.returncode, done.stdout + done.stderr


def resumed_from(output: str) -> str:
    line = next(line for line in output.splitlines() if "ckpt_path=last: resuming" in line)
    return line.split("resuming ", 1)[1].split(" (run", 1)[0]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory, entry_point):
    """Runs of two different configs (the full network, then the one without aggregation: the newer one)."""
    tmp = tmp_path_factory.mktemp("whose")
    for name, overrides in (("full", []), ("none", ["aggregation=none"])):
        code, output = train_run(entry_point, tmp, f"hydra.run.dir={tmp}/logs/train/runs/{name}", *overrides)
        assert code == 0, output[-3000:]
    return tmp


def test_last_resumes_the_run_of_the_same_config_not_the_newest(two_runs, entry_point):
    tmp = two_runs
    code, output = train_run(entry_point, tmp, f"hydra.run.dir={tmp}/logs/train/runs/again", "ckpt_path=last")
    assert code == 0, output[-3000:]
    assert resumed_from(output) == str(tmp / "logs/train/runs/full/checkpoints/last.ckpt")


def test_without_a_run_of_the_same_config_last_is_one_line_listing_what_was_found(two_runs, entry_point):
    tmp = two_runs
    code, output = train_run(entry_point, tmp, f"hydra.run.dir={tmp}/logs/train/runs/other", "ckpt_path=last",
                             "seed=7")
    assert code == 1, output[-3000:]
    line = output.strip().splitlines()[-1]
    assert line.startswith("error: ckpt_path=last: none of the 2 last.ckpt") and "Traceback" not in output
    assert f"{tmp}/logs/train/runs/full (differs in seed 7 (there 0))" in line
    assert f"{tmp}/logs/train/runs/none (differs in aggregation=dm_sdm (there none), seed 7 (there 0))" in line


def test_each_job_of_a_sweep_resumes_its_own_checkpoint(tmp_path, entry_point):
    sweep = ["-m", "seed=1,2", f"hydra.sweep.dir={tmp_path}/logs/train/multiruns/first"]
    code, output = train_run(entry_point, tmp_path, *sweep)
    assert code == 0, output[-3000:]
    # the sweep again in another folder (a new launch), then requeued into its own folder: each job its own
    for folder in ("second", "first"):
        code, output = train_run(entry_point, tmp_path, "-m", "seed=1,2", "ckpt_path=last",
                                 f"hydra.sweep.dir={tmp_path}/logs/train/multiruns/{folder}")
        assert code == 0, output[-3000:]
        chosen = [line.split("resuming ", 1)[1].split(" (run", 1)[0] for line in output.splitlines()
                  if "ckpt_path=last: resuming" in line]
        assert chosen == [f"{tmp_path}/logs/train/multiruns/first/{job}/checkpoints/last.ckpt" for job in (0, 1)]
