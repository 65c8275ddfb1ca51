"""DTU evaluation on hand-built point sets with known distances, the downsampling, files and the synthetic GT."""
import csv
import math

import numpy as np
import pytest
import scipy.io
from scipy.spatial import cKDTree

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.dtu import (
    evaluate_scan,
    evaluate_scans,
    load_ground_truth,
    scan_number,
)
from mvsmamba.evaluation.pointcloud import greedy_downsample
from mvsmamba.fusion.ply import write_ply, write_sidecar
from mvsmamba.synthetic.dtu_eval_gt import write_dtu_eval_ground_truth
from mvsmamba.tools.dtu import main


def grid(step=0.5, size=20.0, z=0.0):
    """Points (N, 3) of a square grid in the plane z, from 0 to ``size`` mm."""
    xs = np.arange(0, size + 1e-9, step)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def write_gt(root, scan, stl, mask_fn=None, plane=(0.0, 0.0, 1.0, 1.0), res=1.0):
    """Official files of ``scan``: BB = [-10, 30]^2 x [-20, 20] mm; ObsMask all True unless mask_fn(centres)."""
    bb = np.array([[-10.0, -10.0, -20.0], [30.0, 30.0, 20.0]])
    shape = tuple(np.round((bb[1] - bb[0]) / res).astype(int) + 1)
    centres = bb[0] + res * np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1)
    mask = np.ones(shape, bool) if mask_fn is None else mask_fn(centres)
    (root / "ObsMask").mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(root / "ObsMask" / f"ObsMask{scan}_10.mat", {"ObsMask": mask, "BB": bb, "Res": [[res]]})
    scipy.io.savemat(root / "ObsMask" / f"Plane{scan}.mat", {"P": np.array(plane).reshape(4, 1)})
    write_ply(root / "Points" / "stl" / f"stl{scan:03d}_total.ply", stl)
    return root


def evaluate(tmp_path, pred, stl, **gt_kwargs):
    write_gt(tmp_path / "gt", 1, stl, **gt_kwargs)
    write_ply(tmp_path / "pred.ply", pred)
    return evaluate_scan(tmp_path / "pred.ply", tmp_path / "gt", "scan1")


def test_grid_shifted_by_1mm_scores_1mm(tmp_path):
    r = evaluate(tmp_path, grid() + [0, 0, 1.0], grid())
    assert r["acc"] == pytest.approx(1.0, abs=1e-6) and r["comp"] == pytest.approx(1.0, abs=1e-6)
    assert r["overall"] == pytest.approx(1.0, abs=1e-6) and r["points_downsampled"] == len(grid())
    half = evaluate(tmp_path, grid() + [0.25, 0, 0], grid())  # in-plane by half the 0.5 mm spacing
    assert half["acc"] == pytest.approx(0.25, abs=1e-6) and half["comp"] == pytest.approx(0.25, abs=1e-6)


def test_distances_of_20mm_and_more_are_dropped(tmp_path):
    far = grid(step=2.0) + [0, 0, 25.0]  # far above the table, still inside BB - 60 ... BB + 120
    r = evaluate(tmp_path, np.concatenate([grid() + [0, 0, 1.0], far]), grid())
    assert r["acc"] == pytest.approx(1.0, abs=1e-6)
    missing = evaluate(tmp_path, grid(size=10.0) + [0, 0, 1.0], grid())  # half of the GT has no prediction
    assert missing["comp"] > 1.0  # far parts count up to 20 mm
    beyond = evaluate(tmp_path, grid(size=10.0), grid(size=10.0) + [0, 0, 21.0])
    assert math.isnan(beyond["acc"]) and math.isnan(beyond["comp"])  # every distance is >= 20 mm


def test_points_outside_the_observation_mask_do_not_count_for_accuracy(tmp_path):
    # a 5 mm-off cluster of predictions over x > 12 mm, where the mask is False
    stray = grid(step=0.5, size=8.0) + [12.5, 0, 5.0]
    pred = np.concatenate([grid() + [0, 0, 1.0], stray])
    masked = evaluate(tmp_path, pred, grid(), mask_fn=lambda c: ~((c[..., 0] > 12.2) & (c[..., 2] > 2.5)))
    assert masked["acc"] == pytest.approx(1.0, abs=1e-6)
    unmasked = evaluate(tmp_path, pred, grid())
    assert unmasked["acc"] > 1.5


def test_stl_points_below_the_plane_do_not_count_for_completeness(tmp_path):
    below = grid(step=1.0, size=10.0, z=-10.0)  # 10 mm under the table, never predicted
    r = evaluate(tmp_path, grid() + [0, 0, 1.0], np.concatenate([grid(), below]), plane=(0, 0, 1.0, 5.0))
    assert r["comp"] == pytest.approx(1.0, abs=1e-6) and r["stl_above_plane"] == len(grid())
    counted = evaluate(tmp_path, grid() + [0, 0, 1.0], np.concatenate([grid(), below]), plane=(0, 0, 1.0, 15.0))
    assert counted["comp"] > 1.5


def test_downsampling_is_the_sequential_greedy_reduction():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 2.0, (3000, 3))
    kept = greedy_downsample(points, 0.2, seed=3)
    nearest = cKDTree(points[kept]).query(points[kept], k=2)[0][:, 1]
    assert nearest.min() > 0.2
    assert cKDTree(points[kept]).query(points)[0].max() <= 0.2  # every dropped point has a kept one near
    order = np.random.default_rng(3).permutation(len(points))
    neighbours = cKDTree(points).query_ball_point(points, 0.2)
    reference, removed = [], np.zeros(len(points), bool)
    for i in order:  # the MATLAB loop
        if not removed[i]:
            reference.append(i)
            removed[neighbours[i]] = True
    assert np.array_equal(kept, np.sort(reference))


def test_tables_csv_cli_and_fusion_record(tmp_path, capsys):
    for scan in (1, 4):
        write_gt(tmp_path / "gt", scan, grid())
        ply = write_ply(tmp_path / "out" / f"mvsnet{scan:03d}_l3.ply", grid() + [0, 0, 0.5 * scan])
        write_sidecar(ply, {"fusion": {"method": "dynamic", "confidence_threshold": 0.55}})
    rows = evaluate_scans(tmp_path / "out", tmp_path / "gt", [1, "scan4"])
    assert [r["scan"] for r in rows] == ["scan1", "scan4", "mean"]
    assert rows[-1]["acc"] == pytest.approx(1.25, abs=1e-6)
    assert rows[0]["fusion"] == "method=dynamic confidence_threshold=0.55" == rows[-1]["fusion"]
    with open(tmp_path / "out" / "dtu_eval.csv") as f:
        assert [r["scan"] for r in csv.DictReader(f)] == ["scan1", "scan4", "mean"]
    assert "| mean |" in (tmp_path / "out" / "dtu_eval.md").read_text()
    main(["--pred-dir", str(tmp_path / "out" / "mvsnet{scan:03d}_l3.ply"), "--dataset-dir", str(tmp_path / "gt"),
          "--scans", "4", "--output", str(tmp_path / "cli.csv")])
    assert "| scan4 | 2.0000 |" in capsys.readouterr().out and (tmp_path / "cli.csv").is_file()


def test_missing_and_garbled_files_are_named(tmp_path):
    root = write_gt(tmp_path / "gt", 1, grid())
    assert scan_number("scan001") == scan_number(1) == 1
    with pytest.raises(FileNotFoundError, match="ObsMask9_10.mat"):
        load_ground_truth(root, 9)
    (root / "ObsMask" / "Plane1.mat").write_bytes(b"MATLAB garbage")
    with pytest.raises(MVSDataError, match="Plane1.mat"):
        load_ground_truth(root, 1)
    scipy.io.savemat(root / "ObsMask" / "Plane1.mat", {"Q": np.zeros(4)})
    with pytest.raises(MVSDataError, match="Plane1.mat: no variable P"):
        load_ground_truth(root, 1)
    with pytest.raises(FileNotFoundError, match="no prediction of scan 1"):
        evaluate_scans(tmp_path / "empty", root, [1])


def test_an_empty_prediction_or_a_ground_truth_with_nan_points_is_an_error_naming_the_file(tmp_path):
    root = write_gt(tmp_path / "gt", 1, grid())
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    with pytest.raises(MVSDataError, match=r"empty.ply: the predicted cloud holds no points \(a fusion that kept "):
        evaluate_scan(tmp_path / "empty.ply", root, 1)
    write_ply(tmp_path / "pred.ply", grid())
    stl = grid()
    stl[[3, 8]] = np.nan
    write_gt(root, 1, stl)
    with pytest.raises(MVSDataError, match=r"stl001_total.ply: the ground-truth cloud holds 2 points with NaN/inf "
                                           r"coordinates \(the first is point 3\)"):
        evaluate_scan(tmp_path / "pred.ply", root, 1)


def test_synthetic_ground_truth_files(tmp_path):
    root = write_dtu_eval_ground_truth(tmp_path, ["scan2"], image_size=(32, 48), n_views=4, spacing_mm=1.0)
    gt = load_ground_truth(root, "scan2")
    assert len(gt.points) > 1000 and gt.obs_mask.dtype == bool and gt.bb.shape == (2, 3)
    assert cKDTree(gt.points).query(gt.points, k=2)[0][:, 1].min() > 1.0  # thinned to the spacing
    assert (gt.points @ gt.plane[:3] + gt.plane[3] > 0).all()  # the ground counts as above its plane
    cells = np.floor((gt.points - gt.bb[0]) / gt.res + 0.5).astype(int)
    assert gt.obs_mask[tuple(cells.T)].all() and gt.obs_mask.mean() < 0.5
