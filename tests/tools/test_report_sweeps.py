"""Ablation sweeps: every table's rows are valid configs, and every table's multirun ends in the side-by-side report."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from mvsmamba.evaluation.paper_tables import TABLES
from mvsmamba.tools import report

ROOT = Path(__file__).resolve().parents[2]

ABLATIONS = sorted(p.stem for p in (ROOT / "conf" / "experiment" / "ablation").glob("*.yaml"))
# the shared tiny configuration, with 20 sources per reference for the views table
TINY = ["debug=tiny", "data.train_samples_per_epoch=1", "data.batch_size=1", "+trainer.limit_val_batches=1",
        "+trainer.limit_test_batches=2", "data.generator.n_views=24", "data.generator.n_sources=20",
        "+data.options.n_candidates=20"]


def sweep_rows(name):
    cfg = OmegaConf.load(ROOT / "conf" / "experiment" / "ablation" / f"{name}.yaml")
    return dict(cfg.hydra.sweeper.params)


def test_every_paper_table_has_a_sweep():
    assert set(ABLATIONS) == set(TABLES) == {"components", "aggregation", "scales", "concatenation", "sharing",
                                             "loss", "views"}


@pytest.mark.parametrize("name", ABLATIONS)
def test_every_row_is_a_config_and_every_paper_row_is_swept(name):
    params = sweep_rows(name)
    assert ",".join(params) == TABLES[name]["axis"]
    if len(params) == 1:
        ((axis, options),) = params.items()
        for option in options.split(","):
            assert (ROOT / "conf" / axis / f"{option}.yaml").exists(), option
        assert options.split(",") == list(TABLES[name]["point"])
    else:  # a product of keys: each paper row must be one of its combinations
        values = [str(v).split(",") for v in params.values()]
        for row in TABLES[name]["point"]:
            assert all(v in choices for v, choices in zip(row.split(","), values)), row


def run_sweep(tmp_path, name, *extra):
    swept = set(sweep_rows(name))
    tiny = [o for o in TINY if o.split("=")[0] not in swept]  # the sweep's own keys are the rows
    result = subprocess.run([sys.executable, str(ROOT / "src" / "train.py"), "-m", f"experiment=ablation/{name}", *tiny,
                             f"paths.root_dir={tmp_path}", f"hydra.sweep.dir={tmp_path / 'sweep'}", *extra],
                            cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    return report.main([str(tmp_path / "sweep")])


@pytest.mark.parametrize("name", ABLATIONS)
def test_every_table_runs_end_to_end_into_the_report(tmp_path, name):
    rows = run_sweep(tmp_path, name)
    table = TABLES[name]
    paper_rows = [r["row"] for r in rows if r["row"] in table["point"]]
    assert paper_rows == list(table["point"])  # every paper row ran, reported in the paper's order
    for row in rows:
        assert row["ours_mae"] is not None and row["ours_mae"] > 0
        assert row["ours_time_per_sample_s"] > 0 and row["ours_peak_memory_gb"] > 0
        if row.get("paper_params_m") is not None:
            assert round(row["ours_params_m"], 2) == row["paper_params_m"], row["row"]
    markdown = (tmp_path / "sweep" / "report.md").read_text()
    assert markdown.count("\n| ") == len(rows) + 1
    assert (tmp_path / "sweep" / "report.csv").read_text().startswith("row,ours_params_m")


def test_parallel_local_sweep_with_joblib(tmp_path):
    rows = run_sweep(tmp_path, "sharing", "hydra/launcher=parallel")
    assert [r["row"] for r in rows] == ["dm_sdm_shared", "dm_sdm"]


@pytest.mark.parametrize("launcher,target", [("parallel", "JoblibLauncher"), ("slurm", "SlurmLauncher")])
def test_launcher_configs_compose(compose_config, launcher, target):
    cfg = compose_config("train", ["experiment=ablation/components", f"hydra/launcher={launcher}"])
    assert cfg.hydra.launcher._target_.endswith(target)
    assert cfg.hydra.sweeper.params.aggregation == "dm_sdm,sdm,dm,dm_sdm_nomlp"


def test_report_orders_rows_and_shows_point_cloud_metrics_where_present(tmp_path):
    def run(choice, mae, pointcloud=None):
        record = {"task": "ablation_components", "overrides": [f"aggregation={choice}"],
                  "choices": {"aggregation": choice}, "params": 1_310_652, "metrics": {"test": {"mae": mae}},
                  "efficiency": {"time_per_sample_s": 0.5, "peak_memory_gb": 1.0}}
        if pointcloud:
            record["pointcloud"] = pointcloud
        return record

    for i, r in enumerate([run("dm", 7.0), run("dm_sdm", 5.0, {"overall": 0.3, "acc": 0.31, "comp": 0.29})]):
        (tmp_path / str(i)).mkdir()
        (tmp_path / str(i) / "results.json").write_text(json.dumps(r))
    rows = report.main([str(tmp_path)])
    assert [r["row"] for r in rows] == ["dm_sdm", "dm"]  # the paper's order, not the folders'
    assert rows[0]["ours_overall"] == 0.3 and "ours_overall" not in rows[1]
    assert rows[1]["paper_mae"] == 5.45 and rows[0]["paper_depth_mae"] == 9.59
    assert "| dm | 1.311 |" in (tmp_path / "report.md").read_text()
