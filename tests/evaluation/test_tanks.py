"""Tanks-and-Temples F-score: held to the official toolbox's numbers on synthetic scenes (with and without ICP, a
cloud in its own frame with its cameras), clouds against themselves and shifted copies, crop and alignment files,
and one line for each bad input."""
import json
from pathlib import Path

import numpy as np
import pytest
from helpers.tanks_scenes import CASES, box_grid, rotation, write_case, write_log, write_scene

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.tanks import TAU, evaluate_scene, read_alignment, read_crop
from mvsmamba.tools.tanks import SCENES, main
from mvsmamba.evaluation.trajectory import align_trajectory, read_log, read_mapping
from mvsmamba.fusion.ply import read_ply, write_ply

TAU_BARN = TAU["Barn"]  # 0.01
TOOLBOX = json.loads((Path(__file__).parent / "fixtures" / "tanks_toolbox.json").read_text())
SQUARE = [[-0.1, -0.1, 0.0], [0.6, -0.1, 0.0], [0.6, 0.5, 0.0], [-0.1, 0.5, 0.0]]  # around box_grid's box


@pytest.fixture(scope="module")
def gt():
    return box_grid()


def evaluate(tmp_path, gt, pred, icp=False, trans=np.eye(4)):
    write_scene(tmp_path / "gt", "Barn", gt, SQUARE, (-0.1, 0.3), trans)
    write_ply(tmp_path / "pred.ply", pred)
    return evaluate_scene(tmp_path / "pred.ply", tmp_path / "gt", "Barn", icp=icp)


@pytest.mark.parametrize("name", list(CASES))
def test_scores_equal_the_official_toolbox(tmp_path, name):
    """F, P, R and the final alignment of the toolbox (trajectory step, its three ICP rounds, EvaluateHisto) on the
    same files; the ICP cases differ on the earlier loop (which stopped on an RMSE change), the own-frame case needs
    the trajectory step, the grid case is the one an earlier test held to F > 99 (the toolbox gives 88.86)."""
    paths = write_case(tmp_path, name)
    expected = TOOLBOX["cases"][name]
    for cloud, path in (("pred", paths["pred"]), ("gt", paths["gt_dir"] / f"{paths['scene']}.ply")):
        points = read_ply(path).points
        assert (len(points), points.sum()) == pytest.approx(tuple(expected["inputs"][cloud].values()), rel=1e-12), \
            f"the {cloud} cloud of {name} is not the one the toolbox scored: tests/helpers/tanks_scenes.py changed"
    cameras = {"trajectory": paths["traj"]} if paths["traj"] else {}
    for mode in ("no_icp", "icp"):
        result = evaluate_scene(paths["pred"], paths["gt_dir"], paths["scene"], icp=mode == "icp", **cameras)
        for key in ("precision", "recall", "fscore"):
            assert result[key] == pytest.approx(expected[mode][key], abs=1e-9), (mode, key)
        np.testing.assert_allclose(result["alignment"], expected[mode]["alignment"], rtol=0, atol=1e-9)


def test_crop_keeps_the_boundary_points_open3d_keeps(tmp_path):
    # open3d counts an edge point on the polygon's right and top sides (and both axis bounds) as inside
    boundary = TOOLBOX["crop_boundary"]
    (tmp_path / "crop.json").write_text(json.dumps(boundary["crop"]))
    crop = read_crop(tmp_path / "crop.json")
    assert crop.contains(np.array(boundary["points"])).tolist() == boundary["inside"]


def test_icp_gains_what_the_toolbox_gains():
    # the toolbox's own numbers: ICP recovers a 0.5 degree turn and a 2 % scale, and cannot remove outliers
    cases = TOOLBOX["cases"]
    assert cases["rotated_half_degree"]["icp"]["fscore"] > cases["rotated_half_degree"]["no_icp"]["fscore"] + 40
    assert cases["scaled_2_percent"]["icp"]["fscore"] > cases["scaled_2_percent"]["no_icp"]["fscore"]
    outliers = cases["outliers_20_percent"]["icp"]
    assert outliers["precision"] < 90 < outliers["recall"]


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


def test_alignment_file_and_crop_are_applied(tmp_path, gt):
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]], [1.0, -2.0, 0.5]
    colmap_frame = (gt - T[:3, 3]) @ T[:3, :3]  # T maps it back onto the GT
    assert evaluate(tmp_path, gt, colmap_frame, trans=T)["fscore"] == pytest.approx(100.0)
    junk = np.random.default_rng(0).uniform([0, 0, 0.5], [0.4, 0.3, 0.8], (5000, 3))  # above axis_max
    assert evaluate(tmp_path, gt, np.concatenate([gt, junk]))["precision"] == pytest.approx(100.0)
    crop = read_crop(tmp_path / "gt" / "Barn.json")
    inside = crop.contains(np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0], [0.0, 0.0, 0.35], [0.59, 0.49, 0.29]]))
    assert inside.tolist() == [True, False, False, True]


def test_bad_files_are_named(tmp_path, gt):
    root = write_scene(tmp_path / "gt", "Barn", gt, SQUARE, (-0.1, 0.3))
    (root / "Barn_trans.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(MVSDataError, match="Barn_trans.txt"):
        read_alignment(root / "Barn_trans.txt")
    (root / "Barn.json").write_text(json.dumps({"axis_min": 0}))
    with pytest.raises(MVSDataError, match="Barn.json"):
        read_crop(root / "Barn.json")
    write_ply(tmp_path / "p.ply", gt)
    with pytest.raises(ValueError, match="tau"):
        evaluate_scene(tmp_path / "p.ply", root, "Family")


def cli_error(*argv):
    """The one-line message (and exit status 1) of a CLI run that must fail."""
    with pytest.raises(SystemExit) as stop:
        main([str(a) for a in argv])
    message = stop.value.code
    assert isinstance(message, str) and message.startswith("error: ") and "\n" not in message, message
    return message  # a string code: Python prints it to stderr and exits with status 1


@pytest.fixture()
def scene(tmp_path, gt):
    """A Barn scene in tmp_path/data/Barn and a good reconstruction of it; returns the CLI's first arguments."""
    write_scene(tmp_path / "data" / "Barn", "Barn", gt, SQUARE, (-0.1, 0.3))
    write_ply(tmp_path / "Barn.ply", gt)
    return ["--pred", tmp_path / "Barn.ply", "--gt-dir", tmp_path / "data", "--scene", "Barn", "--no-icp"]


def test_cli(scene, capsys):
    main([str(a) for a in scene])
    assert "F-score 100.00 %" in capsys.readouterr().out


def test_the_cli_names_the_scenes_with_a_tau():
    assert SCENES == tuple(TAU)  # mvsmamba-tanks --help lists them without importing SciPy


def test_bad_clouds_and_tau_are_one_line(tmp_path, scene, gt):
    pred = tmp_path / "bad.ply"
    args = scene[2:]
    write_ply(pred, np.zeros((0, 3)))
    assert "no finite point" in cli_error("--pred", pred, *args)
    write_ply(pred, np.full((10, 3), np.nan))
    assert "no finite point" in cli_error("--pred", pred, *args)
    write_ply(pred, gt + 5.0)  # a cloud in its own frame, given without its cameras
    message = cli_error("--pred", pred, *args)
    assert "no point lies inside the crop" in message and "(--traj)" in message
    for tau in ("0", "-0.01", "nan", "inf"):
        assert "tau must be a positive distance" in cli_error(*scene, "--tau", tau)
    assert "reconstruction not found" in cli_error("--pred", tmp_path / "none.ply", *args)


def test_empty_ground_truth_is_one_line(tmp_path, scene, gt):
    gt_ply = tmp_path / "data" / "Barn" / "Barn.ply"
    write_ply(gt_ply, gt + [0.0, 0.0, 1.0])  # all above the crop
    assert "no ground-truth point lies inside the crop" in cli_error(*scene)
    write_ply(gt_ply, np.zeros((0, 3)))
    assert "Barn.ply: the ground truth has no finite point" in cli_error(*scene)


def test_missing_files_are_named_before_the_ground_truth_is_read(tmp_path, scene):
    root = tmp_path / "data" / "Barn"
    (root / "Barn.ply").write_text("not a ply")  # never read: the missing files are found first
    (root / "Barn.json").unlink()
    (root / "Barn_trans.txt").unlink()
    message = cli_error(*scene)
    assert f"create {root / 'Barn.json'}, {root / 'Barn_trans.txt'}" in message
    (root / "Barn.json").write_text("{}")
    np.savetxt(root / "Barn_trans.txt", np.eye(4))
    # with --traj the reference cameras are needed too, and the trajectory itself
    assert f"create {root / 'Barn_COLMAP_SfM.log'}" in cli_error(*scene, "--traj", tmp_path / "Barn.ply")
    assert "none.log: camera trajectory (.log) not found" in cli_error(*scene, "--traj", tmp_path / "none.log")
    assert "ground-truth folder not found" in cli_error(*scene[:2], "--gt-dir", tmp_path / "nowhere", "--scene",
                                                        "Barn")


def test_trajectories_that_do_not_pair_are_one_line(tmp_path, scene):
    root = tmp_path / "data" / "Barn"
    poses = np.tile(np.eye(4), (8, 1, 1))
    poses[:, :3, 3] = np.random.default_rng(0).normal(size=(8, 3))
    write_log(root / "Barn_COLMAP_SfM.log", poses)
    write_log(tmp_path / "cams.log", poses[:7])
    assert "the trajectory has 7 cameras, the reference 8" in cli_error(*scene, "--traj", tmp_path / "cams.log")
    (tmp_path / "cams.log").write_text("0 0 1\n1 0 0 0\n")
    assert "cams.log: a .log trajectory is blocks of 5 lines" in cli_error(*scene, "--traj", tmp_path / "cams.log")


def test_a_video_trajectory_is_reduced_to_the_reference_frames(tmp_path):
    # 1700 video frames, of which the reference has 40 (1-based frame numbers in the mapping); 3 of them wrong
    rng = np.random.default_rng(3)
    frames = np.sort(rng.choice(1700, 40, replace=False))
    reference = np.tile(np.eye(4), (40, 1, 1))
    reference[:, :3, 3] = rng.uniform(-2, 2, (40, 3))
    gt_trans = np.diag([2.0, 2.0, 2.0, 1.0])
    gt_trans[:3, 3] = [0.5, 0.0, -1.0]
    own = np.eye(4)
    own[:3, :3], own[:3, 3] = 0.5 * rotation(40.0, (1.0, 0.0, 1.0)), [3.0, -1.0, 2.0]  # reconstruction's frame
    video = np.tile(np.eye(4), (1700, 1, 1))
    video[:, :3, 3] = rng.uniform(-9, 9, (1700, 3))
    video[frames, :3, 3] = reference[:, :3, 3] @ own[:3, :3].T + own[:3, 3]
    video[frames[[2, 11, 29]], :3, 3] += 1.0
    (tmp_path / "map.txt").write_text("40\n1700\n" + "".join(f"{i} {f + 1}\n" for i, f in enumerate(frames)))
    write_log(tmp_path / "video.log", video)
    poses = read_log(tmp_path / "video.log")
    found = align_trajectory(poses, reference, gt_trans, read_mapping(tmp_path / "map.txt"))
    np.testing.assert_allclose(found, gt_trans @ np.linalg.inv(own), atol=1e-9)
    with pytest.raises(MVSDataError, match="1700 cameras needs the frame mapping"):
        align_trajectory(poses, reference, gt_trans)
