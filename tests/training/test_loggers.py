"""logger=wandb / tensorboard / many: offline without credentials, image panels, point clouds, and a wandb failure
mid-run that costs one warning and nothing else. No network: wandb always offline here."""
import logging

import numpy as np
import pytest

from mvsmamba.training import loggers
from mvsmamba.training.fit import build

# aggregation=none: the loggers do not care which network they log, and it is the fastest
TINY = ["debug=tiny", "aggregation=none", "data.train_samples_per_epoch=2", "data.batch_size=1",
        "trainer.limit_val_batches=2", "data.generator.n_views=4", "data.generator.n_sources=3",
        "~callbacks.efficiency", "~callbacks.model_checkpoint", "callbacks.image_panels.n_samples=2",
        "trainer.log_every_n_steps=1"]


@pytest.fixture
def needs_tensorboard():
    """TensorBoard is an optional dependency (the tensorboard extra, part of dev)."""
    pytest.importorskip("tensorboard")


@pytest.fixture
def offline_wandb(tmp_path, monkeypatch):
    """wandb with no credentials and every file under tmp_path; the run finished afterwards."""
    import wandb

    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc key
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    for name in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(name, str(tmp_path / "wandb_home"))
    monkeypatch.setattr(loggers, "wandb_server_reachable", lambda timeout_s=0: False)
    yield
    wandb.finish()


def fit(compose_config, *extra):
    datamodule, model, trainer = build(compose_config("train", [*TINY, *extra]))
    trainer.fit(model, datamodule=datamodule)
    return trainer


def wandb_files(tmp_path, pattern):
    return sorted((tmp_path / "out" / "wandb").glob(f"offline-run-*/files/{pattern}"))


def test_without_credentials_or_server_wandb_runs_offline(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    assert loggers.wandb_mode() == "offline"
    monkeypatch.setenv("WANDB_API_KEY", "x" * 40)
    monkeypatch.setenv("WANDB_BASE_URL", "http://127.0.0.1:9")  # nothing listens: refused at once
    assert loggers.wandb_mode() == "offline"
    monkeypatch.setenv("WANDB_MODE", "disabled")
    assert loggers.wandb_mode() == "disabled" and loggers.wandb_mode("online") == "online"


def test_each_sequential_multirun_job_gets_its_own_wandb_run(offline_wandb, tmp_path):
    first = loggers.wandb_logger(save_dir=str(tmp_path / "0"), mode="offline")
    first_id = first.experiment.id
    second = loggers.wandb_logger(save_dir=str(tmp_path / "1"), mode="offline")  # the next job, same process
    assert second.experiment.id != first_id
    assert len(list(tmp_path.glob("*/wandb/offline-run-*"))) == 2


@pytest.mark.parametrize("choice,kinds", [("wandb", ["WandbLogger"]), ("tensorboard", ["TensorBoardLogger"]),
                                          ("many", ["CSVLogger", "TensorBoardLogger", "WandbLogger"])])
def test_logger_configs_compose(compose_config, offline_wandb, choice, kinds):
    if "TensorBoardLogger" in kinds:
        pytest.importorskip("tensorboard")
    _, _, trainer = build(compose_config("train", [f"logger={choice}", "aggregation=dm"]))
    assert [type(loggers.unwrap(lg)).__name__ for lg in trainer.loggers] == kinds
    wandb_logger = next((lg for lg in trainer.loggers if "Wandb" in type(loggers.unwrap(lg)).__name__), None)
    if wandb_logger is not None:  # a multirun is one group, its jobs named by their overrides
        init = loggers.unwrap(wandb_logger)._wandb_init
        assert init["group"] == "train" and "aggregation=dm" in init["name"] and init["mode"] == "offline"


def test_tiny_fit_logs_metrics_panels_and_point_clouds_to_every_logger(compose_config, offline_wandb, needs_tensorboard,
                                                                      tmp_path, caplog):
    trainer = fit(compose_config, "logger=many")
    csv = (tmp_path / "out" / "csv" / "version_0" / "metrics.csv").read_text()
    assert "val/mae" in csv and "lr-Adam" in csv
    assert list((tmp_path / "out" / "tensorboard").rglob("events.out.tfevents.*"))
    assert len(wandb_files(tmp_path, "media/images/val/panels_*.png")) >= 2
    cloud = np.random.default_rng(0).uniform(0, 1, (300, 6)) * [1, 1, 1, 255, 255, 255]
    assert loggers.log_point_cloud(trainer.loggers, cloud, "pointcloud/scan2", max_points=100) == 2
    assert wandb_files(tmp_path, "media/object3D/pointcloud/scan2_*")
    assert not [r for r in caplog.records if r.name == "mvsmamba.training.loggers" and r.levelno >= logging.WARNING]


def fake_validation_step(with_gt, b=2, h=64, w=64):
    import torch

    outputs = {"depth": torch.rand(b, h, w) * 100 + 500, "confidence": torch.rand(b, h, w)}
    if with_gt:
        outputs.update(depth_gt=torch.rand(b, h, w) * 100 + 500, mask=torch.ones(b, h, w))
    return outputs, {"imgs": torch.rand(b, 3, 3, h, w), "scan": ["scan2"] * b, "ref_view": torch.arange(b)}


def run_panel_hooks(trainer, with_gt):
    panels = next(c for c in trainer.callbacks if type(c).__name__ == "ImagePanelCallback")
    outputs, batch = fake_validation_step(with_gt)
    panels.on_validation_epoch_start(trainer, None)
    panels.on_validation_batch_end(trainer, None, outputs, batch, 0)
    collected = len(panels.samples)
    panels.on_validation_epoch_end(trainer, None)
    return collected


def test_csv_only_makes_the_panels_a_no_op(compose_config):
    _, _, trainer = build(compose_config("train", TINY))
    assert not loggers.image_loggers(trainer.loggers)
    assert run_panel_hooks(trainer, with_gt=True) == 0  # nothing copied, nothing drawn
    assert loggers.log_point_cloud(trainer.loggers, np.zeros((5, 3)), "cloud") == 0


@pytest.mark.parametrize("with_gt", [True, False], ids=["with_gt", "without_gt"])
def test_panels_reach_tensorboard_with_or_without_ground_truth(compose_config, needs_tensorboard, tmp_path, with_gt):
    _, _, trainer = build(compose_config("train", [*TINY, "logger=tensorboard"]))
    assert run_panel_hooks(trainer, with_gt) == 2
    trainer.loggers[0].experiment.flush()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(next((tmp_path / "out" / "tensorboard").rglob("events.out.tfevents.*")).parent))
    events.Reload()
    assert sorted(events.Tags()["images"]) == ["val/panels/0", "val/panels/1"]
    widths = {events.Images(tag)[0].width for tag in events.Tags()["images"]}
    assert len(widths) == 1 and widths.pop() > (4 if with_gt else 2) * 64


def test_a_failing_wandb_is_one_warning_and_the_run_continues(compose_config, offline_wandb, needs_tensorboard,
                                                             tmp_path, monkeypatch, caplog):
    from wandb.sdk.wandb_run import Run

    calls = {"n": 0}

    def full_disk(self, *args, **kwargs):
        calls["n"] += 1
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Run, "log", full_disk)
    with caplog.at_level(logging.WARNING, logger="mvsmamba.training.loggers"):
        trainer = fit(compose_config, "logger=many")
    warnings = [r for r in caplog.records if r.name == "mvsmamba.training.loggers"]
    assert len(warnings) == 1 and "WandbLogger" in warnings[0].getMessage()
    assert "No space left on device" in warnings[0].getMessage()
    assert calls["n"] == 1  # switched off after the first failure
    assert trainer.current_epoch == 1  # the failure came at the first step: training and validation went on
    csv = (tmp_path / "out" / "csv" / "version_0" / "metrics.csv").read_text()
    assert csv.count("val/mae") == 1 and len([line for line in csv.splitlines() if line.split(",")[0]]) > 2
    guarded = next(lg for lg in trainer.loggers if isinstance(lg, loggers.GuardedLogger)
                   and "Wandb" in type(lg.logger).__name__)
    assert isinstance(guarded.failure, OSError)
    assert loggers.log_point_cloud([guarded], np.zeros((5, 3)), "cloud") == 0  # a failed logger is skipped
