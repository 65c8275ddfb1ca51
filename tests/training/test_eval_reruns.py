"""An evaluation rerun into the same folder reuses only the views the same producer (weights, network, data
options) wrote, and its metrics cover every view of the split, whether computed now or reused; an evaluation that
keeps no point writes its metrics and no empty cloud."""
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mvsmamba.data import MVSDataError
from mvsmamba.training.evaluate import evaluate

ROOT = Path(__file__).resolve().parents[2]
#: an untrained network (seeded) on the tiny synthetic test scan: 12 views in 6 batches
EVAL = ["debug=tiny", "ckpt_path=null", "eval.fuse=false", "~callbacks.efficiency"]


def predictions(folder: Path) -> Path:
    return folder / "predictions" / "scan2"


def test_a_killed_evaluation_resumes_to_the_uninterrupted_metrics(tmp_path, compose_config, entry_point):
    reference = evaluate(compose_config("eval", [*EVAL, f"eval.output_dir={tmp_path / 'whole'}"]))
    assert reference["test"]["mae"] > 0
    stop = random.randrange(5)  # the batch after which the run is killed
    marker, folder = tmp_path / "parked", tmp_path / "killed"
    args = [sys.executable, str(ROOT / "src" / "eval.py"), *EVAL, f"paths.root_dir={tmp_path}",
            f"eval.output_dir={folder}", "+callbacks.park._target_=helpers.signal_gate.ParkAfterTestBatch",
            f"+callbacks.park.batch={stop}", f"+callbacks.park.marker={marker}"]
    env = {"PYTHONPATH": f"{ROOT / 'src'}:{ROOT / 'tests'}"}
    process = subprocess.Popen(args, cwd=ROOT, env={**__import__("os").environ, **env}, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    while not marker.exists():
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()[0][-3000:]
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=60)
    written = len(list((predictions(folder) / "depth_est").glob("*.json")))
    assert written == 2 * stop, f"killed after batch {stop}"  # the parked batch was computed, not written
    done = entry_point("eval", *EVAL, f"paths.root_dir={tmp_path}", f"eval.output_dir={folder}",
                       f"hydra.run.dir={tmp_path / 'rerun'}")
    assert done.returncode == 0, done.stderr[-3000:]
    if written:
        assert f"{written} of 12 views already written" in done.stdout + done.stderr
    assert json.loads((tmp_path / "rerun" / "results.json").read_text())["metrics"]["test"] == reference["test"]
    # every view written: nothing is recomputed, and the metrics are still those of the whole split
    again = evaluate(compose_config("eval", [*EVAL, f"eval.output_dir={folder}"]))
    assert again == {"test": reference["test"]}


def test_a_rerun_with_other_weights_never_reuses_the_maps(tmp_path, compose_config):
    folder = tmp_path / "shared"
    evaluate(compose_config("eval", [*EVAL, f"eval.output_dir={folder}"]))
    depth = predictions(folder) / "depth_est" / "00000003.pfm"
    before = depth.read_bytes()
    other = compose_config("eval", [*EVAL, "seed=1", f"eval.output_dir={folder}"])  # other initial weights
    with pytest.raises(MVSDataError, match=r"holds predictions of another producer \(differs in: weights\); "
                                           r"reusing them would mix runs.*eval.overwrite=true"):
        evaluate(other)
    assert depth.read_bytes() == before
    results = evaluate(compose_config("eval", [*EVAL, "seed=1", f"eval.output_dir={folder}", "eval.overwrite=true"]))
    assert depth.read_bytes() != before and results["test"]["mae"] > 0
    # other data options change the maps too: another test view count
    with pytest.raises(MVSDataError, match=r"differs in: data"):
        evaluate(compose_config("eval", [*EVAL, "seed=1", "eval.n_views=2", f"eval.output_dir={folder}"]))


def test_a_deleted_picture_is_redone_and_an_empty_fusion_writes_metrics_and_no_cloud(tmp_path, compose_config):
    folder = tmp_path / "eval"
    overrides = ["debug=tiny", "ckpt_path=null", f"eval.output_dir={folder}", "fusion.confidence_threshold=1.1"]
    first = evaluate(compose_config("eval", overrides))
    record = json.loads((tmp_path / "out" / "results.json").read_text())
    assert record["metrics"]["test"] == first["test"]
    assert record["fusion"]["scan2"]["points"] == 0 and record["fusion"]["scan2"]["ply"] is None
    assert not list((folder / "points").glob("*.ply"))  # no cloud that looks like a result
    picture = predictions(folder) / "depth_est" / "00000004.png"
    picture.unlink()
    assert evaluate(compose_config("eval", overrides)) == first
    assert picture.is_file()


def test_an_empty_fusion_names_the_setting_that_emptied_it(tmp_path):
    from mvsmamba.data.io import write_pair_file
    from mvsmamba.fusion.dynamic import DynamicFusion
    from mvsmamba.fusion.standard import StandardFusion
    from mvsmamba.training.point_clouds import empty_fusion_hint as _empty_fusion_hint

    pair = tmp_path / "pair.txt"
    write_pair_file(pair, [(0, [(1, 1.0), (2, 0.5)]), (1, [(0, 1.0), (2, 0.5)]), (2, [(0, 1.0), (1, 0.5)])])
    # three photos: two sources per view can never make five agree
    assert _empty_fusion_hint(StandardFusion(min_sources=5), pair).endswith("pass fusion.min_sources=2 (or fewer)")
    assert "confidence_threshold" in _empty_fusion_hint(StandardFusion(min_sources=2), pair)
    # the dynamic fusion's fewest sources are its first level
    assert _empty_fusion_hint(DynamicFusion(first_level=3), pair).endswith("pass fusion.first_level=2 (or fewer)")
    assert "confidence_threshold" in _empty_fusion_hint(DynamicFusion(), pair)


def test_results_record_each_scene_the_same_whether_maps_are_written_or_not(tmp_path, compose_config):
    two_scans = [*EVAL, "data.test_scans=[scan1,scan2]"]
    evaluate(compose_config("eval", [*two_scans, f"eval.output_dir={tmp_path / 'maps'}"]))
    written = json.loads((tmp_path / "out" / "results.json").read_text())
    evaluate(compose_config("eval", [*two_scans, "eval.outputs=false"]))  # the same output folder: read first
    plain = json.loads((tmp_path / "out" / "results.json").read_text())
    scenes = written["scenes"]["test"]
    assert list(scenes) == ["scan1", "scan2"] and all(s["views"] == 12 for s in scenes.values())
    assert all(0 < s["ranking_top50_over_all"] and s["ranking_ause"] >= 0 for s in scenes.values())  # within itself
    for scan, values in scenes.items():
        assert values == pytest.approx(plain["scenes"]["test"][scan], rel=1e-5)
    pooled = sum(s["mae"] * s["pixels"] for s in scenes.values()) / sum(s["pixels"] for s in scenes.values())
    assert written["metrics"]["test"]["mae"] == pytest.approx(pooled, rel=1e-6)
    assert scenes["scan1"]["mae"] != pytest.approx(scenes["scan2"]["mae"], rel=1e-3)


def test_metric_tables_in_a_log_file_keep_every_digit_and_scene_name(capsys):
    from mvsmamba.training.tables import print_metrics, print_scene_metrics

    metrics = {"mae": 1234.5678, "rmse": 2345.6789, "prec_1mm": 3.25, "prec_2mm": 6.5, "prec_4mm": 12.75,
               "rel_mae": 30.971, "prec_1pct": 8.521, "prec_2pct": 15.823}
    print_metrics({"test": metrics}, "depth metrics")
    print_scene_metrics({"heldout_0012": {**metrics, "views": 8, "pixels": 196608},
                         "heldout_0013": {**metrics, "views": 8, "pixels": 262144}})
    out = capsys.readouterr().out  # captured: no terminal, as under SLURM or nohup
    assert "…" not in out
    assert all(text in out for text in ("1234.568", "2345.679", "heldout_0012", "heldout_0013", "262144"))
    print_scene_metrics({"heldout_0012": {**metrics, "views": 8, "pixels": 196608}})  # one scene: the split's
    assert capsys.readouterr().out == ""


def test_a_photo_folders_cache_place_and_sfm_threads_do_not_make_another_producer(tmp_path, compose_config):
    from types import SimpleNamespace

    import torch

    from mvsmamba.training.evaluate import _producer

    model = SimpleNamespace(net=torch.nn.Linear(2, 1))
    base = ["data=photos", f"data.root={tmp_path}", "ckpt_path=null"]
    ours = _producer(compose_config("eval", base), model)
    assert ours == _producer(compose_config("eval", [*base, "data.options.sfm.num_threads=1",
                                                     f"data.options.fallback_cache_dir={tmp_path / 'x'}"]), model)
    assert ours != _producer(compose_config("eval", [*base, "data.options.max_size=320"]), model)
