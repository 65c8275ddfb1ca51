"""PLY writer/reader round trip, other producers' files (ASCII, big endian, extra properties), errors, sidecar."""
import numpy as np
import pytest

from mvsmamba.data.io import MVSDataError
from mvsmamba.fusion.ply import (
    read_ply,
    read_sidecar,
    sidecar_path,
    write_ply,
    write_sidecar,
)


def test_binary_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    points = rng.normal(0, 300, (1000, 3)).astype(np.float32)
    colors = rng.integers(0, 256, (1000, 3), dtype=np.uint8)
    cloud = read_ply(write_ply(tmp_path / "a.ply", points, colors))
    assert np.array_equal(cloud.points, points.astype(np.float64))
    assert np.array_equal(cloud.colors, colors)
    assert (tmp_path / "a.ply").stat().st_size == len(points) * 15 + len((tmp_path / "a.ply").read_bytes().split(
        b"end_header\n")[0]) + len(b"end_header\n")
    empty = read_ply(write_ply(tmp_path / "e.ply", np.zeros((0, 3))))
    assert empty.points.shape == (0, 3) and empty.colors is None


def test_reads_ascii_and_big_endian_with_extra_properties(tmp_path):
    ascii_ply = tmp_path / "ascii.ply"
    ascii_ply.write_text("ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 2\nproperty float x\n"
                         "property float y\nproperty float z\nproperty float nx\nelement face 1\n"
                         "property list uchar int vertex_indices\nend_header\n1 2 3 0.5\n4 5 6 -1\n3 0 1 1\n")
    cloud = read_ply(ascii_ply)
    assert np.array_equal(cloud.points, [[1, 2, 3], [4, 5, 6]]) and cloud.colors is None
    assert np.array_equal(cloud.properties["nx"], [0.5, -1])

    # an stl-like file: x y z double, big endian, with extra per-vertex properties after the coordinates
    data = np.array([(1.0, 2.0, 3.0, 7, 0.25), (-1.0, 0.5, 9.0, 8, 0.5)],
                    dtype=[("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("red", "u1"), ("quality", ">f4")])
    header = ("ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
              "property double z\nproperty uchar red\nproperty float quality\nend_header\n")
    (tmp_path / "stl.ply").write_bytes(header.encode() + data.tobytes())
    cloud = read_ply(tmp_path / "stl.ply")
    assert np.array_equal(cloud.points, [[1, 2, 3], [-1, 0.5, 9]])
    assert np.array_equal(cloud.properties["quality"], [0.25, 0.5]) and cloud.colors is None


@pytest.mark.parametrize("content, message", [
    (b"not a ply\n", "no 'ply' magic"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\0" * 12, "truncated PLY"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n\0\0\0\0", "no y, z"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n", "no 'end_header'"),
])
def test_garbled_files_name_the_file(tmp_path, content, message):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(MVSDataError, match=message) as err:
        read_ply(path)
    assert str(path) in str(err.value)


def test_missing_file_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.ply"):
        read_ply(tmp_path / "nothing.ply")


def test_sidecar_round_trip(tmp_path):
    ply = write_ply(tmp_path / "fused.ply", np.zeros((1, 3)))
    assert read_sidecar(ply) is None
    write_sidecar(ply, {"fusion": {"method": "dynamic", "confidence_threshold": 0.55}})
    assert sidecar_path(ply).name == "fused.ply.json"
    assert read_sidecar(ply)["fusion"]["confidence_threshold"] == 0.55
    sidecar_path(ply).write_text("{not json")
    with pytest.raises(MVSDataError, match="fused.ply.json"):
        read_sidecar(ply)
