"""Ablation sweeps: every table's rows are valid configs, every table's multirun ends in the side-by-side report, a
failed job is a failed row (the sweep goes on), and the report pools seeds and sweeps into mean ± std."""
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
# the shared tiny configuration, with 24 views so that the views table can test at 21
TINY = ["debug=tiny", "data.train_samples_per_epoch=1", "data.batch_size=1", "trainer.limit_val_batches=1",
        "trainer.limit_test_batches=2", "data.generator.n_views=24", "+data.options.n_candidates=20"]


def sweep_rows(name):
    cfg = OmegaConf.load(ROOT / "conf" / "experiment" / "ablation" / f"{name}.yaml")
    return dict(cfg.hydra.sweeper.params)


def test_every_paper_table_has_a_sweep():
    assert set(ABLATIONS) == set(TABLES) == {"components", "aggregation", "scales", "concatenation", "sharing",
                                             "loss", "views"}


@pytest.mark.parametrize("name", ABLATIONS)
def test_every_row_is_a_config_and_every_paper_row_is_swept(name):
    params, table = sweep_rows(name), TABLES[name]
    if name == "views":  # trained per training-view count, each model tested at every count of test_views
        cfg = OmegaConf.load(ROOT / "conf" / "experiment" / "ablation" / "views.yaml")
        trained, tested = str(params["data.n_views"]).split(","), [str(v) for v in cfg.test_views]
        assert table.axis == "data.n_views,test_views"
        assert all(t in trained and v in tested for t, v in (row.split(",") for row in table.rows()))
        return
    ((axis, options),) = params.items()
    assert axis == table.axis
    for option in options.split(","):
        assert (ROOT / "conf" / axis / f"{option}.yaml").exists(), option
    assert options.split(",") == table.rows()


def run_sweep(tmp_path, name, *extra, expect=0):
    swept = set(sweep_rows(name))
    tiny = [o for o in TINY if o.split("=")[0] not in swept]  # the sweep's own keys are the rows
    result = subprocess.run([sys.executable, str(ROOT / "src" / "train.py"), "-m", f"experiment=ablation/{name}", *tiny,
                             f"paths.root_dir={tmp_path}", f"hydra.sweep.dir={tmp_path / 'sweep'}", *extra],
                            cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert result.returncode == expect, result.stderr[-3000:]
    return result


@pytest.mark.parametrize("name", ABLATIONS)
def test_every_table_runs_end_to_end_into_the_report(tmp_path, name):
    run_sweep(tmp_path, name)
    result = report.report([tmp_path / "sweep"])
    table = TABLES[name]
    rows = result["rows"]
    paper_rows = [r.key for r in rows if r.key in table.labels]
    assert paper_rows == table.rows()  # every paper row ran, reported in the paper's order, with its label
    assert [r.label for r in rows][:len(paper_rows)] == list(table.labels.values())
    for row in rows:
        assert not row.failed and row.mean("mae") > 0
        assert row.mean("time_per_sample_s") > 0 and row.mean("peak_memory_gb") > 0
        paper_params = (table.main.get(row.key) or {}).get("params_m")
        if paper_params is not None:
            assert round(row.mean("params_m"), 2) == paper_params, row.key
    markdown = (tmp_path / "sweep" / "report.md").read_text()
    assert table.caption in markdown and "data=tiny" in markdown and "trained at 64x64" in markdown
    assert "not the paper's" in markdown  # synthetic depth metrics beside DTU's: the caveat is printed
    for label in table.labels.values():
        assert f"| {label} |" in markdown
    latex = (tmp_path / "sweep" / "report.tex").read_text()
    assert r"\toprule" in latex and r"\midrule" in latex and r"\bottomrule" in latex
    assert (tmp_path / "sweep" / "report.csv").read_text().startswith("row,label,runs,failed")


def test_the_views_table_trains_each_count_once_and_tests_it_at_21_and_11(tmp_path):
    run_sweep(tmp_path, "views")
    jobs = sorted((tmp_path / "sweep").glob("[0-9]*/results.json"))
    assert len(jobs) == 3  # 7, 9, 11 training views
    metrics = [json.loads(p.read_text())["metrics"] for p in jobs]
    assert all({"test@21", "test@11"} <= set(m) and "test" not in m for m in metrics)
    rows = report.report([tmp_path / "sweep"])["rows"]
    assert [r.key for r in rows][:4] == ["7,21", "9,21", "11,21", "11,11"]
    assert "Tanks-and-Temples F-score" in (tmp_path / "sweep" / "report.md").read_text()


def test_a_failing_job_is_a_failed_row_and_the_sweep_finishes_the_others(tmp_path):
    # the sharing table crossed with a bad value: the two jobs given it fail at once, the other two still train
    result = run_sweep(tmp_path, "sharing", "data.eval_batch_size=2,0", expect=1)
    assert "2 of 4 jobs failed" in result.stderr, result.stderr[-2000:]
    assert "data.eval_batch_size must be an integer >= 1, got 0" in result.stderr
    records = [json.loads(p.read_text()) for p in sorted((tmp_path / "sweep").glob("[0-9]*/results.json"))]
    failed = [r for r in records if r.get("failed")]
    assert failed and all(r["error"] for r in failed) and len(failed) < len(records)
    result = report.report([tmp_path / "sweep"])
    assert all(r.runs == 2 and len(r.failed) == 1 and r.mean("mae") > 0 for r in result["rows"])
    assert "shared (1 of 2 failed)" in result["markdown"] and "Failed runs:" in result["markdown"]


def test_an_ablation_without_multirun_is_refused(entry_point, tmp_path):
    done = entry_point("train", "experiment=ablation/components", *TINY, f"paths.root_dir={tmp_path}", cwd=tmp_path)
    assert done.returncode == 1
    assert "experiment=ablation/components is a sweep" in done.stderr and "-m" in done.stderr
    assert not (tmp_path / "logs").exists() or not list((tmp_path / "logs").rglob("results.json"))


def test_parallel_local_sweep_with_joblib_gives_every_job_the_same_threads(tmp_path):
    run_sweep(tmp_path, "sharing", "hydra/launcher=parallel", "hydra.launcher.n_jobs=2")
    records = [json.loads(p.read_text()) for p in sorted((tmp_path / "sweep").glob("[0-9]*/results.json"))]
    assert [r["choices"]["aggregation"] for r in records] == ["dm_sdm_shared", "dm_sdm"]
    import os

    expected = max(1, len(os.sched_getaffinity(0)) // 2) if not os.environ.get("OMP_NUM_THREADS") else None
    threads = {r["cpu_threads"] for r in records}
    assert len(threads) == 1 and (expected is None or threads == {expected})


@pytest.mark.parametrize("launcher,target", [("parallel", "JoblibLauncher"), ("slurm", "SlurmLauncher")])
def test_launcher_configs_compose(compose_config, launcher, target):
    cfg = compose_config("train", ["experiment=ablation/components", f"hydra/launcher={launcher}"])
    assert cfg.hydra.launcher._target_.endswith(target)
    assert cfg.hydra.sweeper.params.aggregation == "dm_sdm,sdm,dm,dm_sdm_nomlp"


def fake_run(folder, choice, mae, seed=0, pointcloud=None, failed=False, overrides=()):
    """A results.json as older runs wrote it: no run_info.json beside it."""
    record = {"task": "ablation_components", "overrides": [f"aggregation={choice}", f"seed={seed}", *overrides],
              "choices": {"aggregation": choice, "data": "synthetic"}, "seed": seed}
    if failed:
        record.update(failed=True, error="MVSDataError: a broken file")
    else:
        record.update(params=1_310_652, metrics={"test": {"mae": mae, "rmse": 2 * mae}},
                      efficiency={"time_per_sample_s": 0.5, "peak_memory_gb": 1.0},
                      input={"n_views": 5, "height": 128, "width": 192}, cpu_threads=2,
                      run={"epochs": 3, "eval_n_views": 5, "git_commit": "abc"})
    if pointcloud:
        record["pointcloud"] = pointcloud
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(record))


def test_report_pools_seeds_and_sweeps_orders_rows_and_labels_them_as_the_paper(tmp_path):
    fake_run(tmp_path / "a" / "0", "dm", 7.0, seed=0)
    fake_run(tmp_path / "a" / "1", "dm_sdm", 5.0, seed=0, pointcloud={"overall": 0.3, "acc": 0.31, "comp": 0.29})
    fake_run(tmp_path / "b" / "0", "dm", 9.0, seed=1)  # a second sweep: another seed of the same rows
    fake_run(tmp_path / "b" / "1", "dm_sdm", 5.0, seed=1, failed=True)
    (tmp_path / "b" / "2" / ".hydra").mkdir(parents=True)  # a job that died before writing anything
    (tmp_path / "b" / "2" / ".hydra" / "overrides.yaml").write_text("- aggregation=sdm\n- seed=1\n")
    records = report.main([str(tmp_path / "a"), str(tmp_path / "b")])
    by_row = {r["row"]: r for r in records}
    assert [r["row"] for r in records] == ["dm_sdm", "sdm", "dm"]  # the paper's order, not the folders'
    assert by_row["dm"]["label"] == "w/o SDM" and by_row["dm_sdm"]["label"] == "full"
    assert by_row["dm"]["ours_mae"] == 8.0 and by_row["dm"]["ours_mae_std"] == pytest.approx(2 ** 0.5)
    assert by_row["dm"]["paper_mae"] == 10.63 and by_row["dm"]["paper_main_mae"] == 5.45  # each MAE named
    assert by_row["dm_sdm"]["failed"] == 1 and by_row["sdm"]["failed"] == 1 and "ours_mae" not in by_row["sdm"]
    markdown = (tmp_path / "a" / "report.md").read_text()
    assert "| w/o SDM | 1.31 ± 0 (1.15) | 8 ± 1.4 (10.6) |" in markdown
    assert "| w/o DM | failed (1.15) | failed (11.3) |" in markdown and "full (1 of 2 failed)" in markdown
    assert "Overall (mm) ↓" in markdown and "0.3 (0.287)" in markdown  # clouds were evaluated for that row
    assert "seeds 0,1" in markdown and "MAE (mm) ↓" in markdown and "Prec. 1mm (%) ↑" in markdown
    assert "no results.json" in markdown  # the dead job is listed with why


def test_report_of_one_table_takes_its_rows_from_the_sweeps_of_others(tmp_path):
    fake_run(tmp_path / "components" / "0", "dm_sdm", 5.0)  # the full model: a row of both tables
    fake_run(tmp_path / "components" / "1", "sdm", 7.0)     # only a components row
    fake_run(tmp_path / "aggregation" / "0", "fmt", 9.0)
    record = json.loads((tmp_path / "aggregation" / "0" / "results.json").read_text())
    (tmp_path / "aggregation" / "0" / "results.json").write_text(json.dumps({**record, "task": "ablation_aggregation"}))
    with pytest.raises(SystemExit):  # two tables' sweeps, no table named
        report.main([str(tmp_path / "components"), str(tmp_path / "aggregation")])
    records = report.main([str(tmp_path / "components"), str(tmp_path / "aggregation"), "--table", "aggregation",
                           "--output", str(tmp_path)])
    assert [(r["row"], r["label"], r["ours_mae"]) for r in records] == [("fmt", "w/ FMT", 9.0),
                                                                         ("dm_sdm", "MVSMamba", 5.0)]
    assert "Tab. 4" in (tmp_path / "report.md").read_text()
    report.main([str(tmp_path / "aggregation"), "--output", str(tmp_path / "new" / "reports")])  # made if missing
    assert {p.name for p in (tmp_path / "new" / "reports").iterdir()} == {"report.md", "report.tex", "report.csv"}


def test_report_of_a_folder_without_runs_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        report.main([str(tmp_path)])
    assert stop.value.code == 1 and "no results.json under" in capsys.readouterr().err


def test_report_help_names_the_command():
    done = subprocess.run([sys.executable, "-m", "mvsmamba.tools.report", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("usage: mvsmamba-report")
    assert "(default: test)" in done.stdout


def trained_run(compose_config, folder, overrides, mae):
    """A job folder with run_info.json and results.json written by the training's own writers for the config
    ``overrides`` compose to (what ``python src/train.py -m <overrides>`` leaves in a job), measuring ``mae``."""
    from omegaconf import open_dict

    from mvsmamba.runs.record import run_record
    from mvsmamba.runs.results import write_results

    cfg = compose_config("train", overrides)
    with open_dict(cfg):
        cfg.paths.output_dir = str(folder)
    folder.mkdir(parents=True)
    (folder / "run_info.json").write_text(json.dumps(run_record(cfg), indent=2, default=str))
    write_results(cfg, {"test": {"mae": mae, "rmse": 2 * mae}}, 1_310_652, {"time_per_sample_s": 0.1},
                  input={"n_views": 3, "height": 64, "width": 64}, run={"epochs": 1, "git_commit": "abc"})


def test_runs_that_differ_in_a_learning_rate_are_two_rows_labelled_by_it(compose_config, tmp_path):
    # the sweep: -m debug=tiny model.optimizer.lr=1e-3,5e-4, both at seed 0 (and Hydra's non-experiment keys)
    for job, (lr, mae) in enumerate([("0.001", 155.0), ("0.0005", 156.0)]):
        trained_run(compose_config, tmp_path / "sweep" / str(job),
                    ["debug=tiny", f"model.optimizer.lr={lr}", "cpu_threads=1", f"paths.root_dir={tmp_path}"], mae)
    records = report.main([str(tmp_path / "sweep")])
    assert [(r["label"], r["runs"], r["ours_mae"], r["ours_mae_std"]) for r in records] == [
        ("dm_sdm, lr=0.001", 1, 155.0, None), ("dm_sdm, lr=0.0005", 1, 156.0, None)]
    markdown = (tmp_path / "sweep" / "report.md").read_text()
    assert "| dm_sdm, lr=0.001 | 1.31 | 155 | 310 |" in markdown and "| dm_sdm, lr=0.0005 | 1.31 | 156 | 312 |" in markdown


def test_a_table_row_pools_its_seeds_over_sweeps_and_not_its_other_settings(compose_config, tmp_path):
    # README's `report <sweep1> <sweep2>`: seeds 0,1 in one sweep, seed 2 in another run with other threads and
    # launcher (not the experiment); and the same variant once more at another learning rate
    table = ["experiment=ablation/components", "debug=tiny"]
    for job, (seed, mae) in enumerate([(0, 10.0), (1, 12.0)]):
        for variant, offset in (("dm", 0.0), ("dm_sdm", -5.0)):
            trained_run(compose_config, tmp_path / "seeds01" / f"{variant}{job}",
                        [*table, f"aggregation={variant}", f"seed={seed}"], mae + offset)
    trained_run(compose_config, tmp_path / "seed2" / "0",
                [*table, "aggregation=dm", "seed=2", "cpu_threads=1", "hydra/launcher=parallel"], 17.0)
    trained_run(compose_config, tmp_path / "lr" / "0", [*table, "aggregation=dm", "model.optimizer.lr=5e-4"], 30.0)
    folders = [str(tmp_path / name) for name in ("seeds01", "seed2", "lr")]
    for extra in ([], ["--table", "components"]):
        records = report.main([*folders, *extra, "--output", str(tmp_path)])
        assert [(r["row"], r["label"], r["runs"]) for r in records] == [
            ("dm_sdm", "full", 2), ("dm", "w/o SDM, lr=0.001", 3), ("dm", "w/o SDM, lr=0.0005", 1)]
        pooled, other = records[1], records[2]
        assert pooled["ours_mae"] == 13.0 and pooled["ours_mae_std"] == pytest.approx(13 ** 0.5)  # 10, 12, 17
        assert other["ours_mae"] == 30.0 and other["ours_mae_std"] is None
        assert pooled["paper_mae"] == other["paper_mae"] == 10.63  # both are the paper's w/o SDM row
    assert "seeds 0,1,2" in (tmp_path / "report.md").read_text()


def test_optuna_trials_are_one_row_each_labelled_by_their_sampled_values(compose_config, tmp_path):
    trials = [("0.00123456", "0.0", "100"), ("0.00123999", "0.0", "500"), ("0.0042", "0.0001", "100")]
    for trial, (lr, decay, warmup) in enumerate(trials):
        trained_run(compose_config, tmp_path / "optuna" / str(trial),
                    ["hparams_search=optuna", "debug=tiny", f"model.optimizer.lr={lr}",
                     f"model.optimizer.weight_decay={decay}", f"model.scheduler.warmup_iters={warmup}"], 150.0 + trial)
    records = report.main([str(tmp_path / "optuna")])
    assert [(r["label"], r["runs"], r["ours_mae"]) for r in records] == [
        ("dm_sdm, lr=0.00123, weight_decay=0, warmup_iters=100", 1, 150.0),
        ("dm_sdm, lr=0.00124, weight_decay=0, warmup_iters=500", 1, 151.0),
        ("dm_sdm, lr=0.0042, weight_decay=0.0001, warmup_iters=100", 1, 152.0)]


def test_runs_without_run_info_are_told_apart_by_their_overrides(compose_config, tmp_path):
    # older results.json: the overrides but the seed (and what is not the experiment) say which row
    fake_run(tmp_path / "old" / "0", "dm", 7.0, seed=0, overrides=["model.optimizer.lr=0.001", "cpu_threads=1"])
    fake_run(tmp_path / "old" / "1", "dm", 9.0, seed=1, overrides=["model.optimizer.lr=0.001"])
    fake_run(tmp_path / "old" / "2", "dm", 20.0, seed=0, overrides=["model.optimizer.lr=0.0005"])
    # a job that died before writing run_info.json is a failed run of the row with its overrides
    trained_run(compose_config, tmp_path / "new" / "0", ["debug=tiny", "aggregation=sdm", "seed=0"], 5.0)
    (tmp_path / "new" / "1" / ".hydra").mkdir(parents=True)
    (tmp_path / "new" / "1" / ".hydra" / "overrides.yaml").write_text("- debug=tiny\n- aggregation=sdm\n- seed=1\n")
    records = report.main([str(tmp_path / "old"), str(tmp_path / "new"), "--output", str(tmp_path)])
    assert [(r["label"], r["runs"], r["failed"], r.get("ours_mae")) for r in records] == [
        ("w/o DM", 2, 1, 5.0), ("w/o SDM, lr=0.001", 2, 0, 8.0), ("w/o SDM, lr=0.0005", 1, 0, 20.0)]


def test_a_row_that_ran_one_seed_twice_says_its_spread_is_not_over_seeds(tmp_path):
    fake_run(tmp_path / "a" / "0", "dm", 7.0, seed=0)
    fake_run(tmp_path / "b" / "0", "dm", 9.0, seed=0)  # the same experiment again, in another folder
    fake_run(tmp_path / "b" / "1", "sdm", 5.0, seed=0)
    fake_run(tmp_path / "b" / "2", "sdm", 6.0, seed=1)
    fake_run(tmp_path / "b" / "3", "sdm", 6.0, seed=1, failed=True)  # a failed rerun measured nothing
    markdown = report.report([tmp_path / "a", tmp_path / "b"])["markdown"]
    assert "> Row 'w/o SDM': 2 runs at seeds 0,0 (the same experiment run again), so its ± is not a spread over " \
           "seeds." in markdown
    assert "Row 'w/o DM'" not in markdown


def test_rows_of_one_key_are_labelled_by_the_shortest_unambiguous_names():
    rows = [report.Row("dm", "w/o SDM", experiment={"model.optimizer.lr": 1e-3, "other.lr": 1.0, "n": [0], "k": 1}),
            report.Row("dm", "w/o SDM", experiment={"model.optimizer.lr": 1e-3, "other.lr": 2.0, "n": [0, 1]}),
            report.Row("dm", "w/o SDM", experiment={"model.optimizer.lr": 1.0000001e-3, "other.lr": 2.0, "n": [0]})]
    report.label_what_differs(rows)
    # what every row sets first, then what only some rows have (k: as a key a later commit added)
    assert [r.label for r in rows] == ["w/o SDM, optimizer.lr=0.001, n=[0], other.lr=1, k=1",
                                       "w/o SDM, optimizer.lr=0.001, n=[0, 1], other.lr=2, k=–",
                                       "w/o SDM, optimizer.lr=0.0010000001, n=[0], other.lr=2, k=–"]
    many = [report.Row("dm", "w/o SDM", experiment={key: i for key in "abcdefg"}) for i in range(2)]
    report.label_what_differs(many)
    assert many[1].label == "w/o SDM, a=1, b=1, c=1, d=1, e=1, 2 more"
