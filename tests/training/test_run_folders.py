"""Every run and every sweep gets a folder of its own, made atomically: runs started in the same second (a SLURM
array, a shell loop) never share one, a SLURM job is named by its ids, and ckpt_path=last still finds the newest
last.ckpt among the new names."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mvsmamba.checkpoints import find_resume_checkpoint
from mvsmamba.checkpoints.records import RECORD_KEY
from mvsmamba.utils.resolvers import run_folder

ROOT = Path(__file__).resolve().parents[2]
#: the second two runs start in, whatever the clock says: the stem Hydra's run.dir gives the resolver
SAME_SECOND = "2026-01-01_12-00-00"
NOT_SLURM = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_")}
CLAIM = "import sys; from mvsmamba.utils.resolvers import run_folder; print(run_folder(sys.argv[1]))"


def claim_in_new_processes(stem: str, count: int, **env: str) -> list[str]:
    """The folders ``count`` fresh processes, started together, claim for the same stem."""
    environment = {**NOT_SLURM, "PYTHONPATH": str(ROOT / "src"), **env}
    processes = [subprocess.Popen([sys.executable, "-c", CLAIM, stem], env=environment, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for _ in range(count)]
    outputs = [process.communicate(timeout=60) for process in processes]
    assert all(process.returncode == 0 for process in processes), [err for _, err in outputs]
    return [out.strip() for out, _ in outputs]


def test_processes_that_start_in_the_same_second_get_folders_of_their_own(tmp_path):
    stem = tmp_path / "train" / "runs" / SAME_SECOND
    folders = claim_in_new_processes(str(stem), 4)
    assert len(set(folders)) == 4
    assert all(re.fullmatch(rf"{SAME_SECOND}_[0-9a-f]{{4}}", Path(f).name) for f in folders), folders
    assert sorted(p.name for p in stem.parent.iterdir()) == sorted(Path(f).name for f in folders)  # all made


def test_a_slurm_job_is_named_by_its_ids_and_another_run_of_it_in_the_same_second_gets_a_number(tmp_path):
    stem = str(tmp_path / "runs" / SAME_SECOND)
    array_task = {"SLURM_JOB_ID": "1007", "SLURM_ARRAY_JOB_ID": "1000", "SLURM_ARRAY_TASK_ID": "7"}
    assert Path(run_folder(stem, array_task)).name == f"{SAME_SECOND}_1000_7"
    job = claim_in_new_processes(stem, 1, SLURM_JOB_ID="1007") + claim_in_new_processes(stem, 1, SLURM_JOB_ID="1007")
    assert [Path(f).name for f in job] == [f"{SAME_SECOND}_1007", f"{SAME_SECOND}_1007-2"]
    # the tasks of one multi-task step are the ranks of one run: they share its folder
    ranks = claim_in_new_processes(str(tmp_path / "ddp" / SAME_SECOND), 2, SLURM_JOB_ID="2000", SLURM_NTASKS="2")
    assert [Path(f).name for f in ranks] == [f"{SAME_SECOND}_2000"] * 2


def test_a_process_keeps_its_folder_and_a_folder_that_cannot_be_made_is_left_to_hydra(tmp_path):
    stem = str(tmp_path / "runs" / SAME_SECOND)
    assert run_folder(stem) == run_folder(stem)  # Hydra resolves the run's folder several times
    assert len(list((tmp_path / "runs").iterdir())) == 1
    (tmp_path / "file").write_text("")
    unmakeable = run_folder(str(tmp_path / "file" / "runs" / SAME_SECOND))  # Hydra's mkdir names it in the error
    assert re.fullmatch(rf"{SAME_SECOND}_[0-9a-f]{{4}}", Path(unmakeable).name)


def test_the_configured_run_and_sweep_folders_are_claimed_beside_the_time(compose_config, tmp_path):
    cfg = compose_config("train")
    run, sweep = Path(cfg.hydra.run.dir), Path(cfg.hydra.sweep.dir)
    assert run.parent == tmp_path / "logs" / "train" / "runs" and run.is_dir()
    assert sweep.parent == tmp_path / "logs" / "train" / "multiruns" and sweep.is_dir()
    for folder in (run, sweep):
        assert re.fullmatch(r"\d{4}-\d\d-\d\d_\d\d-\d\d-\d\d_[0-9a-f]{4}", folder.name), folder
    assert Path(cfg.hydra.run.dir) == run  # resolved again: the same folder


def _checkpoint(folder: Path, fingerprint: str) -> Path:
    path = folder / "checkpoints" / "last.ckpt"
    path.parent.mkdir(parents=True)
    torch.save({RECORD_KEY: {"run": {"fingerprint": fingerprint, "output_dir": str(folder)}}}, path)
    return path


def test_ckpt_path_last_takes_the_newest_and_between_equal_times_the_later_folder(tmp_path):
    runs = tmp_path / "train" / "runs"
    older = _checkpoint(runs / "2026-01-01_12-00-00_ffff", "abc")
    later = _checkpoint(runs / "2026-01-01_12-00-01_0000", "abc")
    _checkpoint(runs / "2026-01-01_12-00-02_1234", "another experiment")
    here = {"fingerprint": "abc", "output_dir": str(runs / "now")}
    for path in (older, later):  # written in the same clock tick
        os.utime(path, ns=(10**18, 10**18))
    assert find_resume_checkpoint(tmp_path, "train", here) == later
    os.utime(older, ns=(10**18 + 1, 10**18 + 1))
    assert find_resume_checkpoint(tmp_path, "train", here) == older


TINY = ["debug=tiny", "test=false", "~logger", "~callbacks.lr_monitor", "trainer.limit_val_batches=1",
        "cpu_threads=1"]


def test_two_training_runs_started_together_in_the_same_second_keep_their_own_files(tmp_path):
    """The issue's reproduction (`for s in 1 2; do python src/train.py debug=tiny seed=$s & done`), with the clock
    frozen: both runs' folder stem is the same second."""
    runs = tmp_path / "logs" / "train" / "runs"
    env = {**NOT_SLURM, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests")])}
    processes = [subprocess.Popen([sys.executable, str(ROOT / "src" / "train.py"), *TINY, f"seed={seed}",
                                   f"paths.root_dir={tmp_path}", f"paths.data_dir={ROOT / 'data'}",
                                   f"hydra.run.dir=${{run_folder:{runs / SAME_SECOND}}}"],
                                  cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for seed in (1, 2)]
    outputs = [process.communicate(timeout=600)[0] for process in processes]
    assert [process.returncode for process in processes] == [0, 0], [out[-2000:] for out in outputs]
    folders = sorted(runs.iterdir())
    assert len(folders) == 2
    seeds = {json.loads((f / "results.json").read_text())["seed"]: f for f in folders}
    assert set(seeds) == {1, 2}
    for seed, folder in seeds.items():
        assert json.loads((folder / "run_info.json").read_text())["output_dir"] == str(folder)
        assert f"seed={seed}" in (folder / ".hydra" / "overrides.yaml").read_text()
        assert torch.load(folder / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == 2
        # ckpt_path=last of either experiment resumes its own run
        record = json.loads((folder / "run_info.json").read_text())
        assert find_resume_checkpoint(tmp_path / "logs", "train", record) == folder / "checkpoints" / "last.ckpt"
