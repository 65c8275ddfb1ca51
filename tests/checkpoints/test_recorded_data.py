"""eval.py evaluates a checkpoint on the data it was trained on (its data group and the data options of its run)
unless data= is given, and says which in one line; keys given on the command line apply to the recorded data; a
recorded data set that lives in a folder still needs that folder named (the missing-root message)."""
import json
import logging
from pathlib import Path

import pytest
import torch
from hydra.core.hydra_config import HydraConfig

from mvsmamba.checkpoints.digest import stamp
from mvsmamba.data import MVSDataError
from mvsmamba.training.evaluate import _load_for_evaluation, evaluate


def data_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.getMessage().startswith("data: ")]


def test_a_checkpoint_is_evaluated_on_its_own_data_by_default(tiny_run, compose_config, caplog):
    _, trained, last = tiny_run
    overrides = [f"ckpt_path={last}", "eval.outputs=false", "cpu_threads=1"]  # no data=, no debug=tiny
    cfg = compose_config("eval", overrides)
    assert list(cfg.data.generator.image_size) == [128, 192]  # eval.yaml's default: the quickstart's synthetic set
    with caplog.at_level(logging.INFO, logger="mvsmamba"):
        _load_for_evaluation(cfg)
    assert list(cfg.data.generator.image_size) == [64, 64] and list(cfg.data.test_scans) == ["scan1"]
    assert HydraConfig.get().runtime.choices.data == "tiny" and HydraConfig.get().runtime.choices.fusion == "tiny"
    assert data_lines(caplog) == ["data: tiny (recorded in the checkpoint, with its test_scans; data=... to choose "
                                  "another)"]
    cfg = compose_config("eval", overrides)
    results = evaluate(cfg)
    # the same weights on the same test scan at the same size: the training run's own test figures
    assert results["test"] == pytest.approx(trained["test"], rel=1e-6)
    written = json.loads((Path(cfg.paths.output_dir) / "results.json").read_text())
    assert written["choices"]["data"] == "tiny" and written["data"] == "tiny (recorded in the checkpoint, with its " \
                                                                       "test_scans)"
    info = json.loads((Path(cfg.paths.output_dir) / "run_info.json").read_text())
    assert info["experiment"]["data"]["generator"]["image_size"] == [64, 64]


def test_data_given_on_the_command_line_is_evaluated_instead(tiny_run, compose_config, caplog):
    last = tiny_run[2]
    with caplog.at_level(logging.INFO, logger="mvsmamba"):
        cfg = compose_config("eval", [f"ckpt_path={last}", "data=synthetic"])
        _load_for_evaluation(cfg)
        assert list(cfg.data.generator.image_size) == [128, 192] and list(cfg.data.test_scans) == ["scan8", "scan9"]
        # debug=tiny chooses its data too: the run's own option (test_scans) is not taken over then
        tiny = compose_config("eval", ["debug=tiny", f"ckpt_path={last}"])
        _load_for_evaluation(tiny)
        assert list(tiny.data.test_scans) == ["scan2"]
        # a key given on the command line applies to the recorded data
        keyed = compose_config("eval", [f"ckpt_path={last}", "data.test_scans=[scan2]", "data.n_views=2"])
        _load_for_evaluation(keyed)
        assert list(keyed.data.test_scans) == ["scan2"] and keyed.data.n_views == 2
        assert list(keyed.data.generator.image_size) == [64, 64]
    assert data_lines(caplog) == [f"data: synthetic (given; {last} was trained on tiny)",
                                  "data: tiny (given, as the checkpoint records)",
                                  "data: tiny (recorded in the checkpoint; data=... to choose another)"]


def test_recorded_data_in_a_folder_still_needs_the_folder(tiny_run, compose_config, tmp_path):
    checkpoint = torch.load(tiny_run[2], weights_only=True)
    checkpoint["mvsmamba"]["choices"]["data"] = "dtu"  # as a run on DTU records it
    del checkpoint["mvsmamba"]["run"]["experiment"]["data"]
    dtu = tmp_path / "dtu.ckpt"
    torch.save(stamp(checkpoint), dtu)
    with pytest.raises(MVSDataError, match=r"data.root is not set: it must be the DTU training set .*python "
                                           r"src/eval.py data=dtu data.root=/path/to/it"):
        _load_for_evaluation(compose_config("eval", [f"ckpt_path={dtu}"]))
    cfg = compose_config("eval", [f"ckpt_path={dtu}", "data.root=/data/dtu_training"])
    _load_for_evaluation(cfg)
    assert cfg.data.root == "/data/dtu_training" and cfg.data.dataset._target_ == "mvsmamba.data.dtu.DTUTrainDataset"


def test_the_shipped_checkpoint_is_evaluated_on_its_transfer_scenes(compose_config):
    cfg = compose_config("eval", ["ckpt_path=pretrained"])
    _load_for_evaluation(cfg)
    assert HydraConfig.get().runtime.choices.data == "synthetic_transfer"
    assert cfg.data.dataset._target_ == "mvsmamba.data.blendedmvs.BlendedMVSDataset"
    assert list(cfg.data.test_scans)[0] == "heldout_0012" and cfg.data.n_views == 5


def test_the_view_counts_a_checkpoint_was_trained_with_come_from_its_draw_else_its_first_batch():
    from mvsmamba.checkpoints.records import trained_view_counts

    drawn = {"choices": {"data": "synthetic_transfer"}, "input": {"n_views": 3, "height": 128, "width": 128},
             "run": {"experiment": {"data": {"n_views": 5, "train_options": {"source_views": {"min": 1, "max": 4}}}}}}
    assert trained_view_counts(drawn) == (2, 5)  # not the 3 its first batch happened to draw
    fixed = {"input": {"n_views": 5, "height": 128, "width": 192}, "run": {"experiment": {"data": {"n_views": 5}}}}
    assert trained_view_counts(fixed) == (5, 5)
    assert trained_view_counts({}) is None
