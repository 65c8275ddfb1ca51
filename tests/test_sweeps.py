"""Ablation sweeps: every table's rows are valid configs, and a real multirun produces the side-by-side report."""
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from mvsmamba import report
from mvsmamba.evaluation.paper_tables import TABLES

from conftest import ROOT

ABLATIONS = sorted(p.stem for p in (ROOT / "conf" / "experiment" / "ablation").glob("*.yaml"))


@pytest.mark.parametrize("name", ABLATIONS)
def test_every_row_of_every_table_is_a_config_and_a_paper_row(name):
    cfg = OmegaConf.load(ROOT / "conf" / "experiment" / "ablation" / f"{name}.yaml")
    ((axis, options),) = cfg.hydra.sweeper.params.items()
    assert TABLES[name]["axis"] == axis
    for option in options.split(","):
        assert (ROOT / "conf" / axis / f"{option}.yaml").exists(), option
        assert option in TABLES[name]["point"]


@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=parallel"]], ids=["basic", "joblib"])
def test_a_multirun_sweep_ends_in_the_report(tmp_path, launcher):
    tiny = ["data.generator.image_size=[64,64]", "data.train_scans=[scan1]", "data.val_scans=[scan2]",
            "data.test_scans=[scan2]", "data.n_views=3", "data.options.lights=[3]", "data.train_samples_per_epoch=2",
            "trainer.max_epochs=1", "+trainer.limit_val_batches=2", "+trainer.limit_test_batches=2",
            "data.generator.n_views=12", f"paths.root_dir={tmp_path}", "hydra.sweep.dir=" + str(tmp_path / "sweep")]
    result = subprocess.run([sys.executable, str(ROOT / "src" / "train.py"), "-m", "experiment=ablation/sharing", *tiny, *launcher],
                            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    rows = report.main([str(tmp_path / "sweep")])
    assert sorted(r["row"] for r in rows) == ["dm_sdm", "dm_sdm_shared"]
    by_row = {r["row"]: r for r in rows}
    assert round(by_row["dm_sdm_shared"]["ours_params_m"], 2) == by_row["dm_sdm_shared"]["paper_params_m"] == 1.21
    assert by_row["dm_sdm"]["paper_depth_mae"] == 9.59 and by_row["dm_sdm"]["ours_mae"] > 0
    assert (tmp_path / "sweep" / "report.csv").read_text().startswith("row,ours_params_m")


@pytest.mark.parametrize("launcher,target", [("parallel", "JoblibLauncher"), ("slurm", "SlurmLauncher")])
def test_launcher_configs_compose(compose_config, launcher, target):
    cfg = compose_config("train", ["experiment=ablation/components", f"hydra/launcher={launcher}"])
    assert cfg.hydra.launcher._target_.endswith(target)
    assert cfg.hydra.sweeper.params.aggregation == "dm_sdm,sdm,dm,dm_sdm_nomlp"
