"""Every data config runs through the entry points' tasks on a written layout: training data sets train and test
with depth metrics, test-only data sets (no ground truth) give predictions and timing."""
import math

import numpy as np
import pytest

from mvsmamba.data import read_pair_file
from mvsmamba.synthetic import generate_dtu_like
from mvsmamba.synthetic.blendedmvs_layout import write_blendedmvs_layout
from mvsmamba.synthetic.colmap_layout import write_colmap_model
from mvsmamba.synthetic.eval_layouts import write_eval_layout
from mvsmamba.training.evaluate import evaluate
from mvsmamba.training.fit import train

QUIET = ["data.num_workers=0", "~callbacks.rich_progress_bar", "trainer.enable_progress_bar=false",
         "aggregation=dm_sdm"]
TRAIN_QUIET = [*QUIET, "~logger.csv", "~callbacks.lr_monitor"]
SHORT = ["trainer.max_epochs=1", "trainer.limit_train_batches=2", "trainer.limit_val_batches=1",
         "trainer.limit_test_batches=1", "data.batch_size=1", "data.n_views=3"]
BMVS = ["5a0271884e62597cdee0d0eb", "5a3ca9cb270f0e3f14d0eddb"]


def _assert_depth_metrics(results, split):
    assert {"mae", "rmse", "prec_1mm", "prec_2mm", "prec_4mm"} <= set(results[split])
    assert all(math.isfinite(v) for v in results[split].values()) and results[split]["mae"] > 0


def test_blendedmvs_trains_and_tests(compose_config, tmp_path):
    root = write_blendedmvs_layout(tmp_path / "bmvs", BMVS, (64, 128), n_views=5, seed=1)
    results = train(compose_config("train", [
        "data=blendedmvs", f"data.root={root}", f"data.train_scans=[{BMVS[0]}]", f"data.val_scans=[{BMVS[1]}]",
        f"data.test_scans=[{BMVS[1]}]", "data.options.image_size=[64,128]", *TRAIN_QUIET, *SHORT]))
    _assert_depth_metrics(results, "val")
    _assert_depth_metrics(results, "test")


def test_dtu_raw_trains_high_resolution_crops_and_tests(compose_config, tmp_path):
    root = generate_dtu_like(tmp_path / "dtu", scans=["scan1", "scan2"], image_size=(64, 64), n_views=8,
                                lights=1, raw_images=True)
    results = train(compose_config("train", [
        "data=dtu_raw", f"data.root={root}", "data.train_scans=[scan1]", "data.val_scans=[scan2]",
        "data.test_scans=[scan2]", "data.options.lights=[0]", "data.options.raw_crop=[128,128]", *TRAIN_QUIET, *SHORT]))
    _assert_depth_metrics(results, "test")


@pytest.mark.parametrize("kind", ["eth3d", "colmap"])
def test_test_only_sets_predict_through_the_eval_task(compose_config, tmp_path, kind):
    if kind == "eth3d":
        root = write_eval_layout(tmp_path / kind, ["courtyard"], (128, 192), n_views=5, kind="eth3d")
        data, scan = [f"data.root={root}", "data.test_scans=[courtyard]", "data.options.image_size=[128,192]"], "courtyard"
    else:
        write_colmap_model(tmp_path / kind, n_views=5, image_size=(128, 192), seed=1)
        data, scan = [f"data.root={tmp_path / kind}", "data.options.max_size=192"], kind  # "." is named after its folder
    cfg = compose_config("eval", [f"data={kind}", *data, "data.n_views=3", "data.eval_n_views=3", "ckpt_path=null",
                                  "trainer.limit_test_batches=2", "eval.fuse=false", *QUIET])
    assert evaluate(cfg) == {}  # no ground truth: no depth metrics, and no error
    folder = tmp_path / "out" / "predictions" / scan
    stems = ["00000000", "00000001"] if kind == "eth3d" else ["view_000", "view_001"]  # COLMAP: the photos' stems
    assert sorted(p.name for p in (folder / "depth_est").glob("*.pfm")) == [f"{stem}.pfm" for stem in stems]
    assert (folder / "confidence" / f"{stems[1]}_stage1.pfm").is_file() and (folder / "images" / f"{stems[0]}.jpg").is_file()
    pairs = read_pair_file(folder / "pair.txt")  # restricted to the views written
    assert [ref for ref, _ in pairs] == [0, 1] and all(s in (0, 1) for _, sources in pairs for s, _ in sources)


def test_eval_writes_maps_fuses_them_and_a_rerun_skips_what_is_written(compose_config, tmp_path, monkeypatch):
    import json

    from mvsmamba.data.io import read_cam_file, read_pfm

    root = write_eval_layout(tmp_path / "dtu_test", ["scan1"], (128, 192), n_views=5, kind="dtu_test")
    overrides = ["data=dtu_test", f"data.root={root}", "data.test_scans=[scan1]", "data.options.max_size=[128,192]",
                 "data.n_views=3", "ckpt_path=null", f"eval.output_dir={tmp_path / 'eval'}", *QUIET,
                 # untrained weights: a lenient filter so that the cloud is not empty
                 "fusion=standard", "fusion.min_sources=1", "fusion.confidence_threshold=0.0",
                 "fusion.max_relative_diff=0.5", "fusion.max_dist=20"]
    pytest.importorskip("tensorboard")
    logged = []
    from mvsmamba.training import evaluate as evaluation  # where the evaluation calls it

    real = evaluation.log_point_cloud
    monkeypatch.setattr(evaluation, "log_point_cloud", lambda *a, **k: logged.append(real(*a, **k)))
    evaluate(compose_config("eval", [*overrides, "logger=tensorboard"]))
    assert logged == [1]  # the fused cloud went to TensorBoard as a 3D object
    folder = tmp_path / "eval" / "predictions" / "scan1"
    depth = read_pfm(folder / "depth_est" / "00000002.pfm")
    cam = read_cam_file(folder / "cams" / "00000002_cam.txt")
    assert depth.shape == (128, 192) and cam.intrinsic[0, 2] < 192  # K at the depth map's resolution
    # the authors' test range: the last of np.arange(425, ..., 2.5 * 1.06) over 192 hypotheses
    assert np.isfinite(depth).all() and (cam.depth_min, cam.depth_max) == pytest.approx((425.0, 931.15), abs=0.01)
    assert (folder / "depth_est" / "00000002.png").is_file()
    record = json.loads((tmp_path / "out" / "results.json").read_text())
    assert record["fusion"]["scan1"]["points"] > 0 and record["fusion"]["scan1"]["fusion"]["method"] == "standard"
    ply = tmp_path / "eval" / "points" / "scan1.ply"
    assert ply.is_file() and json.loads(ply.with_suffix(".ply.json").read_text())["fusion"]["min_sources"] == 1
    before = (folder / "depth_est" / "00000002.pfm").stat().st_mtime_ns
    evaluate(compose_config("eval", overrides))  # everything is written: no view runs again, fusion does
    assert (folder / "depth_est" / "00000002.pfm").stat().st_mtime_ns == before
    evaluate(compose_config("eval", [*overrides, "eval.overwrite=true"]))
    assert (folder / "depth_est" / "00000002.pfm").stat().st_mtime_ns > before
