"""Training samples whose files break while the run reads them (here: with the check before the first step off,
data.check_files=false; tests/data/test_file_checks.py has the check): an error naming the file by default; with
data.skip_bad_samples they are left out of their batch, counted and reported at the end of every epoch."""
import logging

import numpy as np
import pytest

from mvsmamba.data import MVSDataError, read_pfm, write_pfm
from mvsmamba.data.dtu import dtu_paths
from mvsmamba.training.fit import build

#: the shared tiny configuration, every sample of its training scan in each of 2 epochs
TINY = ["debug=tiny", "data.check_files=false", "data.train_samples_per_epoch=null", "data.train_options.robust_training=false",
        "trainer.max_epochs=2", "trainer.limit_val_batches=1", "~logger.csv", "~callbacks.lr_monitor"]


def broken_data(compose_config, *overrides):
    """Generate the tiny set, then give view 0 a NaN depth map, truncate view 7's image and empty view 9's."""
    datamodule, model, trainer = build(compose_config("train", [*TINY, *overrides]))
    datamodule.prepare_data()
    paths = dtu_paths(datamodule.root, "scan1", 0, 0)
    depth = read_pfm(paths["depth"])
    depth[5, 7] = np.nan
    write_pfm(paths["depth"], depth)
    image = dtu_paths(datamodule.root, "scan1", 7, 0)["image"]
    image.write_bytes(image.read_bytes()[:100])
    dtu_paths(datamodule.root, "scan1", 9, 0)["image"].write_bytes(b"")
    return datamodule, model, trainer, paths["depth"], image


def test_a_broken_sample_stops_training_naming_the_file(compose_config):
    datamodule, model, trainer, depth_path, image_path = broken_data(compose_config)
    datamodule.setup("fit")
    dataset = datamodule.datasets["train"]
    errors = []
    for index in range(len(dataset)):
        try:
            dataset[index]
        except MVSDataError as error:
            errors.append(str(error))
    assert any(str(depth_path) in e and "NaN/inf (first at row 5, column 7)" in e for e in errors)
    assert any(str(image_path) in e for e in errors)
    empty = dtu_paths(datamodule.root, "scan1", 9, 0)["image"]
    assert any(e == f"{empty}: empty image file (0 bytes)" for e in errors)
    with pytest.raises(MVSDataError):
        trainer.fit(model, datamodule=datamodule)


def test_skip_bad_samples_leaves_them_out_counts_and_reports_each_epoch(compose_config, caplog):
    datamodule, model, trainer, depth_path, image_path = broken_data(compose_config, "data.skip_bad_samples=true")
    datamodule.setup("fit")
    inner = datamodule.datasets["train"].dataset
    expected = 0
    for index in range(len(inner)):
        try:
            inner[index]
        except MVSDataError:
            expected += 1
    assert 2 <= expected < len(inner)  # view 0 as reference, view 7 wherever it is used
    with caplog.at_level(logging.WARNING, logger="mvsmamba.training.module"):
        trainer.fit(model, datamodule=datamodule)
    assert model.bad_samples == 2 * expected
    reports = [r.getMessage() for r in caplog.records if "broken files" in r.getMessage()]
    assert len(reports) == 2 and f"left out {expected} training sample(s)" in reports[0]
    assert str(image_path) in " ".join(reports) or str(depth_path) in " ".join(reports)
    assert trainer.callback_metrics["train/bad_samples"] == expected
    assert trainer.global_step > 0  # the good samples trained


def test_a_batch_of_only_broken_samples_is_skipped(compose_config):
    from mvsmamba.data.datamodule import collate_skipping

    batch = collate_skipping([{"bad_samples": ["sample 3: x.pfm: NaN"]}, {"bad_samples": ["sample 4: y.png"]}])
    assert batch == {"bad_samples": ["sample 3: x.pfm: NaN", "sample 4: y.png"]}
    datamodule, model, trainer = build(compose_config("train", TINY))
    assert model.training_step(batch, 0) is None
    assert model.bad_samples == 2
