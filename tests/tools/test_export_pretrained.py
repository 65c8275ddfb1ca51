"""The pretraining recipe on tiny sizes, its training clock across resumes, and its export as a pretrained checkpoint
that load() checks."""
import json
import time

import pytest
import torch

from mvsmamba.checkpoints import CheckpointError
from mvsmamba.pretrained import load, recorded_checkpoint, sample_figures, sidecar
from mvsmamba.tools.export_pretrained import MAX_BYTES
from mvsmamba.tools.export_pretrained import main as export_main

TINY = ["experiment=pretrain_synthetic", "data.train_scans=${scene_names:train,2}",
        "data.val_scans=${scene_names:heldout,1}", "data.test_scans=${scene_names:heldout,1,1}",
        "data.generator.image_sizes=[[64,64],[64,128]]", "data.generator.n_views=5", "data.generator.n_sources=4",
        "data.n_views=3", "data.train_options.n_candidates=4", "data.train_samples_per_epoch=3",
        "trainer.check_val_every_n_epoch=1", "trainer.enable_progress_bar=false", "callbacks.rich_progress_bar=null"]


@pytest.fixture(scope="module")
def pretrained_run(tmp_path_factory, composer):
    """Two epochs of the recipe on tiny sizes, through train.py's task."""
    from mvsmamba.training.fit import train

    root = tmp_path_factory.mktemp("pretrain")
    cfg = composer("train", [*TINY, "trainer.max_epochs=2"], root)
    train(cfg)
    return root, root / "out"


def test_recipe_runs_and_measures_transfer(pretrained_run):
    _, run = pretrained_run
    results = json.loads((run / "results.json").read_text())
    assert results["choices"]["data"] == "synthetic_transfer"
    assert results["run"]["epochs"] == 2 and results["run"]["steps"] == 6  # 3 samples of one per epoch
    assert results["run"]["fit_time_s"] > 0
    test = results["metrics"]["test"]
    assert {"rel_mae", "prec_1pct", "prec_2pct"} <= set(test) and 0 <= test["prec_1pct"] <= test["prec_2pct"] <= 100
    assert (run / "checkpoints" / "epoch_002.ckpt").is_file()  # the kept best (the second epoch), by val/rel_mae


def test_the_training_clock_survives_a_resume():
    from mvsmamba.training.callbacks import EfficiencyCallback

    stopped = EfficiencyCallback()
    stopped.on_fit_start(None, None)
    time.sleep(0.05)
    state = stopped.state_dict()  # what last.ckpt keeps
    resumed = EfficiencyCallback()
    resumed.load_state_dict(state)
    resumed.on_fit_start(None, None)
    time.sleep(0.05)
    resumed.on_fit_end(None, None)
    assert state["fit_seconds"] >= 0.05 and resumed.fit_seconds() >= state["fit_seconds"] + 0.05
    assert resumed.state_dict()["fit_seconds"] == resumed.fit_seconds()  # the clock stopped with the fit


def test_export_round_trip_and_load_checks_the_sidecar(pretrained_run, tmp_path):
    _, run = pretrained_run
    baseline = tmp_path / "untrained.json"  # what eval.py ckpt_path=null writes, reduced to what export reads
    baseline.write_text(json.dumps({"metrics": {"test": {"rel_mae": 80.0, "prec_1pct": 1.0, "prec_2pct": 2.0}},
                                    "overrides": ["ckpt_path=null", "data=synthetic_transfer"], "checkpoint": None}))
    out = tmp_path / "package"
    record = export_main([str(run), "--output", str(out), "--baseline", f"untrained={baseline}"])
    assert (out / "synthetic_transfer.ckpt").stat().st_size == record["bytes"] <= MAX_BYTES
    assert record["command"].startswith("python src/train.py experiment=pretrain_synthetic")
    assert record["commit"] and record["training"]["fit_time_s"] > 0 and record["config"]["model"]
    assert set(record["transfer"]) == {"data", "pretrained", "untrained"}
    assert record["baselines"]["untrained"]["command"] == "python src/eval.py ckpt_path=null data=synthetic_transfer"
    results = json.loads((run / "results.json").read_text())
    assert record["transfer"]["pretrained"]["rel_mae"] == pytest.approx(results["metrics"]["test"]["rel_mae"], rel=1e-3)
    slim = torch.load(out / "synthetic_transfer.ckpt", weights_only=False)
    assert "optimizer_states" not in slim and "mvsmamba" in slim

    net = load(folder=out)  # rebuilds the recorded network and checks the fixed sample's figures
    assert not net.training
    assert sample_figures(net) == pytest.approx(sidecar(out)["fixed_sample"]["figures"], rel=1e-3)
    tampered = sidecar(out)
    tampered["fixed_sample"]["figures"]["rel_mae"] *= 1.1
    (out / "synthetic_transfer.json").write_text(json.dumps(tampered))
    with pytest.raises(CheckpointError, match="differ from its sidecar"):
        load(folder=out)
    # a checkpoint file other than the recorded one (another export, a damaged copy) is refused before it is read
    (out / "synthetic_transfer.json").write_text(json.dumps(record))
    assert recorded_checkpoint(out) == out / "synthetic_transfer.ckpt"
    with open(out / "synthetic_transfer.ckpt", "ab") as file:
        file.write(b"\0")
    with pytest.raises(CheckpointError, match="is not the file its sidecar synthetic_transfer.json records"):
        load(folder=out)


def test_a_missing_checkpoint_says_how_to_make_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="experiment=pretrain_synthetic"):
        load(folder=tmp_path)


def test_recipe_trains_on_the_training_setting_and_validates_on_the_held_out_one(compose_config):
    cfg = compose_config("train", ["experiment=pretrain_synthetic"])
    assert cfg.data.batch_size == 1 and cfg.data.options.image_size == "per_scene"
    # 8,000 steps of one sample: about 2.3 h at the 0.93-1.11 s per step measured on 2 AVX2 cores
    assert cfg.trainer.max_epochs * cfg.data.train_samples_per_epoch == 8000
    assert all(s.startswith("train_") for s in cfg.data.train_scans) and len(cfg.data.train_scans) == 400
    assert all(s.startswith("heldout_") for s in [*cfg.data.val_scans, *cfg.data.test_scans])
    assert not set(cfg.data.val_scans) & set(cfg.data.test_scans)
    assert cfg.callbacks.model_checkpoint.monitor == "val/rel_mae" and cfg.model.net.clamp_to_range is True
    assert max(cfg.model.scheduler.milestone_epochs) < cfg.trainer.max_epochs


def test_the_sidecar_carries_the_fusion_thresholds_the_checkpoint_records(pretrained_run, tmp_path):
    import shutil

    from mvsmamba.checkpoints import load_network
    from mvsmamba.checkpoints.records import fusion_threshold
    from mvsmamba.tools.fusion_thresholds import write_into

    _, run = pretrained_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    fusion = {"confidence": "ranking", "thresholds": {"2": 0.31, "3": 0.42, "5": 0.5}}
    write_into(copy / "checkpoints" / "last.ckpt", fusion)
    record = export_main([str(copy), "--output", str(tmp_path / "package")])
    assert record["fusion"] == fusion and "initialised_from" not in record["training"]  # trained from scratch
    shipped = torch.load(tmp_path / "package" / "synthetic_transfer.ckpt", weights_only=False)["mvsmamba"]
    assert fusion_threshold(shipped, 4) == (0.42, 3)  # the largest calibrated view count at most the run's
    assert load_network(tmp_path / "package" / "synthetic_transfer.ckpt") is not None
