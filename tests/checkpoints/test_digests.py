"""Every checkpoint the platform writes carries a digest of its content, and every way of reading one checks it:
a file with 4 KiB zeroed in its middle (which torch still loads, with other weights) is refused by load_network,
eval.py, train.py ckpt_path= and init_from=, and inspect, each naming the file in one line; a copy keeps its
digest; a file from elsewhere loads with a one-line note that it has none."""
import logging
import shutil

import pytest
import torch

from mvsmamba.checkpoints import CheckpointError, load_checkpoint_weights, load_network, read_checkpoint
from mvsmamba.tools.checkpoints import main as checkpoints_command
from mvsmamba.checkpoints.digest import DIGEST_KEY, content_sha256, stamp
from mvsmamba.models.mvsmamba import depth_parameters
from mvsmamba.training.evaluate import evaluate
from mvsmamba.training.fit import train

TINY = ["debug=tiny"]
ZEROED = 4096


@pytest.fixture(scope="module")
def damaged(tiny_run, tmp_path_factory):
    """The run's last.ckpt with 4 KiB zeroed in the middle of the file."""
    data = bytearray(tiny_run[2].read_bytes())
    middle = len(data) // 2
    assert any(data[middle:middle + ZEROED])  # the bytes zeroed were not zeros already
    data[middle:middle + ZEROED] = bytes(ZEROED)
    path = tmp_path_factory.mktemp("damaged") / "last.ckpt"
    path.write_bytes(data)
    return path


def test_a_written_checkpoint_carries_the_digest_of_its_content(tiny_run):
    checkpoint = torch.load(tiny_run[2], weights_only=True)
    entry = checkpoint["mvsmamba"][DIGEST_KEY]
    without = {**checkpoint, "mvsmamba": {k: v for k, v in checkpoint["mvsmamba"].items() if k != DIGEST_KEY}}
    assert entry["sha256"] == content_sha256(without) and len(entry["sha256"]) == 64
    # the digest covers every part: one weight changed, one step counted more, one key less change it
    changed = {**without, "state_dict": dict(without["state_dict"])}
    name = next(iter(changed["state_dict"]))
    weight = changed["state_dict"][name] = changed["state_dict"][name].clone()
    weight.view(-1)[0] += 1
    assert content_sha256(changed) != entry["sha256"]
    assert content_sha256({**without, "global_step": without["global_step"] + 1}) != entry["sha256"]
    assert content_sha256({k: v for k, v in without.items() if k != "loops"}) != entry["sha256"]
    # stamping again (a slimmed or edited copy) replaces the digest with the new content's
    assert stamp(changed)["mvsmamba"][DIGEST_KEY]["sha256"] == content_sha256(changed)


def test_torch_still_loads_the_damaged_file_with_other_weights(tiny_run, damaged):
    good, bad = torch.load(tiny_run[2], weights_only=True), torch.load(damaged, weights_only=True)
    differing = [k for k, v in good["state_dict"].items() if not torch.equal(v, bad["state_dict"][k])]
    differing += [f"optimizer {i}" for i, (a, b) in enumerate(zip(good["optimizer_states"][0]["state"].values(),
                                                                  bad["optimizer_states"][0]["state"].values()))
                  if not all(torch.equal(a[n], b[n]) for n in a)]
    assert differing  # what the digest is there for: nothing else notices


def test_every_reader_refuses_the_damaged_file_naming_it(damaged, compose_config, capsys):
    import hydra

    message = rf"checkpoint {damaged} is damaged: its content digest does not match \(written .* UTC, expected "
    with pytest.raises(CheckpointError, match=message):
        load_network(damaged)
    module = hydra.utils.instantiate(compose_config("train", TINY).model)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint_weights(module, damaged)
    for key in ("ckpt_path", "init_from"):  # resuming, and starting from its weights, before any training
        with pytest.raises(CheckpointError, match=message):
            train(compose_config("train", [*TINY, f"{key}={damaged}"]))
    with pytest.raises(CheckpointError, match=message):  # eval.py (which prints it as one line, exit status 1)
        evaluate(compose_config("eval", [*TINY, f"ckpt_path={damaged}"]))
    assert checkpoints_command(["inspect", str(damaged)]) == 1
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed == [printed[-1]] and printed[-1].startswith(f"error: checkpoint {damaged} is damaged")


def test_a_copy_keeps_its_digest_and_inspect_shows_it(tiny_run, tmp_path, capsys):
    copy = tmp_path / "renamed.ckpt"
    shutil.copy(tiny_run[2], copy)
    assert depth_parameters(load_network(copy)) == 1_310_652  # its confidence head aside
    assert checkpoints_command(["inspect", str(copy)]) == 0
    sha = torch.load(copy, weights_only=True)["mvsmamba"][DIGEST_KEY]["sha256"]
    assert f"content digest: sha256 {sha[:16]}..., verified" in capsys.readouterr().out


def test_a_checkpoint_without_a_digest_loads_with_one_note(tiny_run, tmp_path, caplog, capsys):
    checkpoint = torch.load(tiny_run[2], weights_only=True)
    del checkpoint["mvsmamba"][DIGEST_KEY]  # as a checkpoint written before digests
    older = tmp_path / "older.ckpt"
    torch.save(checkpoint, older)
    with caplog.at_level(logging.INFO, logger="mvsmamba"):
        net = load_network(older)
    notes = [r.getMessage() for r in caplog.records if "content digest" in r.getMessage()]
    assert notes == [f"{older} has no content digest (written before digests, or elsewhere); not verified"]
    expected = load_network(tiny_run[2]).state_dict()
    assert all(torch.equal(v, expected[k]) for k, v in net.state_dict().items())
    assert checkpoints_command(["inspect", str(older)]) == 0
    assert "content digest: none (written before digests, or elsewhere); not verified" in capsys.readouterr().out


def test_the_shipped_checkpoint_is_vouched_for_by_its_sidecar(caplog):
    from mvsmamba.pretrained import recorded_checkpoint

    with caplog.at_level(logging.INFO, logger="mvsmamba"):
        read_checkpoint(recorded_checkpoint())
    assert not [r for r in caplog.records if "not verified" in r.getMessage()]
