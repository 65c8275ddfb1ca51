"""Every checkpoint knows the network and the run that made it: eval.py rebuilds that network with no override and
refuses overrides that contradict it, train.py refuses to resume a checkpoint of another network, and a file that
is not a checkpoint is named for what it is."""
import json
import zipfile

import pytest
import torch

from mvsmamba.checkpoints import (
    CheckpointError,
    load_checkpoint_weights,
    load_network,
    read_checkpoint,
)
from mvsmamba.models.mvsmamba import depth_parameters
from mvsmamba.runs import experiment_config, fingerprint
from mvsmamba.training.module import MVSMambaModule
from mvsmamba.training.evaluate import _load_for_evaluation, evaluate
from mvsmamba.training.fit import train

TINY = ["debug=tiny"]


@pytest.fixture(scope="module")
def sdm_run(composer, tmp_path_factory):
    """A tiny training run of the paper's "w/o DM" row: (root, config, its test metrics, its last.ckpt)."""
    root = tmp_path_factory.mktemp("sdm")
    cfg = composer("train", [*TINY, "aggregation=sdm"], root)
    results = train(cfg)
    return root, cfg, results, root / "out" / "checkpoints" / "last.ckpt"


def count(net):
    return depth_parameters(net)  # a fitted confidence head's weights aside


def test_a_checkpoint_records_its_network_its_input_and_its_run(sdm_run):
    root, cfg, _, last = sdm_run
    checkpoint = torch.load(last, weights_only=True)  # plain types only
    record = checkpoint["mvsmamba"]
    assert record["network"]["aggregation"]["dm_scales"] == [] and record["network"]["aggregation"]["sdm_scales"] == [1]
    assert record["network"]["net"]["num_hypotheses"] == [32, 16, 8, 4]
    assert record["network"]["loss"]["_target_"] == "mvsmamba.models.losses.DepthCrossEntropyLoss"
    assert record["choices"]["aggregation"] == "sdm" and record["choices"]["data"] == "tiny"
    assert record["input"] == {"n_views": 3, "height": 64, "width": 64}
    assert record["run"]["fingerprint"] == fingerprint(experiment_config(cfg))
    assert record["run"]["output_dir"] == str((root / "out").resolve())
    assert checkpoint["hyper_parameters"]["network"] == record["network"]
    info = json.loads((root / "out" / "run_info.json").read_text())
    assert info["fingerprint"] == record["run"]["fingerprint"] and info["experiment"]["aggregation"]["dm_scales"] == []


def test_the_network_comes_back_from_the_checkpoint_alone(sdm_run):
    last = sdm_run[3]
    net = load_network(last)
    assert not net.training and count(net) == 1_146_940  # the sdm row, not the default dm_sdm (1,310,652)
    module = MVSMambaModule.load_from_checkpoint(last)
    assert count(module.net) == 1_146_940
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), module.net.state_dict().values()))


def test_eval_rebuilds_the_recorded_network_with_no_override(sdm_run, compose_config):
    _, _, trained, last = sdm_run
    cfg = compose_config("eval", [*TINY, f"ckpt_path={last}", "eval.fuse=false"])
    assert cfg.aggregation.dm_scales == [0]  # eval.py's default is the full network
    results = evaluate(cfg)
    assert cfg.aggregation.dm_scales == []
    # the same weights on the same test scan: the training run's own test numbers
    assert results["test"] == pytest.approx(trained["test"], rel=1e-6)


def test_an_override_that_contradicts_the_checkpoint_is_an_error_a_harmless_one_is_kept(sdm_run, compose_config):
    last = sdm_run[3]
    for override in ("aggregation=dm_sdm", "aggregation.dm_scales=[0]", "model.net.groups=[8,8,8,8]"):
        with pytest.raises(CheckpointError, match="contradicts") as error:
            _load_for_evaluation(compose_config("eval", [*TINY, f"ckpt_path={last}", override]))
        assert override in str(error.value) and "aggregation=sdm" in str(error.value)
    cfg = compose_config("eval", [*TINY, f"ckpt_path={last}", "aggregation=sdm", "aggregation.scan_backend=chunked"])
    _load_for_evaluation(cfg)
    assert cfg.aggregation.scan_backend == "chunked" and cfg.aggregation.dm_scales == []


def test_loading_a_checkpoint_into_another_variant_names_the_variant_it_holds(sdm_run, compose_config):
    import hydra

    module = hydra.utils.instantiate(compose_config("train", TINY).model)  # dm_sdm
    with pytest.raises(CheckpointError) as error:
        load_checkpoint_weights(module, sdm_run[3])
    message = str(error.value)
    assert "missing keys" in message and "a checkpoint of aggregation=sdm" in message
    assert "aggregation=none" not in message


def test_train_refuses_to_resume_a_checkpoint_of_another_network(sdm_run, compose_config):
    with pytest.raises(CheckpointError, match=r"holds aggregation=sdm .*not the network this run configures "
                                              r"\(aggregation.dm_scales \[0\] \(checkpoint \[\]\)"):
        train(compose_config("train", [*TINY, f"ckpt_path={sdm_run[3]}"]))


@pytest.mark.parametrize("content, kind", [
    (b"", "an empty file"),
    (b"epoch: 3\nlr: 0.001\n", "a text file (first line: 'epoch: 3')"),
    (json.dumps({"state_dict": {}}).encode(), "a JSON file"),
    (bytes(range(7, 200)), "not a PyTorch checkpoint (it starts with bytes 07 08 09"),
    (b"PK\x03\x04" + bytes(100), "a truncated or damaged zip archive"),
])
def test_a_file_that_is_not_a_checkpoint_is_named_for_what_it_is(tmp_path, content, kind):
    path = tmp_path / "model.ckpt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as error:
        read_checkpoint(path, allow_pickle=True)
    assert str(error.value).startswith(f"{path} is not a PyTorch checkpoint: it is {kind}")


def test_a_zip_without_a_pickle_and_a_folder_are_named(tmp_path):
    with zipfile.ZipFile(tmp_path / "archive.ckpt", "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(CheckpointError, match="a zip archive of 1 files without a PyTorch pickle"):
        read_checkpoint(tmp_path / "archive.ckpt")
    with pytest.raises(FileNotFoundError, match="is a folder, not a file"):
        read_checkpoint(tmp_path)


@pytest.mark.parametrize("bad", ["text", "truncated", "other_variant"])
def test_train_with_a_bad_checkpoint_is_one_line_before_training(bad, sdm_run, tmp_path, entry_point):
    last = sdm_run[3]
    path = {"other_variant": last}.get(bad, tmp_path / "bad.ckpt")
    if bad == "text":
        path.write_text("not a checkpoint\n")
    elif bad == "truncated":
        path.write_bytes(last.read_bytes()[:20000])
    done = entry_point("train", *TINY, f"paths.root_dir={tmp_path}", f"ckpt_path={path}")
    assert done.returncode == 1, done.stderr[-2000:]
    last_line = done.stderr.strip().splitlines()[-1]
    expected = {"text": "is not a PyTorch checkpoint: it is a text file", "truncated": "truncated or damaged",
                "other_variant": "holds aggregation=sdm"}[bad]
    assert last_line.startswith("error: ") and expected in last_line, done.stderr[-2000:]
    assert "Traceback" not in done.stderr and "Epoch 0" not in done.stdout


def test_fine_tuning_starts_from_the_weights_of_a_checkpoint_of_the_same_network(sdm_run, compose_config):
    from mvsmamba.training.fit import build, starting_point

    last = sdm_run[3]
    cfg = compose_config("train", [*TINY, "aggregation=sdm", f"init_from={last}", "experiment=blendedmvs_finetune",
                                   "data=synthetic", "trainer=cpu"])
    assert cfg.model.optimizer.lr == 0.0005 and list(cfg.model.scheduler.milestone_epochs) == [6, 8, 10, 12]
    datamodule, model, trainer = build(cfg)
    starting_point(cfg, model, None)
    assert model.record["run"]["initialised_from"] == str(last)
    expected = load_network(last).state_dict()
    assert all(torch.equal(v, expected[k]) for k, v in model.net.state_dict().items())
    other = compose_config("train", [*TINY, f"init_from={last}"])  # the full network: not the sdm row's
    _, model, _ = build(other)
    with pytest.raises(CheckpointError, match=r"init_from=.* holds aggregation=sdm .*not the network this run "):
        starting_point(other, model, None)
