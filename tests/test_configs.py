"""Configs: the documented contracts and Hydra's own errors for bad overrides."""
import subprocess
import sys

import hydra
import pytest

from mvsmamba.lit_module import MVSMambaModule

from conftest import ROOT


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
    assert cfg.data.generator is not None and cfg.data.dataset == "dtu"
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
    assert result.stderr.strip().splitlines()[-1] == f"error: data root {tmp_path}/nope does not exist (set data.root=...)"
    assert "Traceback" not in result.stderr


def test_config_groups_mirror_the_registries(compose_config):
    from mvsmamba.data.registry import DATASETS
    from mvsmamba.losses import LOSSES
    from mvsmamba.models.aggregation import AGGREGATIONS

    conf = ROOT / "conf"
    assert {p.stem for p in (conf / "loss").glob("*.yaml")} == set(LOSSES)
    for path in (conf / "loss").glob("*.yaml"):
        loss = hydra.utils.instantiate(compose_config("train", [f"loss={path.stem}"]).loss)
        assert type(loss) is LOSSES[path.stem]
    registered = tuple(AGGREGATIONS.values())
    for path in (conf / "aggregation").glob("*.yaml"):
        factory = hydra.utils.instantiate(compose_config("train", [f"aggregation={path.stem}"]).aggregation)
        assert isinstance(factory(encoder_channels=(64, 32, 16, 8), decoder_channels=64), registered)
    for path in (conf / "data").glob("*.yaml"):
        assert compose_config("train", [f"data={path.stem}", "data.root=/x"]).data.dataset in DATASETS


def test_high_resolution_recipe(compose_config):
    cfg = compose_config("train", ["experiment=dtu_highres", "data.root=/nowhere"])
    assert cfg.data.options.raw is True and list(cfg.data.options.raw_crop) == [1024, 1280]
    assert cfg.trainer.max_epochs == 10 and list(cfg.model.scheduler.milestone_epochs) == [6, 8, 9]
    assert cfg.data.train_scans.endswith("train.txt")
