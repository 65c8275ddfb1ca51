"""Property-based checks (hypothesis): malformed camera and pair files are rejected naming the file and line, or read
back exactly, never read silently wrong; every scan table visits every pixel the same number of times and merge
undoes scan; the selective-scan backends agree with the recurrence on random shapes."""
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mvsmamba.data.io import Camera, MVSDataError, read_cam_file, read_pair_file, write_cam_file, write_pair_file
from mvsmamba.models.aggregation.scans import (PEER_PAIR_SCANS, SINGLE_DIRECTIONS, SUBGRID_TABLES, merge,
                                               pair_directions, scan, scan_indices)
from mvsmamba.ssm import selective_scan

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


SCAN_TABLES = st.one_of(
    st.builds(lambda i, ref, dyn, table: pair_directions(i, reference_first=ref, dynamic=dyn, subgrid_table=table),
              st.integers(0, 9), st.booleans(), st.booleans(), st.sampled_from(sorted(SUBGRID_TABLES))),
    st.sampled_from([(name, directions) for name, directions in PEER_PAIR_SCANS.items()]).map(lambda x: x[1]),
)


@settings(max_examples=80, deadline=None)
@given(directions=SCAN_TABLES, h=st.integers(1, 9).map(lambda x: 2 * x), w=st.integers(1, 9).map(lambda x: 2 * x),
       channels=st.integers(1, 4))
def test_pair_scans_visit_every_pixel_equally_often_and_merge_undoes_them(directions, h, w, channels):
    indices = scan_indices(h, w, directions)
    tokens = 2 * h * w
    visits = torch.bincount(indices.flatten(), minlength=tokens)
    assert visits.min() == visits.max() >= 1  # 1: each pixel once per direction set; VMamba: 4 times
    x = torch.randn(2, tokens, channels)
    torch.testing.assert_close(merge(scan(x, indices), indices, tokens), x * visits[0], rtol=0, atol=0)


@settings(max_examples=30, deadline=None)
@given(h=st.integers(1, 9).map(lambda x: 2 * x), w=st.integers(1, 9).map(lambda x: 2 * x))
def test_single_view_scans_visit_every_pixel_equally_often(h, w):
    indices = scan_indices(h, w, SINGLE_DIRECTIONS)
    visits = torch.bincount(indices.flatten(), minlength=h * w)
    assert visits.min() == visits.max() >= 1
    x = torch.randn(1, h * w, 3)
    torch.testing.assert_close(merge(scan(x, indices), indices, h * w), x * visits[0], rtol=0, atol=0)


def _recurrence(u, delta, A, B, C, D):
    """h_t = exp(delta_t A) h_{t-1} + delta_t B_t u_t, y_t = C_t h_t + D u_t, step by step in float64."""
    batch, dim, length = u.shape
    groups = B.shape[1]
    B = B.repeat_interleave(dim // groups, 1)
    C = C.repeat_interleave(dim // groups, 1)
    h = torch.zeros(batch, dim, A.shape[1], dtype=torch.float64)
    ys = []
    for t in range(length):
        h = torch.exp(delta[..., t, None] * A) * h + (delta[..., t] * u[..., t])[..., None] * B[..., t]
        ys.append((h * C[..., t]).sum(-1) + D * u[..., t])
    return torch.stack(ys, -1)


@settings(max_examples=25, deadline=None)
@given(batch=st.integers(1, 2), groups=st.sampled_from([1, 2]), per_group=st.integers(1, 3),
       length=st.integers(1, 70), state=st.integers(1, 5), seed=st.integers(0, 2**16))
def test_every_scan_backend_matches_the_recurrence_on_random_shapes(batch, groups, per_group, length, state, seed):
    g = torch.Generator().manual_seed(seed)
    dim = groups * per_group
    u = torch.randn(batch, dim, length, generator=g)
    delta = torch.rand(batch, dim, length, generator=g) * 0.5
    A = -torch.rand(dim, state, generator=g) - 0.1
    B, C = torch.randn(batch, groups, state, length, generator=g), torch.randn(batch, groups, state, length, generator=g)
    D = torch.randn(dim, generator=g)
    expected = _recurrence(*(t.double() for t in (u, delta, A, B, C, D)))
    for backend in ("reference", "chunked", "cpu"):
        y = selective_scan(u, delta, A, B, C, D, backend=backend)
        torch.testing.assert_close(y.double(), expected, rtol=1e-4, atol=1e-4, msg=backend)
