"""Round trips and error messages of the MVSNet file readers/writers."""

import struct

import numpy as np
import pytest

from mvsmamba.data.io import (
    Camera,
    MVSDataError,
    read_cam_file,
    read_image,
    read_mask,
    read_pair_file,
    read_pfm,
    write_cam_file,
    write_image,
    write_pair_file,
    write_pfm,
)
from mvsmamba.data.sample import (
    build_proj_matrices,
    check_image_size,
    multiscale,
    stage_intrinsics,
)


def _one_line_naming(err: pytest.ExceptionInfo, name: str) -> None:
    message = str(err.value)
    assert "\n" not in message
    assert name in message


# --------------------------------------------------------------------------------------------- PFM


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
def test_pfm_round_trip_exact(tmp_path, little_endian, shape):
    data = np.random.default_rng(0).normal(500, 100, size=shape).astype(np.float32)
    data.flat[0] = np.float32(np.pi)
    path = tmp_path / "d.pfm"
    write_pfm(path, data, little_endian=little_endian)
    back = read_pfm(path)
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(back, data)


def test_pfm_rows_are_stored_bottom_up(tmp_path):
    data = np.arange(6, dtype=np.float32).reshape(2, 3)  # top row 0 1 2, bottom row 3 4 5
    path = tmp_path / "d.pfm"
    write_pfm(path, data)
    raw = path.read_bytes()
    assert raw.startswith(b"Pf\n3 2\n-1\n")
    floats = struct.unpack("<6f", raw[len(b"Pf\n3 2\n-1\n"):])
    assert floats == (3, 4, 5, 0, 1, 2)
    # A hand-made big-endian file reads top row first too.
    (tmp_path / "be.pfm").write_bytes(b"Pf\n3 2\n1.0\n" + struct.pack(">6f", 3, 4, 5, 0, 1, 2))
    np.testing.assert_array_equal(read_pfm(tmp_path / "be.pfm"), data)


def test_pfm_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pfm"):
        read_pfm(tmp_path / "missing.pfm")
    bad = tmp_path / "bad.pfm"
    bad.write_bytes(b"P6\n3 2\n-1\n")
    with pytest.raises(MVSDataError) as err:
        read_pfm(bad)
    _one_line_naming(err, "bad.pfm")
    short = tmp_path / "short.pfm"
    short.write_bytes(b"Pf\n3 2\n-1\n" + b"\0" * 8)
    with pytest.raises(MVSDataError, match="truncated") as err:
        read_pfm(short)
    _one_line_naming(err, "short.pfm")


# ------------------------------------------------------------------------------------------ cam.txt


def _camera(four_numbers: bool = False) -> Camera:
    rng = np.random.default_rng(1)
    E = np.eye(4)
    E[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    E[:3, 3] = rng.normal(0, 300, 3)
    K = np.array([[361.54125, 0.0, 82.900625], [0.0, 360.3975, 66.383875], [0.0, 0.0, 1.0]])
    extra = {"depth_num": 192, "depth_max": 933.8} if four_numbers else {}
    return Camera(E, K, 425.0, 2.5, **extra)


@pytest.mark.parametrize("four_numbers", [False, True])
def test_cam_round_trip_exact(tmp_path, four_numbers):
    cam = _camera(four_numbers)
    path = tmp_path / "00000003_cam.txt"
    write_cam_file(path, cam)
    back = read_cam_file(path)
    np.testing.assert_array_equal(back.extrinsic, cam.extrinsic)
    np.testing.assert_array_equal(back.intrinsic, cam.intrinsic)
    assert (back.depth_min, back.depth_interval, back.depth_num, back.depth_max) == (
        cam.depth_min, cam.depth_interval, cam.depth_num, cam.depth_max)
    lines = path.read_text().splitlines()
    assert lines[0] == "extrinsic" and lines[5] == "" and lines[6] == "intrinsic" and lines[10] == ""


MVSNET_CAM = """extrinsic
0.970263 0.00747983 0.241939 -191.02
-0.0147429 0.999493 0.0282234 3.28832
-0.241605 -0.030951 0.969881 22.5401
0.0 0.0 0.0 1.0

intrinsic
361.54125 0.0 82.900625
0.0 360.3975 66.383875
0.0 0.0 1.0

425.0 2.5
"""


def test_cam_reads_mvsnet_file(tmp_path):
    path = tmp_path / "00000000_cam.txt"
    path.write_text(MVSNET_CAM)
    cam = read_cam_file(path)
    assert cam.extrinsic[0, 3] == -191.02 and cam.intrinsic[1, 2] == 66.383875
    assert (cam.depth_min, cam.depth_interval, cam.depth_num, cam.depth_max) == (425.0, 2.5, None, None)


@pytest.mark.parametrize("edit, expected", [
    (lambda t: t.replace("-0.0147429 0.999493 0.0282234 3.28832", "-0.0147429 0.999493 0.0282234"),
     "expected 4x4 extrinsic on lines 2-5, got 3 numbers on line 3"),
    (lambda t: t.replace("0.0 360.3975 66.383875", "0.0 abc 66.383875"), "expected a number on line 9"),
    (lambda t: t.replace("intrinsic", "intrinsics"), "no 'intrinsic' line"),
    (lambda t: t.replace("425.0 2.5", "425.0 2.5 192"), "expected 2 or 4 numbers on depth line 12, got 3"),
    (lambda t: t.replace("425.0 2.5\n", ""), "no depth line"),
    (lambda t: t.split("intrinsic")[0] + "intrinsic\n361.5 0 82.9\n", "expected 3x3 intrinsic on lines 8-10"),
])
def test_cam_malformed_one_line_error(tmp_path, edit, expected):
    path = tmp_path / "00000003_cam.txt"
    path.write_text(edit(MVSNET_CAM))
    with pytest.raises(MVSDataError) as err:
        read_cam_file(path)
    _one_line_naming(err, "00000003_cam.txt")
    assert expected in str(err.value)


def test_cam_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="00000009_cam.txt"):
        read_cam_file(tmp_path / "00000009_cam.txt")


# ----------------------------------------------------------------------------------------- pair.txt


def test_pair_round_trip_exact(tmp_path):
    pairs = [(0, [(10, 2346.41), (1, 2036.53), (9, 1243.0 / 3)]), (1, [(0, 1.0)]), (2, [])]
    path = tmp_path / "pair.txt"
    write_pair_file(path, pairs)
    assert read_pair_file(path) == pairs
    assert path.read_text().splitlines()[:2] == ["3", "0"]


@pytest.mark.parametrize("text, expected", [
    ("2\n0\n1 1 5.0\n", "line 1 announces 2 views, so 5 lines, but the file has 3"),
    ("1\n0\n2 1 5.0 2\n", "line 3 announces 2 source views, so 5 numbers, got 4"),
    ("1\nzero\n1 1 5.0\n", "expected a reference view id (an integer) on line 2"),
    ("1\n0\n1 x 5.0\n", "expected a source view id (an integer) on line 3"),
    ("1\n0\n1 1 high\n", "expected a number on line 3"),
    ("", "empty pair file"),
])
def test_pair_malformed_one_line_error(tmp_path, text, expected):
    path = tmp_path / "pair.txt"
    path.write_text(text)
    with pytest.raises(MVSDataError) as err:
        read_pair_file(path)
    _one_line_naming(err, "pair.txt")
    assert expected in str(err.value)


# ------------------------------------------------------------------------------------------- images


def test_image_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, size=(6, 8, 3)).astype(np.float32) / 255
    write_image(tmp_path / "a.png", img)
    back = read_image(tmp_path / "a.png")
    assert back.dtype == np.float32 and back.shape == (6, 8, 3)
    np.testing.assert_allclose(back, img, atol=1e-7)
    # Channels are RGB: a pure red pixel stays red.
    red = np.zeros((2, 2, 3), np.float32)
    red[..., 0] = 1
    write_image(tmp_path / "red.png", red)
    np.testing.assert_array_equal(read_image(tmp_path / "red.png")[0, 0], [1, 0, 0])


def test_grey_image_and_mask(tmp_path):
    grey = np.array([[0, 10, 11, 255]], dtype=np.uint8)
    write_image(tmp_path / "m.png", grey)
    np.testing.assert_array_equal(read_mask(tmp_path / "m.png"), [[False, False, True, True]])
    assert read_image(tmp_path / "m.png").shape == (1, 4, 3)


def test_image_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.png"):
        read_image(tmp_path / "nope.png")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(MVSDataError) as err:
        read_image(tmp_path / "junk.png")
    _one_line_naming(err, "junk.png")


# ------------------------------------------------------------------------------ samples and registry


def test_stage_intrinsics_and_proj_matrices():
    K = np.array([[1446.0, 0.0, 331.5], [0.0, 1441.5, 265.5], [0.0, 0.0, 1.0]])
    stages = stage_intrinsics(K)
    for name, s in {"stage1": 1 / 8, "stage2": 1 / 4, "stage3": 1 / 2, "stage4": 1.0}.items():
        np.testing.assert_allclose(stages[name][:2], K[:2] * s)
        np.testing.assert_array_equal(stages[name][2], [0, 0, 1])
    E = np.tile(np.eye(4), (3, 1, 1))
    E[:, :3, 3] = [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    proj = build_proj_matrices(E, np.tile(K, (3, 1, 1)))
    assert set(proj) == {"stage1", "stage2", "stage3", "stage4"}
    for name, p in proj.items():
        assert p.shape == (3, 2, 4, 4) and p.dtype.is_floating_point and p.dtype.itemsize == 4
        np.testing.assert_allclose(p[:, 0].numpy(), E)
        np.testing.assert_allclose(p[:, 1, :3, :3].numpy(), np.tile(stages[name], (3, 1, 1)), rtol=1e-6)
        np.testing.assert_array_equal(p[:, 1, 3].numpy(), np.tile([0, 0, 0, 1], (3, 1)))
        np.testing.assert_array_equal(p[:, 1, :3, 3].numpy(), 0)


def test_multiscale_matches_cv2_nearest():
    import cv2

    x = np.random.default_rng(3).random((64, 128)).astype(np.float32)
    ms = multiscale(x)
    assert {k: v.shape for k, v in ms.items()} == {"stage1": (8, 16), "stage2": (16, 32), "stage3": (32, 64),
                                                   "stage4": (64, 128)}
    np.testing.assert_array_equal(ms["stage1"], cv2.resize(x, (16, 8), interpolation=cv2.INTER_NEAREST))
    np.testing.assert_array_equal(ms["stage2"], x[::4, ::4])
    np.testing.assert_array_equal(ms["stage4"], x)


def test_check_image_size():
    check_image_size(512, 640, "x.png")
    with pytest.raises(MVSDataError, match="multiple of 64") as err:
        check_image_size(500, 640, "Rectified/scan1_train/rect_001_0_r5000.png")
    _one_line_naming(err, "rect_001_0_r5000.png")
