"""The pretrained network the package ships: small, recorded, and equal to its record."""
import re
from pathlib import Path

import pytest

from mvsmamba import pretrained

ROOT = Path(__file__).resolve().parents[2]

shipped = pytest.mark.skipif(not (pretrained.FOLDER / f"{pretrained.NAME}.ckpt").is_file(),
                             reason="no pretrained checkpoint is shipped in this checkout")


@shipped
def test_shipped_checkpoint_is_small_and_its_record_complete():
    record = pretrained.sidecar()
    path = pretrained.checkpoint_path()
    assert path.stat().st_size == record["bytes"] <= 6 * 1024 * 1024
    # made by a committed pretraining recipe, from a clean commit
    recipe = re.match(r"python src/train\.py experiment=(pretrain_\w+)", record["command"])
    assert recipe and (ROOT / "conf" / "experiment" / f"{recipe.group(1)}.yaml").is_file(), record["command"]
    assert record["commit"] and not record["git_dirty"] and record["training"]["fit_time_s"] <= 3 * 3600
    for model in ("pretrained", "quickstart"):
        assert {"rel_mae", "prec_1pct", "prec_2pct"} <= set(record["transfer"][model])
    # it transfers better than the quickstart model on the held-out synthetic scenes
    assert record["transfer"]["pretrained"]["rel_mae"] < record["transfer"]["quickstart"]["rel_mae"]


@shipped
def test_load_returns_the_recorded_network_in_eval_mode():
    net = pretrained.load()  # raises unless the fixed sample's figures match the sidecar's
    assert not net.training


@shipped
def test_eval_takes_the_shipped_checkpoint(entry_point, tmp_path):
    done = entry_point("eval", "ckpt_path=pretrained", "data=synthetic_transfer", "eval.outputs=false",
                       "data.test_scans=${scene_names:heldout,1,12}", "data.train_scans=[]", "data.val_scans=[]",
                       f"paths.root_dir={tmp_path}",
                       f"paths.data_dir={tmp_path}/data", f"hydra.run.dir={tmp_path}/eval")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "synthetic_transfer.ckpt" in (tmp_path / "eval" / "results.json").read_text()


def test_the_name_pretrained_means_the_shipped_file_and_says_so_when_there_is_none():
    from mvsmamba.training.fit import shipped_checkpoint

    assert shipped_checkpoint("/runs/x/last.ckpt") == "/runs/x/last.ckpt" and shipped_checkpoint(None) is None
    if (pretrained.FOLDER / f"{pretrained.NAME}.ckpt").is_file():
        assert shipped_checkpoint("pretrained") == str(pretrained.checkpoint_path())
    else:
        with pytest.raises(FileNotFoundError, match="ships none; train one with .*experiment=pretrain_synthetic"):
            shipped_checkpoint("pretrained")


@shipped
def test_a_tool_that_rewrites_the_shipped_record_renews_its_sidecar(tmp_path):
    """After a record change in place (here: the fusion thresholds), the sidecar vouches for the new file again."""
    import shutil

    from mvsmamba.checkpoints import CheckpointError
    from mvsmamba.pretrained import checkpoint_path, recorded_checkpoint, renew_sidecar, sidecar, sidecar_path
    from mvsmamba.tools.fusion_thresholds import write_into

    for path in (checkpoint_path(), sidecar_path()):
        shutil.copy(path, tmp_path / path.name)
    fusion = {"confidence": "ranking", "thresholds": {"5": 0.5}, "kept": 0.01}
    write_into(checkpoint_path(tmp_path), fusion)
    with pytest.raises(CheckpointError, match="is not the file its sidecar"):
        recorded_checkpoint(tmp_path)
    renew_sidecar({"fusion": fusion}, tmp_path)
    assert recorded_checkpoint(tmp_path) == checkpoint_path(tmp_path)
    assert sidecar(tmp_path)["fusion"] == fusion and sidecar(tmp_path)["config"] == sidecar()["config"]
