"""Readers and writers of the MVSNet file formats: PFM, cam.txt, pair.txt, images.

This is the one implementation of each format in the project; every data-set parser calls these.
A malformed file raises :class:`MVSDataError` whose one-line message names the file and the problem;
a missing file raises :class:`FileNotFoundError` naming the path.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mvsmamba.utils.atomic import atomic_path

__all__ = [
    "MVSDataError",
    "Camera",
    "read_pfm",
    "read_depth_map",
    "write_pfm",
    "read_cam_file",
    "write_cam_file",
    "read_pair_file",
    "write_pair_file",
    "read_image",
    "write_image",
    "read_mask",
]

PathLike = str | Path
PairList = list[tuple[int, list[tuple[int, float]]]]


class MVSDataError(ValueError):
    """A data file or data-set folder that cannot be used; the message is one line naming the file."""


def _require_file(path: PathLike, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {what} not found")
    return path


def _float(token: str, path: Path, line_no: int) -> float:
    try:
        return float(token)
    except ValueError:
        raise MVSDataError(f"{path}: expected a number on line {line_no}, got {token!r}") from None


# --------------------------------------------------------------------------------------------- PFM

_PFM_DIMS = re.compile(rb"^\s*(\d+)\s+(\d+)\s*$")


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file -> float32 (H, W) for 'Pf' or (H, W, 3) for 'PF', top row first.

    PFM stores rows bottom-up and the byte order in the sign of the scale (negative = little endian).
    """
    path = _require_file(path, "PFM file")
    with open(path, "rb") as f:
        header = f.readline().rstrip()
        channels = {b"Pf": 1, b"PF": 3}.get(header)
        if channels is None:
            raise MVSDataError(f"{path}: not a PFM file (header {header[:16]!r}, expected 'Pf' or 'PF')")
        dims = _PFM_DIMS.match(f.readline())
        if dims is None:
            raise MVSDataError(f"{path}: malformed PFM size line (expected 'WIDTH HEIGHT')")
        width, height = int(dims.group(1)), int(dims.group(2))
        try:
            scale = float(f.readline())
        except ValueError:
            raise MVSDataError(f"{path}: malformed PFM scale line") from None
        if scale == 0:
            raise MVSDataError(f"{path}: PFM scale is 0 (its sign must give the byte order)")
        dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
        count = width * height * channels
        data = np.frombuffer(f.read(count * 4), dtype=dtype)
    if data.size != count:
        raise MVSDataError(f"{path}: PFM truncated, expected {count} floats for {width}x{height}x{channels}, "
                           f"got {data.size}")
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(data.reshape(shape)[::-1]).astype(np.float32, copy=False)


def read_depth_map(path: PathLike) -> np.ndarray:
    """A ground-truth depth map (PFM, (H, W) float32); NaN or inf anywhere is an error naming the first pixel."""
    depth = read_pfm(path)
    if depth.ndim != 2:
        raise MVSDataError(f"{path}: a depth map has one channel, this PFM has {depth.shape[2]}")
    if not np.isfinite(depth).all():
        row, col = np.argwhere(~np.isfinite(depth))[0]
        raise MVSDataError(f"{path}: depth map holds NaN/inf (first at row {row}, column {col})")
    return depth


def write_pfm(path: PathLike, data: np.ndarray, little_endian: bool = True) -> None:
    """Write float32 (H, W) or (H, W, 3) ``data`` (top row first) as PFM; reading it back is exact."""
    data = np.asarray(data)
    if data.ndim not in (2, 3) or (data.ndim == 3 and data.shape[2] != 3):
        raise ValueError(f"{path}: PFM holds (H, W) or (H, W, 3) arrays, got shape {data.shape}")
    dtype = np.dtype("<f4") if little_endian else np.dtype(">f4")
    header = b"PF" if data.ndim == 3 else b"Pf"
    height, width = data.shape[:2]
    scale = -1.0 if little_endian else 1.0
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(b"%s\n%d %d\n%g\n" % (header, width, height, scale))
        f.write(np.ascontiguousarray(data[::-1], dtype=dtype).tobytes())


# ------------------------------------------------------------------------------------------ cam.txt


@dataclass
class Camera:
    """An MVSNet camera: world->camera ``extrinsic`` (4, 4), ``intrinsic`` K (3, 3) in pixels, depths in mm.

    ``depth_num`` and ``depth_max`` are present when the file's depth line has 4 numbers.
    """

    extrinsic: np.ndarray
    intrinsic: np.ndarray
    depth_min: float
    depth_interval: float
    depth_num: int | None = None
    depth_max: float | None = None

    def __post_init__(self) -> None:
        self.extrinsic = np.asarray(self.extrinsic, dtype=np.float64).reshape(4, 4)
        self.intrinsic = np.asarray(self.intrinsic, dtype=np.float64).reshape(3, 3)


def _keyword_line(lines: list[str], keyword: str, start: int, path: Path) -> int:
    for i in range(start, len(lines)):
        if lines[i].strip().lower() == keyword:
            return i
    raise MVSDataError(f"{path}: no '{keyword}' line after line {start}")


def _matrix(lines: list[str], first: int, rows: int, cols: int, name: str, path: Path) -> np.ndarray:
    where = f"lines {first + 1}-{first + rows}"
    if first + rows > len(lines):
        raise MVSDataError(f"{path}: expected {rows}x{cols} {name} on {where}, the file ends at line {len(lines)}")
    values = []
    for i in range(first, first + rows):
        tokens = lines[i].split()
        if len(tokens) != cols:
            raise MVSDataError(f"{path}: expected {rows}x{cols} {name} on {where}, "
                               f"got {len(tokens)} numbers on line {i + 1}")
        values.append([_float(t, path, i + 1) for t in tokens])
    return np.array(values, dtype=np.float64)


def read_cam_file(path: PathLike) -> Camera:
    """Parse an MVSNet cam.txt: ``extrinsic`` + 4x4, ``intrinsic`` + 3x3, then the depth line
    ``DEPTH_MIN DEPTH_INTERVAL [DEPTH_NUM DEPTH_MAX]``. Blank separator lines may be missing."""
    path = _require_file(path, "camera file")
    lines = path.read_text().splitlines()
    ext_at = _keyword_line(lines, "extrinsic", 0, path)
    extrinsic = _matrix(lines, ext_at + 1, 4, 4, "extrinsic", path)
    int_at = _keyword_line(lines, "intrinsic", ext_at + 5, path)
    intrinsic = _matrix(lines, int_at + 1, 3, 3, "intrinsic", path)
    depth_at = next((i for i in range(int_at + 4, len(lines)) if lines[i].strip()), None)
    if depth_at is None:
        raise MVSDataError(f"{path}: no depth line (DEPTH_MIN DEPTH_INTERVAL [DEPTH_NUM DEPTH_MAX]) "
                           f"after the intrinsic")
    tokens = lines[depth_at].split()
    if len(tokens) not in (2, 4):
        raise MVSDataError(f"{path}: expected 2 or 4 numbers on depth line {depth_at + 1}, got {len(tokens)}")
    depth = [_float(t, path, depth_at + 1) for t in tokens]
    depth_num = None
    if len(depth) == 4:
        if not depth[2].is_integer():
            raise MVSDataError(f"{path}: DEPTH_NUM on line {depth_at + 1} must be an integer, got {tokens[2]!r}")
        depth_num = int(depth[2])
    _check_camera(path, extrinsic, ext_at, intrinsic, int_at, depth, depth_at)
    return Camera(extrinsic, intrinsic, depth[0], depth[1], depth_num, depth[3] if len(depth) == 4 else None)


def _check_camera(path: Path, extrinsic: np.ndarray, ext_at: int, intrinsic: np.ndarray, int_at: int,
                  depth: list[float], depth_at: int) -> None:
    """Values a camera cannot have: NaN/inf, a singular K (zero focal length) or one whose last row is not
    (0, 0, 1), a rotation that is not one (|det R| far from 1)."""
    for name, values, first, rows in (("extrinsic", extrinsic, ext_at + 2, 4), ("intrinsic", intrinsic, int_at + 2, 3),
                                      ("depth", np.array(depth), depth_at + 1, 1)):
        if not np.isfinite(values).all():
            raise MVSDataError(f"{path}: the {name} on lines {first}-{first + rows - 1} holds NaN/inf")
    where = f"lines {int_at + 2}-{int_at + 4}"
    if intrinsic[0, 0] == 0 or intrinsic[1, 1] == 0 or abs(np.linalg.det(intrinsic)) < 1e-12:
        raise MVSDataError(f"{path}: singular intrinsic K on {where} (focal lengths {intrinsic[0, 0]:g}, "
                           f"{intrinsic[1, 1]:g}; det {np.linalg.det(intrinsic):g})")
    if not np.allclose(intrinsic[2], (0.0, 0.0, 1.0)):
        raise MVSDataError(f"{path}: the last row of K on line {int_at + 4} must be 0 0 1, got {intrinsic[2].tolist()}")
    rotation_det = np.linalg.det(extrinsic[:3, :3])
    if abs(rotation_det - 1.0) > 1e-2:
        raise MVSDataError(f"{path}: the extrinsic's 3x3 block on lines {ext_at + 2}-{ext_at + 4} is not a rotation "
                           f"(determinant {rotation_det:g}, expected 1)")


def _fmt(x: float) -> str:
    # repr gives the shortest decimal that reads back to the same float64, so round trips are exact.
    return repr(float(x))


def write_cam_file(path: PathLike, cam: Camera) -> None:
    """Write ``cam`` in the MVSNet cam.txt layout (numbers at full float64 precision)."""
    rows = ["extrinsic", *(" ".join(map(_fmt, r)) for r in cam.extrinsic), "",
            "intrinsic", *(" ".join(map(_fmt, r)) for r in cam.intrinsic), ""]
    depth = [_fmt(cam.depth_min), _fmt(cam.depth_interval)]
    if cam.depth_num is not None or cam.depth_max is not None:
        if cam.depth_num is None or cam.depth_max is None:
            raise ValueError(f"{path}: depth_num and depth_max go together")
        depth += [str(int(cam.depth_num)), _fmt(cam.depth_max)]
    rows.append(" ".join(depth))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(rows) + "\n")


# ----------------------------------------------------------------------------------------- pair.txt


def _int(token: str, path: Path, line_no: int, what: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise MVSDataError(f"{path}: expected {what} (an integer) on line {line_no}, got {token!r}") from None


def read_pair_file(path: PathLike) -> PairList:
    """Parse pair.txt -> [(ref_id, [(src_id, score), ...]), ...] in file order (sources best first)."""
    path = _require_file(path, "pair file")
    lines = path.read_text().splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MVSDataError(f"{path}: empty pair file")
    tokens = lines[0].split()
    if len(tokens) != 1:
        raise MVSDataError(f"{path}: expected the number of views alone on line 1, got {lines[0]!r}")
    n = _int(tokens[0], path, 1, "the number of views")
    if len(lines) != 1 + 2 * n:
        raise MVSDataError(f"{path}: line 1 announces {n} views, so {1 + 2 * n} lines, but the file has "
                           f"{len(lines)}")
    pairs: PairList = []
    for k in range(n):
        ref_no, src_no = 2 + 2 * k, 3 + 2 * k
        ref_tokens = lines[ref_no - 1].split()
        if len(ref_tokens) != 1:
            raise MVSDataError(f"{path}: expected a reference view id alone on line {ref_no}, "
                               f"got {lines[ref_no - 1]!r}")
        ref = _int(ref_tokens[0], path, ref_no, "a reference view id")
        src_tokens = lines[src_no - 1].split()
        if not src_tokens:
            raise MVSDataError(f"{path}: empty source line {src_no} for ref {ref}")
        m = _int(src_tokens[0], path, src_no, "the number of source views")
        if len(src_tokens) != 1 + 2 * m:
            raise MVSDataError(f"{path}: line {src_no} announces {m} source views, so {1 + 2 * m} numbers, "
                               f"got {len(src_tokens)}")
        sources = [(_int(src_tokens[1 + 2 * j], path, src_no, "a source view id"),
                    _float(src_tokens[2 + 2 * j], path, src_no)) for j in range(m)]
        pairs.append((ref, sources))
    return pairs


def write_pair_file(path: PathLike, pairs: PairList) -> None:
    """Write ``pairs`` ([(ref_id, [(src_id, score), ...]), ...]) in the pair.txt layout."""
    rows = [str(len(pairs))]
    for ref, sources in pairs:
        rows.append(str(int(ref)))
        rows.append(" ".join([str(len(sources)), *(f"{int(s)} {_fmt(score)}" for s, score in sources)]))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(rows) + "\n")


# ------------------------------------------------------------------------------------------- images


def _imread(path: PathLike, flags: int, what: str) -> np.ndarray:
    path = _require_file(path, what)
    # np.fromfile + imdecode also handles non-ASCII paths, which cv2.imread does not on every platform.
    data = np.fromfile(str(path), dtype=np.uint8)
    if data.size == 0:  # imdecode asserts on an empty buffer instead of returning None
        raise MVSDataError(f"{path}: empty {what} file (0 bytes)")
    img = cv2.imdecode(data, flags)
    if img is None:
        raise MVSDataError(f"{path}: cannot decode {what}")
    return img


def read_image(path: PathLike) -> np.ndarray:
    """Read an image -> RGB float32 (H, W, 3) in [0, 1] (8- or 16-bit files; grey is repeated, alpha dropped)."""
    img = _imread(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR, "image")
    if not np.issubdtype(img.dtype, np.integer):
        raise MVSDataError(f"{path}: unsupported image sample type {img.dtype}")
    scale = np.float32(1.0 / np.iinfo(img.dtype).max)
    img = img[..., None] if img.ndim == 2 else img
    rgb = img[..., 2::-1] if img.shape[2] >= 3 else np.repeat(img[..., :1], 3, axis=2)  # BGR(A) or grey(+alpha)
    return np.ascontiguousarray(rgb, dtype=np.float32) * scale


def read_mask(path: PathLike, threshold: float = 10) -> np.ndarray:
    """Read a grey (e.g. DTU ``depth_visual``) image -> bool (H, W), True where the 8-bit value > ``threshold``."""
    return _imread(path, cv2.IMREAD_GRAYSCALE, "mask image") > threshold


def write_image(path: PathLike, img: np.ndarray, jpeg_quality: int | None = None) -> None:
    """Write RGB (H, W, 3) or grey (H, W) ``img`` as 8-bit: floats in [0, 1] are scaled by 255 and rounded.
    ``jpeg_quality`` (0-100): for .jpg files, instead of OpenCV's 95."""
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = np.ascontiguousarray(img[..., ::-1])
    path = Path(path)
    flags = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if jpeg_quality is not None else []
    ok, buf = cv2.imencode(path.suffix or ".png", img, flags)
    if not ok:
        raise MVSDataError(f"{path}: cannot encode image of shape {img.shape}")
    with atomic_path(path) as tmp:
        buf.tofile(str(tmp))
