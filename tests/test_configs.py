"""Configs: the documented contracts and Hydra's own errors for bad overrides."""
import subprocess
import sys
from pathlib import Path

import hydra
import pytest

from mvsmamba.training.module import MVSMambaModule

ROOT = Path(__file__).resolve().parents[1]


def n_params(module):
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("aggregation,expected", [("dm_sdm", 1_310_652), ("none", 983_228)])
def test_instantiated_model_is_the_lightning_module_with_the_paper_network(compose_config, aggregation, expected):
    cfg = compose_config("train", [f"aggregation={aggregation}"])
    model = hydra.utils.instantiate(cfg.model)
    assert isinstance(model, MVSMambaModule)
    assert n_params(model.net) == expected
    assert model.net.num_hypotheses == (32, 16, 8, 4)
    assert model.net.interval_ratios == (2.0, 1.0, 1.0, 0.5)
    assert model.net.groups == (4, 4, 4, 4)


def test_defaults_are_the_cpu_quickstart(compose_config):
    cfg = compose_config("train")
    assert cfg.trainer.accelerator == "cpu"
    assert cfg.data.generator is not None and cfg.data.dataset._target_ == "mvsmamba.data.dtu.DTUTrainDataset"
    assert cfg.aggregation.dm_scales == [0] and cfg.aggregation.sdm_scales == [1]
    assert cfg.model.optimizer.lr == 1e-3


def test_paper_dtu_recipe(compose_config):
    cfg = compose_config("train", ["experiment=dtu", "data.root=/nowhere"])
    assert cfg.data.batch_size == 4 and cfg.data.n_views == 5
    assert cfg.trainer.max_epochs == 15
    assert list(cfg.model.scheduler.milestone_epochs) == [10, 12, 14]
    assert len(cfg.data.train_scans) and cfg.data.train_scans.endswith("train.txt")


@pytest.mark.parametrize("override,message", [
    ("aggregation=no_such_module", "Could not find 'aggregation/no_such_module'"),
    ("no_such_key=1", "Could not override 'no_such_key'"),
    ("model.net.no_such_key=1", "Could not override 'model.net.no_such_key'"),
])
def test_bad_overrides_fail_before_any_work_with_hydras_message(tmp_path, override, message):
    result = subprocess.run([sys.executable, str(ROOT / "src" / "train.py"), override], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert message in result.stderr
    if override.startswith("aggregation="):  # the valid choices are listed
        assert "Available options in 'aggregation'" in result.stderr and "dm_sdm" in result.stderr
    assert not (tmp_path / "data").exists() and not (tmp_path / "logs").exists()


def test_missing_data_root_is_one_line_before_training(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "src" / "train.py"), "data=dtu", f"data.root={tmp_path}/nope"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines()[-1] == (f"error: data root {tmp_path}/nope does not exist: data.root must "
                                                      "be the DTU training set as MVSNet preprocesses it (Cameras/train/, "
                                                      "Cameras/pair.txt, Rectified/, Depths_raw/), e.g. "
                                                      "data.root=/data/dtu_training")
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("group, base", [("loss", "StageLoss"), ("aggregation", "FeatureAggregation"),
                                         ("data", "Dataset")])
def test_every_option_of_a_group_chooses_its_class_by_target(compose_config, group, base):
    import importlib

    from torch.utils.data import Dataset

    from mvsmamba.models.aggregation import FeatureAggregation
    from mvsmamba.models.losses import StageLoss

    bases = {"StageLoss": StageLoss, "FeatureAggregation": FeatureAggregation, "Dataset": Dataset}
    for path in (ROOT / "conf" / group).glob("*.yaml"):
        cfg = compose_config("train", [f"{group}={path.stem}", "data.root=/x"])
        node = cfg.data.dataset if group == "data" else cfg[group]
        module, name = node._target_.rsplit(".", 1)
        cls = getattr(importlib.import_module(module), name)
        assert issubclass(cls, bases[base]), path.name
        if group == "data":  # what a missing data.root tells the user to give
            assert cls.LAYOUT.startswith(("the ", "low-res", "Tanks", "ETH3D", "your")) and "data.root=" in cls.LAYOUT
        elif group == "aggregation":
            assert isinstance(hydra.utils.instantiate(node)(encoder_channels=(64, 32, 16, 8), decoder_channels=64),
                              FeatureAggregation)
        else:
            assert isinstance(hydra.utils.instantiate(node), StageLoss)


def test_high_resolution_recipe(compose_config):
    cfg = compose_config("train", ["experiment=dtu_highres", "data.root=/nowhere"])
    assert cfg.data.options.raw is True and list(cfg.data.options.raw_crop) == [1024, 1280]
    assert cfg.trainer.max_epochs == 10 and list(cfg.model.scheduler.milestone_epochs) == [6, 8, 9]
    assert cfg.data.train_scans.endswith("train.txt")


@pytest.mark.parametrize("path", sorted((ROOT / "conf" / "data").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_data_option_tests_with_the_views_eval_n_views_asks_for(compose_config, path):
    cfg = compose_config("eval", [f"data={path.stem}", "data.root=/x", "ckpt_path=null", "eval.n_views=3"])
    assert cfg.data.eval_n_views == 3
    # unset, testing uses the data option's own view count
    cfg = compose_config("eval", [f"data={path.stem}", "data.root=/x", "ckpt_path=null"])
    assert cfg.data.eval_n_views in (None, cfg.data.n_views)
