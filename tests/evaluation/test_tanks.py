"""Tanks-and-Temples F-score: clouds against themselves, shifted and misaligned copies, crop and alignment files."""
import json

import numpy as np
import pytest

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.tanks import (
    TAU,
    evaluate_scene,
    main,
    read_alignment,
    read_crop,
)
from mvsmamba.fusion.ply import write_ply

TAU_BARN = TAU["Barn"]  # 0.01


def box_surface(size=(0.4, 0.3, 0.2), step=0.0025):
    """Points (N, 3) on the six faces of a box with a corner at the origin, ``step`` apart (metres)."""
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu, gv = np.meshgrid(np.arange(0, size[u] + 1e-9, step), np.arange(0, size[v] + 1e-9, step))
        for level in (0.0, size[axis]):
            face = np.zeros((gu.size, 3))
            face[:, u], face[:, v], face[:, axis] = gu.ravel(), gv.ravel(), level
            faces.append(face)
    return np.unique(np.round(np.concatenate(faces), 9), axis=0)


def write_scene(root, gt, trans=np.eye(4), z_range=(-0.1, 0.3)):
    """GT ply, crop json (a square prism around the box along z) and _trans.txt of scene Barn."""
    root.mkdir(parents=True, exist_ok=True)
    write_ply(root / "Barn.ply", gt)
    polygon = [[-0.1, -0.1, 0.0], [0.6, -0.1, 0.0], [0.6, 0.5, 0.0], [-0.1, 0.5, 0.0]]
    (root / "Barn.json").write_text(json.dumps({
        "class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z", "axis_min": z_range[0],
        "axis_max": z_range[1], "bounding_polygon": polygon, "version_major": 1, "version_minor": 0}))
    np.savetxt(root / "Barn_trans.txt", trans)
    return root


def rotation_z(degrees):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def gt():
    return box_surface()


def evaluate(tmp_path, gt, pred, icp=False, **scene):
    write_scene(tmp_path / "gt", gt, **scene)
    write_ply(tmp_path / "pred.ply", pred)
    return evaluate_scene(tmp_path / "pred.ply", tmp_path / "gt", "Barn", icp=icp)


def test_a_cloud_against_itself_scores_100(tmp_path, gt):
    for icp in (False, True):
        r = evaluate(tmp_path, gt, gt, icp=icp)
        assert r["precision"] == r["recall"] == r["fscore"] == pytest.approx(100.0)
        assert r["tau"] == TAU_BARN


def test_shifted_copies_fall_as_expected(tmp_path):
    # two separate square patches 2.5 mm apart in-plane; move one by d along its normal
    xs = np.arange(0, 0.2 + 1e-9, 0.0025)
    x, y = np.meshgrid(xs, xs)
    patch = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    gt = np.concatenate([patch, patch + [0.0, 0.0, 0.1]])
    half = np.concatenate([patch, patch + [0.0, 0.0, 0.1 + 2 * TAU_BARN]])
    r = evaluate(tmp_path, gt, half)
    assert r["precision"] == pytest.approx(50.0, abs=0.5) and r["recall"] == pytest.approx(50.0, abs=0.5)
    assert r["fscore"] == pytest.approx(50.0, abs=0.5)
    near = evaluate(tmp_path, gt, gt + [0.0, 0.0, 0.5 * TAU_BARN])  # closer than tau: still everything
    assert near["fscore"] == pytest.approx(100.0)
    far = evaluate(tmp_path, gt, gt + [0.0, 0.0, 1.5 * TAU_BARN])
    assert far["fscore"] == 0.0


def test_icp_recovers_a_small_misalignment(tmp_path, gt):
    moved = (gt - gt.mean(0)) @ rotation_z(1.0).T + gt.mean(0) + [3 * TAU_BARN, -2 * TAU_BARN, TAU_BARN]
    assert evaluate(tmp_path, gt, moved, icp=False)["fscore"] < 50
    refined = evaluate(tmp_path, gt, moved, icp=True)
    assert refined["fscore"] > 99.0
    scaled = evaluate(tmp_path, gt, (gt - gt.mean(0)) * 1.03 + gt.mean(0), icp=True)  # the toolbox fits scale
    assert scaled["fscore"] > 99.0 and np.linalg.det(np.array(scaled["alignment"])[:3, :3]) ** (1 / 3) == \
        pytest.approx(1 / 1.03, rel=1e-3)


def test_alignment_file_and_crop_are_applied(tmp_path, gt):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation_z(30.0), [1.0, -2.0, 0.5]
    colmap_frame = (gt - T[:3, 3]) @ T[:3, :3]  # T maps it back onto the GT
    assert evaluate(tmp_path, gt, colmap_frame, trans=T)["fscore"] == pytest.approx(100.0)
    junk = np.random.default_rng(0).uniform([0, 0, 0.5], [0.4, 0.3, 0.8], (5000, 3))  # above axis_max
    assert evaluate(tmp_path, gt, np.concatenate([gt, junk]))["precision"] == pytest.approx(100.0)
    crop = read_crop(tmp_path / "gt" / "Barn.json")
    inside = crop.contains(np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0], [0.0, 0.0, 0.35], [0.59, 0.49, 0.29]]))
    assert inside.tolist() == [True, False, False, True]


def test_bad_files_are_named(tmp_path, gt):
    root = write_scene(tmp_path / "gt", gt)
    (root / "Barn_trans.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(MVSDataError, match="Barn_trans.txt"):
        read_alignment(root / "Barn_trans.txt")
    (root / "Barn.json").write_text(json.dumps({"axis_min": 0}))
    with pytest.raises(MVSDataError, match="Barn.json"):
        read_crop(root / "Barn.json")
    (root / "Barn.json").unlink()
    write_ply(tmp_path / "p.ply", gt)
    with pytest.raises(FileNotFoundError, match="Barn.json"):
        evaluate_scene(tmp_path / "p.ply", root, "Barn")
    with pytest.raises(ValueError, match="tau"):
        evaluate_scene(tmp_path / "p.ply", root, "Family")


def test_cli(tmp_path, gt, capsys):
    write_scene(tmp_path / "data" / "Barn", gt)
    write_ply(tmp_path / "Barn.ply", gt)
    main(["--pred", str(tmp_path / "Barn.ply"), "--gt-dir", str(tmp_path / "data"), "--scene", "Barn", "--no-icp"])
    assert "F-score 100.00 %" in capsys.readouterr().out
