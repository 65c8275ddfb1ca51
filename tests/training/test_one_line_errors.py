"""What a user gets wrong is one line naming the key, file or folder and what to do, never a traceback: missing
mandatory values, nonsensical sizes, a folder that cannot be written, a full disk while saving a checkpoint."""
import errno
import os
import shutil
import subprocess

import pytest
import torch

TINY = ["debug=tiny"]


def last_line(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 1, done.stdout[-2000:] + done.stderr[-2000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    return done.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize("script, overrides, expected", [
    ("train", ["aggregation=dm_sdm", "data=dtu"],
     "error: data.root is not set: it must be the DTU training set as MVSNet preprocesses it (Cameras/train/, "
     "Cameras/pair.txt, Rectified/, Depths_raw/), e.g. data.root=/data/dtu_training; e.g. python src/train.py "
     "data=dtu data.root=/path/to/it"),
    ("eval", ["data=tanks", "ckpt_path=x.ckpt"], "error: data.root is not set: it must be Tanks-and-Temples"),
    ("eval", [], "error: ckpt_path is not set: the checkpoint to evaluate, e.g. "
                 "ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt"),
    ("train", [*TINY, "data.batch_size=0"], "error: data.batch_size must be an integer >= 1, got 0"),
])
def test_a_missing_or_nonsensical_value_is_one_line_naming_the_key(script, overrides, expected, tmp_path,
                                                                   entry_point):
    done = entry_point(script, *overrides, f"paths.root_dir={tmp_path}")
    assert last_line(done).startswith(expected)
    assert not (tmp_path / "data").exists()  # nothing was generated or trained


def test_a_log_folder_that_cannot_be_written_is_one_line_naming_it(tmp_path, entry_point):
    blocked = tmp_path / "logs"
    blocked.write_text("a file where the log folder should be")
    done = entry_point("train", *TINY, f"paths.root_dir={tmp_path}", f"paths.log_dir={blocked}")
    assert last_line(done).startswith(f"error: Not a directory: {blocked}/train")
    if os.geteuid() != 0:  # root writes into read-only folders
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        done = entry_point("train", *TINY, f"paths.root_dir={tmp_path}", f"paths.log_dir={locked}")
        assert last_line(done).startswith(f"error: Permission denied: {locked}")
        assert "choose a folder you can write" in last_line(done)


def test_the_default_folders_are_checked_too(tmp_path, entry_point):
    # no paths overrides: the folders hang off ${hydra:runtime.cwd}, unresolvable before Hydra starts the job
    (tmp_path / "logs").write_text("a file where the log folder should be")
    done = entry_point("train", *TINY, cwd=tmp_path)
    assert last_line(done).startswith(f"error: Not a directory: {tmp_path}/logs/train")
    assert "InterpolationResolutionError" not in done.stderr + done.stdout


def test_a_full_disk_while_saving_a_checkpoint_is_one_line_naming_the_file(tmp_path, monkeypatch):
    from mvsmamba.training.checkpoint_io import AtomicCheckpointIO
    from mvsmamba.training.errors import describe_os_error

    # torch writes into /dev/full, which answers every write with ENOSPC, as a full disk does
    real_save = torch.save
    monkeypatch.setattr(torch, "save", lambda obj, path: real_save(obj, "/dev/full"))
    target = tmp_path / "checkpoints" / "last.ckpt"
    monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(100, 100, 0))
    with pytest.raises(OSError) as error:
        AtomicCheckpointIO().save_checkpoint({"weights": torch.zeros(1 << 20)}, target)
    assert error.value.errno == errno.ENOSPC and not target.exists()
    assert describe_os_error(error.value) == (f"No space left on device: {target} (free some space there, or write "
                                              "elsewhere (paths.log_dir=..., eval.output_dir=...))")


def test_a_real_full_disk_ends_training_with_one_line(tmp_path, entry_point):
    small = tmp_path / "small"
    small.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(small)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("cannot mount a small file system here")
    try:
        done = entry_point("train", *TINY, f"paths.root_dir={tmp_path}", f"paths.log_dir={small}", "~logger",
                           "~callbacks.lr_monitor")
        line = last_line(done)
        assert line.startswith(f"error: No space left on device: {small}/train/runs/") and line.endswith(
            "(free some space there, or write elsewhere (paths.log_dir=..., eval.output_dir=...))"), line
        assert not list(small.rglob("*.ckpt"))  # no truncated checkpoint left behind
    finally:
        subprocess.run(["umount", str(small)], check=False)
