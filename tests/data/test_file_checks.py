"""Broken data files are found before the first training step (issue 31): every file the run's splits read is
checked up front (image headers, depth maps read whole, cameras parsed), cached per file; a broken one stops the
run naming it, or with data.skip_bad_samples the train/val samples that read it are left out and counted."""
import json
import logging
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from mvsmamba.data import DTUTrainDataset, MVSDataError, read_image, read_pair_file, read_pfm, write_image, write_pfm
from mvsmamba.data import file_checks
from mvsmamba.data.dtu import dtu_paths
from mvsmamba.data.file_checks import NeededFile, check_file, check_files, problem_of
from mvsmamba.data.io import Camera, read_mask, write_cam_file
from mvsmamba.data.sampling import EpochSampler
from mvsmamba.training.fit import build, train

#: the shared tiny configuration, every sample of its training scan (12, so 6 steps) in each epoch
TINY = ["debug=tiny", "data.train_samples_per_epoch=null", "data.train_options.robust_training=false",
        "+trainer.limit_val_batches=1", "~logger.csv", "~callbacks.lr_monitor"]


@pytest.fixture(scope="module")
def generated(composer, tmp_path_factory):
    """The tiny set, generated once for this module (``data/`` of a root to copy)."""
    root = tmp_path_factory.mktemp("generated")
    datamodule, _, _ = build(composer("train", TINY, root))
    datamodule.prepare_data()
    return root / "data"


@pytest.fixture
def tiny_run(compose_config, generated, tmp_path):
    """tiny_run(*overrides) -> (data module, module, trainer) over a fresh copy of the tiny set."""

    def make(*overrides):
        shutil.copytree(generated, tmp_path / "data")
        datamodule, model, trainer = build(compose_config("train", [*TINY, *overrides]))
        datamodule.prepare_data()  # already there: nothing to generate
        return datamodule, model, trainer

    return make


def nan_in_the_last_training_sample(root):
    """A NaN inside the valid region (mask > 10) of the depth map of the sample epoch 0 trains on last; its path."""
    dataset = DTUTrainDataset(root, ["scan1"], n_views=3, lights=[0])
    _, ref = dataset.sample_key(int(EpochSampler(len(dataset), seed=0).order(0)[-1]))
    paths = dtu_paths(root, "scan1", ref, 0)
    depth = read_pfm(paths["depth"])
    row, col = np.argwhere(read_mask(paths["mask"]))[0]
    depth[row, col] = np.nan
    write_pfm(paths["depth"], depth)
    return paths["depth"]


def test_a_nan_in_a_depth_map_stops_the_run_before_the_first_step(tiny_run):
    datamodule, model, trainer = tiny_run()
    depth = nan_in_the_last_training_sample(datamodule.root)
    with pytest.raises(MVSDataError, match="NaN/inf") as error:
        trainer.fit(model, datamodule=datamodule)
    assert str(error.value).startswith(f"{depth}: depth map holds NaN/inf")
    assert "\n" not in str(error.value) and "data.skip_bad_samples=true" in str(error.value)
    assert trainer.global_step == 0  # today: 5 of the 6 steps trained first


@pytest.mark.parametrize("skip", [False, True])
def test_a_zero_byte_validation_image_stops_the_run_before_the_first_step(tiny_run, tmp_path, skip):
    # the tiny set validates and tests on scan2: with skip_bad_samples its val samples could be left out, its test
    # samples cannot (they make the results)
    datamodule, model, trainer = tiny_run(f"data.skip_bad_samples={str(skip).lower()}")
    image = dtu_paths(datamodule.root, "scan2", 4, 0)["image"]
    image.write_bytes(b"")
    with pytest.raises(MVSDataError) as error:
        trainer.fit(model, datamodule=datamodule)
    assert str(error.value).startswith(f"{image}: empty image file (0 bytes)")
    assert ("test samples are never left out" in str(error.value)) == skip
    assert trainer.global_step == 0  # today: the whole first epoch trained, then validation stopped it
    assert not list(tmp_path.rglob("*.ckpt"))


def test_skip_bad_samples_leaves_them_out_and_counts_them_before_the_first_step(tiny_run, compose_config, caplog):
    overrides = ["data.skip_bad_samples=true", "data.test_scans=null", "test=false", "+trainer.limit_train_batches=1"]
    datamodule, _, _ = tiny_run(*overrides)
    depth = nan_in_the_last_training_sample(datamodule.root)
    image = dtu_paths(datamodule.root, "scan2", 4, 0)["image"]
    image.write_bytes(b"")
    # val samples reading view 4: as reference or as one of its 2 sources (n_views 3, no robust draws at val)
    reading = sum(4 in (ref, *(s for s, _ in sources[:2]))
                  for ref, sources in read_pair_file(datamodule.root / "Cameras" / "pair.txt"))
    with caplog.at_level(logging.WARNING, logger="mvsmamba.data.datamodule"):
        datamodule.setup("fit")  # nothing has trained yet
    assert datamodule.file_check["left_out"] == {"train": 1, "val": reading}
    assert len(datamodule.datasets["train"]) == 11 and len(datamodule.datasets["val"]) == 12 - reading
    warnings = [r.getMessage() for r in caplog.records if "left out" in r.getMessage()]
    assert warnings == [f"left out 1 of 12 train samples, which read broken files (data.skip_bad_samples): {depth}: "
                        f"depth map holds NaN/inf" + warnings[0].split("NaN/inf", 1)[1],
                        f"left out {reading} of 12 val samples, which read broken files (data.skip_bad_samples): "
                        f"{image}: empty image file (0 bytes)"]

    cfg = compose_config("train", [*TINY, *overrides])
    train(cfg)  # builds afresh (the check a cache hit), trains 1 step
    results = json.loads((Path(cfg.paths.output_dir) / "results.json").read_text())
    assert results["run"]["steps"] == 1
    assert results["bad_samples"] == 1  # the training sample left out; nothing broke while training
    assert results["data_check"]["left_out"] == {"train": 1, "val": reading}
    assert results["data_check"]["broken_files"] == 2


# --------------------------------------------------------------------------------------------- the cache

@pytest.fixture
def tiny_files(tiny_run):
    """The tiny set's training scan and the files its samples read."""
    datamodule, _, _ = tiny_run()
    dataset = DTUTrainDataset(datamodule.root, ["scan1"], n_views=3, lights=[0])
    needed = {need for i in range(len(dataset)) for need in dataset.sample_files(i)}
    return datamodule.root, needed


def counting_reads(monkeypatch):
    """Every file the checks open, by kind."""
    reads = []
    for kind, check in list(file_checks.CHECKS.items()):
        monkeypatch.setitem(file_checks.CHECKS, kind, lambda path, size, check=check: reads.append(path) or
                            check(path, size))
    return reads


def test_a_second_check_of_an_unchanged_folder_reads_no_file(tiny_files, monkeypatch):
    root, needed = tiny_files
    reads = counting_reads(monkeypatch)
    first = check_files(root, needed)
    assert sorted(reads) == sorted({need.path for need in needed})  # each file once
    assert len({n.kind for n in needed}) == 4 and all(v.problem is None for v in first.values())
    reads.clear()
    assert check_files(root, needed) == first and reads == []


def test_a_changed_file_is_checked_again(tiny_files, monkeypatch):
    root, needed = tiny_files
    check_files(root, needed)
    reads = counting_reads(monkeypatch)
    image = dtu_paths(root, "scan1", 3, 0)["image"]
    stat = image.stat()
    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))  # touched: same bytes, newer
    assert check_files(root, needed)[image].problem is None and reads == [image]
    image.write_bytes(image.read_bytes()[:-20])  # cut short
    reads.clear()
    verdicts = check_files(root, needed)
    assert reads == [image] and verdicts[image].problem.startswith(f"{image}: PNG truncated")
    assert sum(v.problem is not None for v in verdicts.values()) == 1


def test_a_large_check_without_a_terminal_logs_its_progress(tiny_files, monkeypatch, caplog):
    root, needed = tiny_files
    monkeypatch.setattr(file_checks, "PROGRESS_FROM", 10)  # the tiny set is "large"
    with caplog.at_level(logging.INFO, logger="mvsmamba.data.file_checks"):
        check_files(root, needed)  # under pytest stdout is no terminal
    total = len({n.path for n in needed})
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("checked ")]
    assert len(lines) == 11 and lines[-2].startswith(f"checked {total}/{total} data files")
    assert lines[0].startswith(f"checked {-(-total // 10)}/{total} data files")  # a line at every tenth
    assert lines[-1].startswith(f"checked {total} data files in ")


def test_a_read_only_data_folder_keeps_its_checks_in_the_user_cache(tiny_files, monkeypatch, tmp_path):
    root, needed = tiny_files
    monkeypatch.setattr(file_checks.os, "access", lambda path, mode: False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    check_files(root, needed)
    assert not (root / file_checks.CACHE_NAME).exists()
    kept = list((tmp_path / "cache" / "mvsmamba" / "file_checks").glob("*.json"))
    assert len(kept) == 1 and len(json.loads(kept[0].read_text())["files"]) == len({n.path for n in needed})


# ------------------------------------------------------------------------------------------ single files

@pytest.mark.parametrize("suffix, shape, dtype", [(".png", (37, 53, 3), np.uint8), (".png", (16, 24), np.uint8),
                                                  (".png", (20, 12, 3), np.uint16), (".jpg", (40, 72, 3), np.uint8)])
def test_image_headers_give_the_decoded_size_and_catch_every_truncation(tmp_path, suffix, shape, dtype):
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype)
    path = tmp_path / f"view{suffix}"
    assert cv2.imwrite(str(path), pixels)
    verdict = check_file(path, "image")
    assert verdict.problem is None and verdict.shape == read_image(path).shape[:2] == shape[:2]
    data = path.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    # the file cut short: 0 bytes, anywhere in the headers, anywhere in the data, up to one byte missing
    for length in sorted({*range(64), *np.linspace(64, len(data) - 1, 40).astype(int), *range(len(data) - 16, len(data))}):
        cut.write_bytes(data[:length])
        problem = check_file(cut, "image").problem
        assert problem is not None and problem.startswith(f"{cut}: "), length


def test_an_image_in_another_format_is_decoded(tmp_path):
    path = tmp_path / "view.bmp"
    write_image(path, np.full((24, 40, 3), 0.5))
    assert check_file(path, "image").shape == (24, 40)
    path.write_bytes(b"BM" + b"\0" * 10)
    assert check_file(path, "image").problem == f"{path}: cannot decode image"


def test_depth_maps_are_read_whole_and_must_be_finite(tmp_path):
    path = tmp_path / "depth.pfm"
    depth = np.full((30, 20), 500.0, dtype=np.float32)
    write_pfm(path, depth)
    assert check_file(path, "depth") == (( 30, 20), None)
    depth[29, 19] = np.inf  # the last value written
    write_pfm(path, depth)
    assert check_file(path, "depth").problem == f"{path}: depth map holds NaN/inf (first at row 29, column 19)"
    path.write_bytes(path.read_bytes()[:-4])
    assert "PFM truncated" in check_file(path, "depth").problem


def test_cameras_parse_and_sizes_match_the_reader(tmp_path):
    path = tmp_path / "00000000_cam.txt"
    write_cam_file(path, Camera(np.eye(4), np.diag([100.0, 100.0, 1.0]), 425.0, 2.5))
    assert check_file(path, "camera") == (None, None)
    path.write_text(path.read_text().replace("intrinsic", "intrinsics"))
    assert check_file(path, "camera").problem.startswith(f"{path}: no 'intrinsic' line")
    assert check_file(tmp_path / "gone_cam.txt", "camera").problem == f"{tmp_path / 'gone_cam.txt'}: camera file not found"
    image = tmp_path / "view.png"
    write_image(image, np.zeros((64, 128, 3)))
    assert problem_of(NeededFile(image, "image", (64, 128)), check_file(image, "image")) is None
    assert problem_of(NeededFile(image, "image", (64, 64)), check_file(image, "image")) == (
        f"{image}: image size 128x64 (WxH) differs from the data set's 64x64")


def test_robust_training_checks_every_source_a_sample_may_draw(tiny_files):
    root, _ = tiny_files
    dataset = DTUTrainDataset(root, ["scan1"], n_views=3, lights=[0], robust_training=True, n_candidates=4)
    ref, sources = dataset.pairs[0]
    images = [n.path for n in dataset.sample_files(0) if n.kind == "image"]
    best = [s for s, _ in sorted(sources, key=lambda p: -p[1])][:4]
    assert images == [dtu_paths(root, "scan1", v, 0)["image"] for v in (ref, *best)]
