"""Every network the platform trains ends with a learned confidence head fitted on its validation scenes: the final
checkpoint emits it and records its fit and fusion thresholds, earlier checkpoints keep the training-free
confidence they name, and a checkpoint with a head can be resumed or started from like any other."""
import json

import pytest
import torch

from mvsmamba.checkpoints import load_network, read_checkpoint
from mvsmamba.data import MVSDataError
from mvsmamba.models.confidence_head import LEARNED_HEAD, confidence_columns
from mvsmamba.models.mvsmamba import depth_parameters
from mvsmamba.training.callbacks import ConfidenceHeadFit
from mvsmamba.training.evaluate import evaluate
from mvsmamba.training.fit import build, train
from mvsmamba.training.module import MVSMambaModule

TINY = ["debug=tiny", "~logger", "~callbacks.lr_monitor"]


@pytest.fixture(scope="module")
def two_epochs(composer, tmp_path_factory):
    """A tiny run of two epochs: (its output folder, its test results)."""
    root = tmp_path_factory.mktemp("head")
    results = train(composer("train", [*TINY, "trainer.max_epochs=2", "+callbacks.model_checkpoint.save_top_k=-1"],
                             root))
    return root / "out", results


def record_of(path):
    return read_checkpoint(path, allow_pickle=True)["mvsmamba"]


def test_the_final_checkpoint_emits_a_head_fitted_on_the_validation_scenes(two_epochs):
    out, _ = two_epochs
    record = record_of(out / "checkpoints" / "last.ckpt")
    assert record["network"]["net"]["ranking_confidence"] == LEARNED_HEAD
    fit = record["confidence_head"]
    assert fit["split"] == "val" and fit["scenes"] == "scan2..scan2" and fit["views"] == [2, 3]
    assert fit["pixels"] == 4 * 1024 and fit["made_by"]["global_step"] == 4
    assert fit["last_loss"] < 0.5 * fit["first_loss"]  # the fit's loss falls
    assert set(record["fusion"]["thresholds"]) == {"2", "3"}
    assert record["fusion"]["calibration"]["reference"]["views"] == 3  # the most views fitted: no 5 in debug=tiny

    net = load_network(out / "checkpoints" / "last.ckpt")
    assert net.confidence_head is not None and bool(net.confidence_head.fitted)
    assert depth_parameters(net) == 1_310_652  # the paper's network; the head's weights are not counted
    assert sum(p.numel() for p in net.confidence_head.parameters()) > 0


def test_the_head_changes_the_emitted_confidence_and_the_class_loader_builds_it(two_epochs, compose_config):
    out, _ = two_epochs
    datamodule, _, _ = build(compose_config("train", TINY))
    datamodule.prepare_data()
    datamodule.setup("validate")
    batch = next(iter(datamodule.val_dataloader()))
    net = load_network(out / "checkpoints" / "last.ckpt")
    with torch.no_grad():
        outputs = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        _, training_free = confidence_columns(outputs, batch["imgs"], batch["proj_matrices"], batch["depth_values"])
    assert outputs["ranking_confidence"].shape == training_free.shape
    assert not torch.allclose(outputs["ranking_confidence"], training_free)
    module = MVSMambaModule.load_from_checkpoint(out / "checkpoints" / "last.ckpt")
    assert module.net.confidence_head is not None


def test_an_earlier_epochs_checkpoint_keeps_the_training_free_confidence(two_epochs):
    out, _ = two_epochs
    first = record_of(out / "checkpoints" / "epoch_001.ckpt")
    assert first["network"]["net"].get("ranking_confidence") != LEARNED_HEAD and "confidence_head" not in first
    assert load_network(out / "checkpoints" / "epoch_001.ckpt").confidence_head is None
    assert record_of(out / "checkpoints" / "epoch_002.ckpt")["network"]["net"]["ranking_confidence"] == LEARNED_HEAD


def test_the_runs_test_figures_rank_with_the_head_as_an_evaluation_of_its_checkpoint_does(two_epochs, composer,
                                                                                         tmp_path):
    out, _ = two_epochs
    trained = json.loads((out / "results.json").read_text())["sparsification"]["test"]["ranking_confidence"]
    cfg = composer("eval", ["debug=tiny", f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}", "eval.outputs=false"],
                   tmp_path)
    evaluate(cfg)
    evaluated = json.loads((tmp_path / "out" / "results.json").read_text())["sparsification"]["test"]
    assert evaluated["ranking_confidence"]["ause"] == pytest.approx(trained["ause"], rel=1e-9)
    assert evaluated["ranking_confidence"]["curve"] == pytest.approx(trained["curve"], rel=1e-9)


def test_a_checkpoint_with_a_head_resumes_and_ends_with_a_head_of_its_own(two_epochs, composer, tmp_path):
    out, _ = two_epochs
    last = out / "checkpoints" / "last.ckpt"
    train(composer("train", [*TINY, "trainer.max_epochs=3", f"ckpt_path={last}", "test=false"], tmp_path))
    record = record_of(tmp_path / "out" / "checkpoints" / "last.ckpt")
    assert record["network"]["net"]["ranking_confidence"] == LEARNED_HEAD
    assert record["confidence_head"]["made_by"]["global_step"] == 6


def test_a_run_starts_from_the_weights_of_a_checkpoint_with_a_head(two_epochs, composer, tmp_path):
    out, _ = two_epochs
    train(composer("train", [*TINY, f"init_from={out / 'checkpoints' / 'last.ckpt'}", "test=false",
                             "callbacks.confidence_head.enabled=false"], tmp_path))
    record = record_of(tmp_path / "out" / "checkpoints" / "last.ckpt")
    assert record["network"]["net"].get("ranking_confidence") != LEARNED_HEAD and "confidence_head" not in record
    assert load_network(tmp_path / "out" / "checkpoints" / "last.ckpt").confidence_head is None


def test_view_counts_below_two_are_a_one_line_error():
    with pytest.raises(MVSDataError, match="view counts >= 2"):
        ConfidenceHeadFit(views=[1, 3])


def test_another_view_count_leaves_the_splits_data_and_file_check_alone(compose_config):
    datamodule, _, _ = build(compose_config("train", TINY))
    datamodule.prepare_data()
    datamodule.setup("fit")
    checked, val = dict(datamodule.file_check), datamodule.datasets["val"]
    five = datamodule.dataset_at("val", 5)
    assert five[0]["imgs"].shape[0] == 5 and datamodule.eval_n_views == 3
    assert datamodule.datasets["val"] is val and datamodule.file_check == checked
    with pytest.raises(ValueError, match="not train"):
        datamodule.dataset_at("train", 5)


def test_the_shipped_network_with_its_head_is_a_starting_point(compose_config):
    from mvsmamba.pretrained import recorded_checkpoint
    from mvsmamba.training.fit import starting_point

    cfg = compose_config("train", [*TINY, "init_from=pretrained", "model.net.clamp_to_range=true"])
    _, model, _ = build(cfg)
    starting_point(cfg, model, None)
    shipped = read_checkpoint(recorded_checkpoint(), allow_pickle=True)["state_dict"]
    assert any(k.startswith("net.confidence_head.") for k in shipped) and model.net.confidence_head is None
    ours = model.state_dict()
    assert all(torch.equal(ours[k], v) for k, v in shipped.items() if not k.startswith("net.confidence_head."))
