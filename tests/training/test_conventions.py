"""The lightning-hydra-template conventions and following a run: debug configs, extras (config tree, known warnings
silenced, tags in sweeps), an Optuna search, progress lines where the output is not a terminal, wandb names, CPU
threads, through the real entry points."""
import json
import logging

import pytest
import yaml

from mvsmamba.training import extras
from mvsmamba.utils.threads import cpu_processes, parallel_jobs, threads_for

# the tests' tiny data, for the debug configs other than debug=tiny (one debug option at a time)
TINY_DATA = ["data=tiny"]


def test_a_run_without_a_terminal_logs_progress_prints_one_table_and_no_library_noise(entry_point, tmp_path):
    done = entry_point("train", "debug=tiny", "trainer.max_epochs=2", "callbacks.progress_log.every_n_steps=1",
                       f"paths.root_dir={tmp_path}", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    log = (tmp_path / "run" / "train.log").read_text()
    assert "epoch 1/2 step 1/4 loss " in log and " s/step ETA " in log  # every step here (every_n_steps=1)
    assert "epoch 2/2 step 4/4: epoch done in " in log and "val/mae " in log and " mm," in log
    output = done.stdout + done.stderr
    for noise in ("💡 Tip", "litlogger", "litmodels", "_pytree", "Test metric", "to estimate number of stepping"):
        assert noise not in output, noise
    assert done.stdout.count("depth metrics (") == 1  # our table, once (not Lightning's too)
    tree = (tmp_path / "run" / "config_tree.log").read_text()
    assert tree.startswith("config") and "aggregation:" in tree and "cpu_threads: auto" in tree
    assert "config\n" in done.stdout  # printed at the start too
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["cpu_threads"] >= 1 and results["input"] == {"n_views": 3, "height": 64, "width": 64}
    assert results["run"]["epochs"] == 2 and results["run"]["git_commit"] is not None
    info = json.loads((tmp_path / "run" / "run_info.json").read_text())
    assert info["cpu_threads"] == results["cpu_threads"]


@pytest.mark.parametrize("debug,check", [
    ("fdr", lambda run, out: "fast_dev_run" in out and not (run / "checkpoints").exists()),
    ("limit", lambda run, out: (run / "checkpoints" / "last.ckpt").exists()),
    ("profiler", lambda run, out: (run / "fit-profile.txt").exists() and "Action" in (run / "fit-profile.txt").read_text()),
])
def test_debug_configs_run(entry_point, tmp_path, debug, check):
    done = entry_point("train", f"debug={debug}", *TINY_DATA, f"paths.root_dir={tmp_path}",
                       f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert check(tmp_path / "run", done.stdout + done.stderr)
    assert json.loads((tmp_path / "run" / "run_info.json").read_text())["task_name"] == "debug"


def test_debug_overfit_drives_the_training_loss_down_on_the_same_batches(entry_point, tmp_path):
    done = entry_point("train", "debug=overfit", *TINY_DATA, "trainer.max_epochs=10", "model.scheduler.warmup_iters=1",
                       "trainer.detect_anomaly=false", f"paths.root_dir={tmp_path}", f"hydra.run.dir={tmp_path / 'run'}",
                       cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    import csv

    rows = list(csv.DictReader(open(next((tmp_path / "run").rglob("metrics.csv")))))
    losses = [float(r["train/loss"]) for r in rows if r.get("train/loss")]
    assert len(losses) == 20 and sum(losses[-3:]) / 3 < 0.85 * sum(losses[:3]) / 3, losses  # 2 steps per epoch


def test_an_optuna_search_of_two_trials_returns_the_optimized_metric(entry_point, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper", reason="hparams_search needs .[sweeps]")
    done = entry_point("train", "-m", "hparams_search=optuna", "debug=tiny", "hydra.sweeper.n_trials=2",
                       "hydra.sweeper.sampler.n_startup_trials=2", "test=false", f"paths.root_dir={tmp_path}",
                       f"hydra.sweep.dir={tmp_path / 'search'}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    best = yaml.safe_load((tmp_path / "search" / "optimization_results.yaml").read_text())
    assert best["name"] == "optuna" and set(best["best_params"]) == {
        "model.optimizer.lr", "model.optimizer.weight_decay", "model.scheduler.warmup_iters"}
    maes = [json.loads(p.read_text())["metrics"]["val"]["mae"] for p in (tmp_path / "search").glob("*/results.json")]
    assert len(maes) == 2 and best["best_value"] == pytest.approx(min(maes))


def test_a_metric_the_run_did_not_measure_is_an_error(entry_point, tmp_path):
    done = entry_point("train", "debug=tiny", "optimized_metric=val/accuracy", f"paths.root_dir={tmp_path}",
                       cwd=tmp_path)
    assert done.returncode == 1
    assert "optimized_metric=val/accuracy was not measured by this run (measured: val/mae" in done.stderr


def test_a_sweep_without_tags_is_warned_about(compose_config, monkeypatch, caplog):
    cfg = compose_config("train", ["debug=tiny", "extras.print_config=false"])
    monkeypatch.setattr(extras, "launch_mode", lambda: "MULTIRUN")  # where the extras read it
    with caplog.at_level(logging.WARNING):
        extras.apply(cfg)
    assert any("this sweep has no tags" in r.getMessage() for r in caplog.records)
    caplog.clear()
    cfg.tags = ["lr_search"]
    extras.apply(cfg)
    assert not any("no tags" in r.getMessage() for r in caplog.records)


def test_wandb_runs_are_named_by_what_defines_them_grouped_by_sweep_and_tagged(compose_config, monkeypatch):
    from hydra.core.hydra_config import HydraConfig

    from mvsmamba.training import loggers
    from mvsmamba.training.loggers import run_labels

    compose_config("train", ["aggregation=dm", "seed=3", "logger=wandb", "hydra/launcher=parallel",
                             "paths.root_dir=/very/long/path/to/the/project", "trainer.devices=1", "tags=[x]"])
    labels = run_labels("ablation_components")
    assert labels["name"] == "aggregation=dm seed=3"
    assert labels["group"] == "ablation_components" and labels["tags"] == ["ablation_components", "aggregation=dm"]
    monkeypatch.setattr(loggers, "launch_mode", lambda: "MULTIRUN")  # where the loggers read it
    labels = run_labels("ablation_components")
    assert labels["group"] == f"ablation_components/{HydraConfig.get().sweep.dir.split('/')[-1]}"


def test_wandb_is_quiet_and_says_why_it_is_offline(compose_config, monkeypatch, tmp_path, caplog, capfd):
    pytest.importorskip("wandb")
    from mvsmamba.training import loggers

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    compose_config("train", ["aggregation=dm"])
    with caplog.at_level(logging.INFO):
        logger = loggers.wandb_logger(save_dir=str(tmp_path), job_type="train", tags=["mine"])
        logger.experiment  # noqa: B018 - starts the run
    init = loggers.unwrap(logger)._wandb_init
    assert "anonymous" not in init and init["tags"] == ["mine", "train", "aggregation=dm"]
    assert any("WANDB_MODE=offline" in r.getMessage() for r in caplog.records)
    assert not any("no credentials" in r.getMessage() for r in caplog.records)
    assert "anonymous setting" not in "".join(capfd.readouterr())
    import wandb

    wandb.finish()


def test_threads_are_the_machines_shared_by_the_jobs_that_run_at_once():
    assert threads_for("auto", 1, 16) == 16 and threads_for("auto", 2, 16) == 8 and threads_for("auto", 32, 16) == 1
    assert threads_for(3, 2, 16) == 3 and threads_for("4", 1, 16) == 4
    for bad in (0, -1, "many", 2.5):
        with pytest.raises(ValueError, match="cpu_threads must be 'auto' or a positive integer"):
            threads_for(bad, 1, 16)
    assert parallel_jobs(None) == 1 and parallel_jobs({"_target_": "hydra._internal.BasicLauncher"}) == 1
    joblib = {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 2}
    assert parallel_jobs(joblib) == min(2, __import__("os").cpu_count())
    assert cpu_processes({"accelerator": "cpu", "devices": 2}) == 2 and cpu_processes({"accelerator": "gpu",
                                                                                        "devices": 4}) == 1


def test_a_bad_thread_count_is_one_line(entry_point, tmp_path):
    done = entry_point("train", "debug=tiny", "cpu_threads=lots", f"paths.root_dir={tmp_path}", cwd=tmp_path)
    assert done.returncode == 1 and done.stderr.strip().splitlines()[-1] == (
        "error: cpu_threads must be 'auto' or a positive integer, got 'lots'")
