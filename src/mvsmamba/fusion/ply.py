"""Point-cloud PLY files: a coloured binary writer, a reader of binary (either endianness) and ASCII vertex data,
and the JSON sidecar ``{ply}.json`` that records which fusion produced a cloud.

The reader returns every vertex property, so DTU's ``stl{NNN}_total.ply`` (x y z plus extra properties) and
Tanks-and-Temples ground truth read the same way as our own clouds. Errors name the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mvsmamba.utils.atomic import atomic_path
from mvsmamba.data.io import MVSDataError

__all__ = ["PointCloud", "read_ply", "write_ply", "sidecar_path", "read_sidecar", "write_sidecar"]

PathLike = str | Path

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_ENDIAN = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "<"}


@dataclass
class PointCloud:
    """``points`` (N, 3) float64 in scene units (mm on DTU), ``colors`` (N, 3) uint8 or None, and every other
    vertex property by name (``properties``)."""

    points: np.ndarray
    colors: np.ndarray | None = None
    properties: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)


@dataclass
class _Element:
    name: str
    count: int
    properties: list[tuple[str, str]]  # (name, numpy type); list properties have type "list"


def _parse_header(f, path: Path) -> tuple[str, list[_Element]]:
    if f.readline().strip() != b"ply":
        raise MVSDataError(f"{path}: not a PLY file (no 'ply' magic line)")
    fmt, elements = None, []
    for line_no in range(2, 10_000):
        raw = f.readline()
        if not raw:
            raise MVSDataError(f"{path}: PLY header has no 'end_header'")
        words = raw.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append(_Element(words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) >= 3:
            if words[1] == "list":
                elements[-1].properties.append((words[-1], "list"))
            elif words[1] in _PLY_TYPES:
                elements[-1].properties.append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise MVSDataError(f"{path}: unknown PLY property type {words[1]!r} on header line {line_no}")
        else:
            raise MVSDataError(f"{path}: cannot parse PLY header line {line_no}: {raw!r}")
    if fmt not in _ENDIAN:
        raise MVSDataError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements


def read_ply(path: PathLike) -> PointCloud:
    """Read the ``vertex`` element of a PLY file (binary little/big endian or ASCII).

    Elements before ``vertex`` must have fixed-size rows (no list properties); faces after it are ignored.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: point cloud not found")
    with path.open("rb") as f:
        fmt, elements = _parse_header(f, path)
        names = [e.name for e in elements]
        if "vertex" not in names:
            raise MVSDataError(f"{path}: PLY file has no 'vertex' element")
        before = elements[:names.index("vertex")]
        vertex = elements[names.index("vertex")]
        if any(t == "list" for e in before + [vertex] for _, t in e.properties):
            raise MVSDataError(f"{path}: list properties in or before the vertex element are not supported")
        if fmt == "ascii":
            data = _read_ascii(f, sum(e.count for e in before), vertex, path)
        else:
            dtype = np.dtype([(n, _ENDIAN[fmt] + t) for n, t in vertex.properties])
            f.seek(sum(e.count * np.dtype([(n, t) for n, t in e.properties]).itemsize for e in before), 1)
            buf = f.read(vertex.count * dtype.itemsize)
            if len(buf) < vertex.count * dtype.itemsize:
                raise MVSDataError(f"{path}: truncated PLY: header announces {vertex.count} vertices "
                                   f"({vertex.count * dtype.itemsize} bytes), the file holds {len(buf)} bytes")
            data = np.frombuffer(buf, dtype=dtype)
    missing = [c for c in "xyz" if c not in data.dtype.names]
    if missing:
        raise MVSDataError(f"{path}: PLY vertices have no {', '.join(missing)} property")
    points = np.stack([data[c] for c in "xyz"], axis=1).astype(np.float64)
    colors = None
    if all(c in data.dtype.names for c in ("red", "green", "blue")):
        colors = np.stack([data[c] for c in ("red", "green", "blue")], axis=1).astype(np.uint8)
    extra = {n: np.asarray(data[n]) for n in data.dtype.names if n not in ("x", "y", "z", "red", "green", "blue")}
    return PointCloud(points, colors, extra)


def _read_ascii(f, skip_lines: int, vertex: _Element, path: Path) -> np.ndarray:
    for _ in range(skip_lines):
        f.readline()
    lines = [f.readline() for _ in range(vertex.count)]
    try:
        table = np.loadtxt(lines, ndmin=2, dtype=np.float64) if vertex.count else np.zeros((0, len(vertex.properties)))
    except ValueError as err:
        raise MVSDataError(f"{path}: cannot parse ASCII PLY vertices: {err}") from None
    if table.shape != (vertex.count, len(vertex.properties)):
        raise MVSDataError(f"{path}: expected {vertex.count} ASCII vertices of {len(vertex.properties)} values, "
                           f"got an array of shape {table.shape}")
    data = np.empty(vertex.count, dtype=[(n, t) for n, t in vertex.properties])
    for k, (name, _) in enumerate(vertex.properties):
        data[name] = table[:, k]
    return data


def write_ply(path: PathLike, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write ``points`` (N, 3) as float32 x y z and ``colors`` (N, 3) uint8 red green blue (optional) to a binary
    little-endian PLY file; returns the path."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: points must be (N, 3), got {points.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != points.shape:
            raise ValueError(f"{path}: colors must be (N, 3) like the points, got {colors.shape}")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(len(points), dtype=fields)
    for k, c in enumerate("xyz"):
        vertices[c] = points[:, k]
    if colors is not None:
        for k, c in enumerate(("red", "green", "blue")):
            vertices[c] = colors[:, k]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property {'float' if t == '<f4' else 'uchar'} {n}" for n, t in fields]
    header.append("end_header")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vertices.tobytes())
    return path


# --------------------------------------------------------------------------------------------- sidecar


def sidecar_path(ply: PathLike) -> Path:
    """``fused.ply`` -> ``fused.ply.json``."""
    ply = Path(ply)
    return ply.with_name(ply.name + ".json")


def write_sidecar(ply: PathLike, record: dict) -> Path:
    """Write ``record`` (the fusion method, thresholds, inputs) as JSON next to ``ply``."""
    path = sidecar_path(ply)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=1, sort_keys=True, default=str) + "\n")
    return path


def read_sidecar(ply: PathLike) -> dict | None:
    """The sidecar record of ``ply``, or None when it has none (a cloud fused elsewhere)."""
    path = sidecar_path(ply)
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as err:
        raise MVSDataError(f"{path}: garbled fusion sidecar: {err}") from None
