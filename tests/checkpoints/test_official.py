"""Official checkpoints: our network against the authors' own code, the round trip, native conversion, errors."""
from __future__ import annotations

import functools
import importlib.util
import json
from pathlib import Path

import lightning as L
import numpy
import pytest
import torch
from torch.utils.data import DataLoader

from mvsmamba.checkpoints import (
    CheckpointError,
    build_release_net,
    checkpoint_kind,
    convert_official,
    load_checkpoint_weights,
    load_official,
    to_official,
)
from mvsmamba.tools.checkpoints import main
from mvsmamba.training.module import MVSMambaModule
from mvsmamba.training.schedulers import warmup_multistep

FIXTURES = Path(__file__).resolve().parent / "fixtures"
#: measured agreement with the authors' code: about 4e-5 relative at worst, 7e-7 absolute on near-zero feature means
RTOL, ATOL = 1e-4, 1e-5
#: stages after the first choose their hypotheses around the previous winners; where float32 rounding flips a
#: near-tied winner (top-2 probability gaps go down to 1e-8 here) a few pixels differ, and only those may
MIN_AGREEING_PIXELS = 0.98


def _load_reference_maker():
    spec = importlib.util.spec_from_file_location("make_official_reference", FIXTURES / "make_official_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


reference = _load_reference_maker()


@pytest.fixture(scope="module")
def fixture() -> dict:
    return json.loads((FIXTURES / "official_reference.json").read_text())


@pytest.fixture(scope="module")
def official_state(fixture) -> dict[str, torch.Tensor]:
    """The authors' state dict with the fixture's seeded weights (their names)."""
    return reference.seeded_state_dict(fixture["state_dict"], seed=fixture["fill_seed"])


@pytest.fixture(scope="module")
def official_file(tmp_path_factory, official_state) -> Path:
    """An official checkpoint file as their train_dtu.py writes it."""
    path = tmp_path_factory.mktemp("official") / "finalmodel_9.ckpt"
    torch.save({"epoch": 9, "model": official_state, "optimizer": {"state": {}, "param_groups": []}}, path)
    return path


def _small_inputs():
    """3 views, 64 x 64 crop of the fixture's inputs."""
    imgs, proj_matrices, depth_values = reference.reference_inputs()
    return imgs[:, :3, :, :, :64], {k: v[:, :3] for k, v in proj_matrices.items()}, depth_values


def _close(actual: torch.Tensor, expected: torch.Tensor) -> torch.Tensor:
    return (actual - expected).abs() <= ATOL + RTOL * expected.abs()


def test_fixture_is_the_release_architecture(fixture):
    """The authors' network as built from their code: the paper's parameter count and our key layout."""
    assert fixture["num_parameters"] == 1_310_652
    ours = {k: list(v.shape) for k, v in to_official(build_release_net()).items()}
    assert ours == dict(map(tuple, fixture["state_dict"]))


def test_matches_the_authors_code(fixture, official_state):
    """Their weights in our network give their FPN features and stage-1 probability volume (float32 tolerance),
    and their depth and confidence at (almost) every pixel of the later stages."""
    expected = {k: torch.from_numpy(v) for k, v in numpy.load(FIXTURES / "official_reference.npz").items()}
    assert {k: list(v.shape) for k, v in expected.items()} == fixture["arrays"]
    net = load_official({"model": official_state, "epoch": 0})
    imgs, proj_matrices, depth_values = reference.reference_inputs()
    with torch.no_grad():
        outputs = net(imgs, proj_matrices, depth_values)
        features = net.feature(imgs)
    views = [{stage: f[:, v] for stage, f in features.items()} for v in range(imgs.shape[1])]
    actual = reference.summarise(outputs, views)
    assert set(actual) == set(expected)
    exact = [k for k in expected if k.startswith(("features/", "stage1/"))]
    for name in exact:
        close = _close(actual[name], expected[name])
        assert close.all(), f"{name}: off by {(actual[name] - expected[name]).abs().max().item():.3g}"
    for stage in ("stage2", "stage3", "stage4"):
        agree = _close(actual[f"{stage}/depth"], expected[f"{stage}/depth"]) & _close(
            actual[f"{stage}/max_probability"], expected[f"{stage}/max_probability"])
        assert agree.float().mean() >= MIN_AGREEING_PIXELS, f"{stage}: {agree.float().mean():.3f} of pixels agree"
        sums = actual[f"{stage}/probability_sum"], expected[f"{stage}/probability_sum"]
        assert torch.allclose(*sums, rtol=1e-2), stage  # a flipped pixel moves a sum by about 1/pixels


def test_round_trip_is_exact():
    """our net -> to_official -> load_official: the same weights bit for bit, the same probability volumes."""
    torch.manual_seed(3)
    net = build_release_net().eval()
    state = reference.seeded_state_dict([(k, list(v.shape)) for k, v in net.state_dict().items()], seed=7)
    net.load_state_dict(state)
    official = to_official(net)
    again = load_official({"model": {"module." + k: v for k, v in official.items()}})  # DataParallel prefix too
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), again.state_dict().values()))
    inputs = _small_inputs()
    with torch.no_grad():
        first, second = net(*inputs), again(*inputs)
    for stage in ("stage1", "stage2", "stage3", "stage4"):
        assert torch.equal(first[stage]["attn_weight"], second[stage]["attn_weight"]), stage


def test_converted_checkpoint_runs_in_lightning_test(tmp_path, official_file):
    """convert_official writes a checkpoint that trainer.test(ckpt_path=...) restores; predictions match."""
    native = convert_official(official_file, tmp_path / "native.ckpt")
    checkpoint = torch.load(native, weights_only=True)  # plain types only
    assert checkpoint_kind(checkpoint)[0] == "native"
    assert checkpoint["epoch"] == 9
    assert checkpoint["mvsmamba"]["network"]["aggregation"]["sdm_token_layout"] == "authors"

    module = MVSMambaModule(build_release_net())
    imgs, proj_matrices, depth_values = _small_inputs()
    batch = {"imgs": imgs[0], "proj_matrices": {k: v[0] for k, v in proj_matrices.items()},
             "depth_values": depth_values[0]}
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False)
    trainer.test(module, dataloaders=DataLoader([batch], batch_size=1), ckpt_path=str(native), verbose=False)
    expected = load_official(official_file)
    assert all(torch.equal(a, b) for a, b in zip(expected.state_dict().values(), module.net.state_dict().values()))
    module.eval()
    with torch.no_grad():
        assert torch.equal(module.net(imgs, proj_matrices, depth_values)["depth"],
                           expected(imgs, proj_matrices, depth_values)["depth"])


def test_converted_checkpoint_rebuilds_the_release_network_from_its_record(tmp_path, official_file, compose_config):
    """src/eval.py with no override builds what the converted checkpoint records (the authors' SDM layout) and takes
    its state dict strictly; so does load_network, with no config at all."""
    import hydra

    from mvsmamba.checkpoints import load_network, network_of
    from mvsmamba.checkpoints.records import apply_to_config

    native = convert_official(official_file, tmp_path / "native.ckpt")
    checkpoint = torch.load(native, weights_only=True)
    cfg = compose_config("eval", [f"ckpt_path={native}"])
    apply_to_config(cfg, network_of(checkpoint), [], str(native))
    module = hydra.utils.instantiate(cfg.model)
    assert module.net.feature.aggregation.sdm.token_layout == "authors"
    module.load_state_dict(checkpoint["state_dict"], strict=True)
    net = load_network(native)
    expected = load_official(official_file)
    assert not net.training and net.feature.aggregation.sdm.token_layout == "authors"
    assert all(torch.equal(a, b) for a, b in zip(expected.state_dict().values(), net.state_dict().values()))


def test_load_checkpoint_weights_both_formats(tmp_path, official_file):
    """ckpt_format=official sets the SDM token layout of a paper-layout model; native restores it from the file."""
    expected = load_official(official_file).state_dict()
    for ckpt_format, path in (("official", official_file),
                              ("native", convert_official(official_file, tmp_path / "native.ckpt"))):
        module = MVSMambaModule(build_release_net())
        module.net.feature.aggregation.sdm.token_layout = "paper"
        load_checkpoint_weights(module, path, ckpt_format=ckpt_format)
        assert module.net.feature.aggregation.sdm.token_layout == "authors", ckpt_format
        assert all(torch.equal(a, b) for a, b in zip(expected.values(), module.net.state_dict().values()))
    with pytest.raises(CheckpointError, match="ckpt_format=official"):
        load_checkpoint_weights(build_release_net(), official_file, ckpt_format="native")
    with pytest.raises(ValueError, match="ckpt_format must be one of"):
        load_checkpoint_weights(build_release_net(), official_file, ckpt_format="authors")


def test_official_weights_refuse_a_differently_configured_network(official_file):
    net = build_release_net()
    net.feature.aggregation.dm["0"].dynamic = False
    with pytest.raises(CheckpointError, match=r"dynamic=False \(release: True\)"):
        load_checkpoint_weights(net, official_file, ckpt_format="official")


def test_truncated_file(tmp_path, official_file):
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(official_file.read_bytes()[: official_file.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated.ckpt is not a PyTorch checkpoint: it is a truncated or damaged"):
        load_official(truncated)
    with pytest.raises(FileNotFoundError):
        load_official(tmp_path / "absent.ckpt")


def test_missing_and_mis_shaped_keys_are_named(official_state):
    state = dict(official_state)
    for key in ("reg.3.prob.bias", "reg.3.prob.weight", "feature.out4.weight"):
        del state[key]
    state["feature.inner1.bias"] = torch.zeros(32)
    with pytest.raises(CheckpointError) as error:
        load_official({"model": state})
    message = str(error.value)
    assert "missing keys 3 (" in message and "reg.3.prob.bias" in message and "feature.out4.weight" in message
    assert "feature.inner1.bias (32,) vs (64,)" in message
    assert "of the same aggregation modules (dm.0, sdm) in another configuration" in message


def test_wrong_architecture_is_recognised(official_state):
    without_mamba = {k: v for k, v in official_state.items() if "_mamba." not in k}
    with pytest.raises(CheckpointError, match=r"missing keys 88 .*with no aggregation modules \(aggregation=none\), "
                                              r"where the configured network has dm.0, sdm"):
        load_official({"model": without_mamba, "epoch": 1})
    other = {"model": {"encoder.layer.weight": torch.zeros(3, 3)}}
    with pytest.raises(CheckpointError, match=r"not an official MVSMamba checkpoint.*another network"):
        load_official(other)
    with_extra = dict(official_state, **{"feature.cross_mamba.layers.4.norm.weight": torch.ones(64)})
    with pytest.raises(CheckpointError, match=r"unknown keys 1 \(feature.aggregation.dm.0.layers.4.norm.weight\)"):
        load_official({"model": with_extra})


def test_native_checkpoint_passed_as_official(tmp_path, official_file):
    native = convert_official(official_file, tmp_path / "native.ckpt")
    with pytest.raises(CheckpointError, match="Lightning checkpoint of this project.*ckpt_format=native"):
        load_official(native)


def test_training_checkpoint_of_ours(tmp_path, official_state):
    """A Lightning checkpoint with pickled objects (Hydra partials in hyper_parameters, as older training runs wrote)
    loads as native only; passed as official it is refused without being unpickled, and the message says what it is."""
    module = MVSMambaModule(load_official({"model": official_state}))
    partials = {"scheduler": functools.partial(warmup_multistep, milestone_epochs=[10, 12, 14])}
    path = tmp_path / "last.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": partials, "epoch": 3,
                "global_step": 10, "pytorch-lightning_version": L.__version__}, path)
    with pytest.raises(CheckpointError, match="Lightning checkpoint; of this project: ckpt_format=native"):
        load_official(path)
    with pytest.raises(CheckpointError, match="holds objects besides tensors"):
        load_checkpoint_weights(build_release_net(), path, ckpt_format="official")
    net = build_release_net()
    load_checkpoint_weights(net, path, ckpt_format="native")
    assert all(torch.equal(a, b) for a, b in zip(module.net.state_dict().values(), net.state_dict().values()))


def test_command_line(tmp_path, official_file, capsys):
    native = tmp_path / "out" / "native.ckpt"
    assert main(["convert", str(official_file), str(native)]) == 0
    assert main(["inspect", str(official_file)]) == 0
    official_report = capsys.readouterr().out
    assert "kind: official" in official_report and "parameters: 1,310,652" in official_report
    assert "epoch: 9" in official_report
    assert main(["inspect", str(native)]) == 0
    native_report = capsys.readouterr().out
    assert "kind: native" in native_report and "parameters: 1,310,652" in native_report
    assert "converted_from: official" in native_report
    broken = tmp_path / "broken.ckpt"
    broken.write_bytes(b"not a checkpoint")
    assert main(["inspect", str(broken)]) == 1
    assert "error:" in capsys.readouterr().out
