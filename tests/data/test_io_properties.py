"""Property-based checks (hypothesis) of the MVSNet file readers: a damaged camera or pair file is rejected naming
the file and line, or read back exactly, never read silently wrong."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mvsmamba.data.io import Camera, MVSDataError, read_cam_file, read_pair_file, write_cam_file, write_pair_file

FILES = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def damage_file(path, data, kinds, garbage, garble_rows=None) -> str:
    """Damage the text file ``path`` in one of ``kinds`` (drawn): drop a line, replace a token of a line (one of
    ``garble_rows``, default any) by a ``garbage`` string, drop a token, truncate, or leave it; returns the kind."""
    lines = path.read_text().splitlines()
    kind = data.draw(st.sampled_from(kinds))
    row = data.draw(st.sampled_from(garble_rows if kind == "garble" and garble_rows else range(len(lines))))
    tokens = lines[row].split() or [""]
    position = data.draw(st.integers(0, len(tokens) - 1))
    edits = {
        "drop_line": lambda: lines[:row] + lines[row + 1:],
        "garble": lambda: lines[:row] + [" ".join(tokens[:position] + [data.draw(st.sampled_from(garbage))]
                                                  + tokens[position + 1:])] + lines[row + 1:],
        "drop_token": lambda: lines[:row] + [" ".join(tokens[:position] + tokens[position + 1:])] + lines[row + 1:],
        "truncate": lambda: lines[:row],
        "none": lambda: lines,
    }
    path.write_text("\n".join(edits[kind]()) + "\n")
    return kind


@st.composite
def cameras(draw):
    rotation, _ = np.linalg.qr(np.array(draw(st.lists(finite, min_size=9, max_size=9))).reshape(3, 3) + 5 * np.eye(3))
    extrinsic = np.eye(4)
    extrinsic[:3, :3] = rotation
    extrinsic[:3, 3] = draw(st.lists(finite, min_size=3, max_size=3))
    f = draw(st.floats(10, 5000))
    intrinsic = np.array([[f, 0, draw(st.floats(1, 2000))], [0, f, draw(st.floats(1, 2000))], [0, 0, 1]])
    depth_min = draw(st.floats(0.01, 1000))
    four = draw(st.booleans())
    return Camera(extrinsic, intrinsic, depth_min, draw(st.floats(0.001, 10)), 192 if four else None,
                  depth_min + 100 if four else None)


def _same_camera(a: Camera, b: Camera) -> bool:
    return (np.array_equal(a.extrinsic, b.extrinsic) and np.array_equal(a.intrinsic, b.intrinsic)
            and (a.depth_min, a.depth_interval, a.depth_num, a.depth_max)
            == (b.depth_min, b.depth_interval, b.depth_num, b.depth_max))


@FILES
@given(camera=cameras(), data=st.data())
def test_a_damaged_camera_file_is_rejected_naming_it_or_reads_back_exactly(tmp_path, camera, data):
    path = tmp_path / "00000003_cam.txt"
    write_cam_file(path, camera)
    numeric = [i for i, line in enumerate(path.read_text().splitlines())
               if line.strip() and line.split()[0][0] in "-0123456789"]
    damage = damage_file(path, data, ("drop_line", "garble", "truncate", "none"), ["nan?", "1,5", "x", "--1"],
                         garble_rows=numeric)
    try:
        back = read_cam_file(path)
    except MVSDataError as error:
        assert str(path) in str(error)
        if damage == "garble":
            assert "line" in str(error)
        return
    # what parses must be exactly what was written (a dropped blank separator line is harmless)
    assert damage in ("none", "drop_line") and _same_camera(back, camera)


@FILES
@given(camera=cameras(), which=st.sampled_from(["zero_focal", "zero_row", "nan"]))
def test_a_camera_with_a_singular_or_non_finite_intrinsic_is_an_error(tmp_path, camera, which):
    K = camera.intrinsic.copy()
    if which == "zero_focal":
        K[0, 0] = 0
    elif which == "zero_row":
        K[1] = 0
    else:
        K[0, 2] = np.nan
    path = tmp_path / "00000000_cam.txt"
    write_cam_file(path, Camera(camera.extrinsic, K, camera.depth_min, camera.depth_interval))
    with pytest.raises(MVSDataError, match=str(path)):
        read_cam_file(path)


@st.composite
def pair_lists(draw):
    n = draw(st.integers(1, 6))
    return [(ref, [(s, draw(st.floats(0, 1e4))) for s in draw(st.lists(st.integers(0, 40), max_size=5))])
            for ref in range(n)]


@FILES
@given(pairs=pair_lists(), data=st.data())
def test_a_damaged_pair_file_is_rejected_naming_it_and_the_line_or_reads_back_exactly(tmp_path, pairs, data):
    path = tmp_path / "pair.txt"
    write_pair_file(path, pairs)
    damage = damage_file(path, data, ("drop_line", "garble", "drop_token", "none"), ["a", "1.5e", "-", "3x"])
    try:
        back = read_pair_file(path)
    except MVSDataError as error:
        assert str(path) in str(error) and ("line" in str(error) or "empty" in str(error))
        return
    assert back == pairs, damage  # never a different pair list
