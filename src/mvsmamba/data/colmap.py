"""COLMAP sparse models (text and binary) and known-pose folders turned into MVS test samples (no depth).

Scene layouts under ``root/{scan}`` (``scan`` may be ``"."``)::

    images/*                       the (undistorted) images
    sparse/ or sparse/0/           cameras, images, points3D (.bin or .txt)       -> SfM path
    cams/{image stem}_cam.txt      MVSNet cam files, K for the image file's size  -> known-pose path (no SfM)
    pair.txt                       optional, known-pose path only

Conventions. COLMAP places pixel centres at half-integers (the top-left pixel's centre is (0.5, 0.5)); this
project puts them at integers, so ``K = K_colmap - 0.5`` on cx, cy after scaling in COLMAP's corner convention.
COLMAP's ``qvec`` (w, x, y, z) and ``tvec`` map world to camera: ``X_cam = R(q) X + t``. View ids are the
registered images' indices in name order; outputs are named by the image's stem (:func:`photo_stem`). The binary
formats read are COLMAP's documented little-endian ones.

Sizes. Every photo is resized so that its longest side is at most ``max_size`` (aspect kept, K by the exact
pixel-centre mapping), then padded with black at the right and bottom to the scene's network size, the smallest
multiples of 64 that hold every view (padding there leaves K unchanged); ``image_size`` in each sample says which
top-left part is the photo, and the prediction writer crops the outputs back to it. So the network sees the whole
field of view and photos of several sizes (one camera per size, portrait and landscape) share a scene. Depth is in
the model's unit, arbitrary for SfM ("scene units"), unless ``scale`` (scene units -> ``unit``) is given.

View selection (MVSNet/colmap2mvsnet): score(i, j) = sum over 3D points seen by both of
``exp(-(theta - 5)^2 / (2 sigma^2))``, theta = triangulation angle in degrees, sigma = 1 if theta <= 5 else 10.
Depth range of a view: sorted z of the points it sees, ``z[int(0.01 n)] * 0.75`` to ``z[int(0.99 n)] * 1.25``.
"""

from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from mvsmamba.data.file_checks import NeededFile
from mvsmamba.data.io import MVSDataError, read_cam_file, read_image, read_pair_file
from mvsmamba.data.sample import SIZE_MULTIPLE, best_sources, make_sample, resized_intrinsics, view_pair_score

__all__ = [
    "CAMERA_MODELS", "ColmapCamera", "ColmapImage", "ColmapPoint", "ColmapModel", "MVSScene",
    "read_model", "write_model", "qvec_to_rotmat", "rotmat_to_qvec", "pinhole_K", "track_view_scores",
    "depth_range", "output_size", "padded_size", "photo_stem", "colmap_scene", "known_pose_scene",
    "known_pose_scores", "ColmapDataset",
]

# model id -> (name, number of params), COLMAP's src/colmap/sensor/models.h
CAMERA_MODELS = {0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
                 4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
                 8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12)}
_MODEL_IDS = {name: (mid, n) for mid, (name, n) in CAMERA_MODELS.items()}
DISTORTION_TOL = 1e-6
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


@dataclass
class ColmapCamera:
    id: int
    model: str
    width: int
    height: int
    params: np.ndarray  # (n,) float64, COLMAP's order for the model


@dataclass
class ColmapImage:
    id: int
    qvec: np.ndarray     # (4,) w, x, y, z
    tvec: np.ndarray     # (3,)
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))                  # (N, 2) pixels
    point3D_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))    # (N,), -1 = none


@dataclass
class ColmapPoint:
    id: int
    xyz: np.ndarray          # (3,)
    rgb: np.ndarray          # (3,) uint8
    error: float
    image_ids: np.ndarray    # (T,) int
    point2D_idxs: np.ndarray  # (T,) int


@dataclass
class ColmapModel:
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: dict[int, ColmapPoint]


# ------------------------------------------------------------------------------------------- text


def _data_lines(path: Path) -> list[tuple[int, str]]:
    return [(i + 1, ln.strip()) for i, ln in enumerate(path.read_text().splitlines())
            if ln.strip() and not ln.lstrip().startswith("#")]


def _numbers(tokens, cast, path, line_no):
    try:
        return [cast(t) for t in tokens]
    except ValueError:
        raise MVSDataError(f"{path}: unparsable numbers on line {line_no}: {' '.join(tokens)[:80]!r}") from None


def _read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cams = {}
    for no, line in _data_lines(path):
        tok = line.split()
        if len(tok) < 4 or tok[1] not in _MODEL_IDS:
            raise MVSDataError(f"{path}: line {no} is not 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]' with a known model")
        n = _MODEL_IDS[tok[1]][1]
        if len(tok) != 4 + n:
            raise MVSDataError(f"{path}: camera model {tok[1]} has {n} params, line {no} has {len(tok) - 4}")
        cid, w, h = _numbers([tok[0], tok[2], tok[3]], int, path, no)
        cams[cid] = ColmapCamera(cid, tok[1], w, h, np.array(_numbers(tok[4:], float, path, no)))
    return cams


def _read_images_text(path: Path) -> dict[int, ColmapImage]:
    lines = path.read_text().splitlines()
    images, i = {}, 0
    while i < len(lines):
        line = lines[i].strip()
        if not line or line.startswith("#"):
            i += 1
            continue
        tok = line.split(maxsplit=9)
        if len(tok) != 10:
            raise MVSDataError(f"{path}: line {i + 1} is not 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'")
        vals = _numbers(tok[1:8], float, path, i + 1)
        iid, cid = _numbers([tok[0], tok[8]], int, path, i + 1)
        # the points line follows and may be empty (an image without observations)
        pts = lines[i + 1].split() if i + 1 < len(lines) else []
        if len(pts) % 3:
            raise MVSDataError(f"{path}: line {i + 2} must hold X Y POINT3D_ID triples, got {len(pts)} numbers")
        arr = np.array(_numbers(pts, float, path, i + 2)).reshape(-1, 3)
        images[iid] = ColmapImage(iid, np.array(vals[:4]), np.array(vals[4:]), cid, tok[9], arr[:, :2].copy(),
                                  arr[:, 2].astype(np.int64))
        i += 2
    return images


def _read_points_text(path: Path) -> dict[int, ColmapPoint]:
    points = {}
    for no, line in _data_lines(path):
        tok = line.split()
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise MVSDataError(f"{path}: line {no} is not 'POINT3D_ID X Y Z R G B ERROR TRACK[]'")
        pid = _numbers(tok[:1], int, path, no)[0]
        xyz = _numbers(tok[1:4], float, path, no)
        rgb = _numbers(tok[4:7], int, path, no)
        track = np.array(_numbers(tok[8:], int, path, no), dtype=np.int64).reshape(-1, 2)
        points[pid] = ColmapPoint(pid, np.array(xyz), np.array(rgb, np.uint8), float(tok[7]),
                                  track[:, 0].copy(), track[:, 1].copy())
    return points


def _write_text(path: Path, model: ColmapModel) -> None:
    f = repr
    cams = [f"{c.id} {c.model} {c.width} {c.height} " + " ".join(f(float(p)) for p in c.params)
            for c in model.cameras.values()]
    (path / "cameras.txt").write_text("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n" + "\n".join(cams) + "\n")
    rows = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
    for im in model.images.values():
        rows.append(" ".join([str(im.id), *(f(float(v)) for v in (*im.qvec, *im.tvec)), str(im.camera_id), im.name]))
        rows.append(" ".join(f"{f(float(x))} {f(float(y))} {int(p)}" for (x, y), p in zip(im.xys, im.point3D_ids)))
    (path / "images.txt").write_text("\n".join(rows) + "\n")
    rows = ["# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    for p in model.points.values():
        track = " ".join(f"{int(a)} {int(b)}" for a, b in zip(p.image_ids, p.point2D_idxs))
        rows.append(" ".join([str(p.id), *(f(float(v)) for v in p.xyz), *(str(int(c)) for c in p.rgb),
                              f(float(p.error)), track]))
    (path / "points3D.txt").write_text("\n".join(rows) + "\n")


# ----------------------------------------------------------------------------------------- binary


class _Reader:
    def __init__(self, path: Path):
        self.path, self.buf, self.pos = path, path.read_bytes(), 0

    def take(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.buf):
            raise MVSDataError(f"{self.path}: truncated binary model at byte {self.pos}")
        out = struct.unpack_from("<" + fmt, self.buf, self.pos)
        self.pos += size
        return out

    def array(self, dtype: str, count: int) -> np.ndarray:
        size = np.dtype(dtype).itemsize * count
        if self.pos + size > len(self.buf):
            raise MVSDataError(f"{self.path}: truncated binary model at byte {self.pos}")
        out = np.frombuffer(self.buf, dtype=dtype, count=count, offset=self.pos).copy()
        self.pos += size
        return out

    def name(self) -> str:
        end = self.buf.find(b"\0", self.pos)
        if end < 0:
            raise MVSDataError(f"{self.path}: unterminated image name at byte {self.pos}")
        out = self.buf[self.pos:end].decode("utf-8")
        self.pos = end + 1
        return out


def _read_cameras_binary(path: Path) -> dict[int, ColmapCamera]:
    r, cams = _Reader(path), {}
    for _ in range(r.take("Q")[0]):
        cid, mid, w, h = r.take("iiQQ")
        if mid not in CAMERA_MODELS:
            raise MVSDataError(f"{path}: camera {cid} has unknown model id {mid}")
        name, n = CAMERA_MODELS[mid]
        cams[cid] = ColmapCamera(cid, name, int(w), int(h), r.array("<f8", n).astype(np.float64))
    return cams


def _read_images_binary(path: Path) -> dict[int, ColmapImage]:
    r, images = _Reader(path), {}
    for _ in range(r.take("Q")[0]):
        iid, *vals, cid = r.take("i7di")
        name = r.name()
        n = r.take("Q")[0]
        rec = r.array("<f8,<f8,<i8", n) if n else None
        xys = np.stack([rec["f0"], rec["f1"]], 1) if n else np.zeros((0, 2))
        ids = rec["f2"].astype(np.int64) if n else np.zeros(0, np.int64)
        images[iid] = ColmapImage(iid, np.array(vals[:4]), np.array(vals[4:]), cid, name, xys, ids)
    return images


def _read_points_binary(path: Path) -> dict[int, ColmapPoint]:
    r, points = _Reader(path), {}
    for _ in range(r.take("Q")[0]):
        pid, x, y, z, cr, cg, cb, err, n = r.take("Q3d3BdQ")
        track = r.array("<i4", 2 * n).reshape(-1, 2).astype(np.int64)
        points[pid] = ColmapPoint(int(pid), np.array([x, y, z]), np.array([cr, cg, cb], np.uint8), float(err),
                                  track[:, 0].copy(), track[:, 1].copy())
    return points


def _write_binary(path: Path, model: ColmapModel) -> None:
    out = [struct.pack("<Q", len(model.cameras))]
    for c in model.cameras.values():
        out.append(struct.pack("<iiQQ", c.id, _MODEL_IDS[c.model][0], c.width, c.height))
        out.append(np.asarray(c.params, "<f8").tobytes())
    (path / "cameras.bin").write_bytes(b"".join(out))
    out = [struct.pack("<Q", len(model.images))]
    for im in model.images.values():
        out.append(struct.pack("<i7di", im.id, *map(float, im.qvec), *map(float, im.tvec), im.camera_id))
        out.append(im.name.encode("utf-8") + b"\0")
        rec = np.zeros(len(im.xys), dtype="<f8,<f8,<i8")
        rec["f0"], rec["f1"], rec["f2"] = im.xys[:, 0], im.xys[:, 1], im.point3D_ids
        out.append(struct.pack("<Q", len(im.xys)) + rec.tobytes())
    (path / "images.bin").write_bytes(b"".join(out))
    out = [struct.pack("<Q", len(model.points))]
    for p in model.points.values():
        out.append(struct.pack("<Q3d3BdQ", p.id, *map(float, p.xyz), *map(int, p.rgb), float(p.error),
                               len(p.image_ids)))
        out.append(np.stack([p.image_ids, p.point2D_idxs], 1).astype("<i4").tobytes())
    (path / "points3D.bin").write_bytes(b"".join(out))


def read_model(path: str | Path) -> ColmapModel:
    """Read a COLMAP sparse model folder (``*.bin`` preferred over ``*.txt`` when both exist)."""
    path = Path(path)
    for ext, readers in ((".bin", (_read_cameras_binary, _read_images_binary, _read_points_binary)),
                         (".txt", (_read_cameras_text, _read_images_text, _read_points_text))):
        files = [path / f"{n}{ext}" for n in ("cameras", "images", "points3D")]
        if all(f.is_file() for f in files):
            return ColmapModel(*(read(f) for read, f in zip(readers, files)))
    raise FileNotFoundError(f"{path}: no COLMAP model (cameras, images, points3D as .bin or .txt)")


def write_model(path: str | Path, model: ColmapModel, binary: bool = False) -> None:
    """Write ``model`` into folder ``path`` as COLMAP text (or binary) files."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (_write_binary if binary else _write_text)(path, model)


# ------------------------------------------------------------------------------------- geometry


def qvec_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation (3, 3) (normalised first)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotmat_to_qvec(R: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) -> unit quaternion (w, x, y, z) with w >= 0 (eigenvector method, robust near 180 deg)."""
    R = np.asarray(R, np.float64)
    m = np.array([[R[0, 0] - R[1, 1] - R[2, 2], 0, 0, 0],
                  [R[1, 0] + R[0, 1], R[1, 1] - R[0, 0] - R[2, 2], 0, 0],
                  [R[2, 0] + R[0, 2], R[2, 1] + R[1, 2], R[2, 2] - R[0, 0] - R[1, 1], 0],
                  [R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], R[0, 0] + R[1, 1] + R[2, 2]]]) / 3.0
    vals, vecs = np.linalg.eigh(m)
    q = vecs[[3, 0, 1, 2], np.argmax(vals)]
    return q if q[0] >= 0 else -q


def pinhole_K(cam: ColmapCamera, source: str = "cameras") -> np.ndarray:
    """K (3, 3) in COLMAP's corner convention; distorted models only when their distortion is ~0."""
    p = np.asarray(cam.params, np.float64)
    layout = {"SIMPLE_PINHOLE": (p[0], p[0], p[1], p[2], p[3:]), "PINHOLE": (*p[:4], p[4:]),
              "SIMPLE_RADIAL": (p[0], p[0], p[1], p[2], p[3:]), "RADIAL": (p[0], p[0], p[1], p[2], p[3:]),
              "OPENCV": (*p[:4], p[4:])}
    if cam.model not in layout:
        raise MVSDataError(f"{source}: camera {cam.id} uses model {cam.model}; MVS needs pinhole images, run "
                           f"`colmap image_undistorter` first and use its sparse/ and images/")
    fx, fy, cx, cy, dist = layout[cam.model]
    if dist.size and np.abs(dist).max() > DISTORTION_TOL:
        raise MVSDataError(f"{source}: camera {cam.id} ({cam.model}) has distortion {dist.tolist()}; run "
                           f"`colmap image_undistorter` first and use its undistorted images and sparse model")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def track_view_scores(centres: np.ndarray, xyz: np.ndarray, tracks: list[np.ndarray],
                      theta0: float = 5.0, sigma1: float = 1.0, sigma2: float = 10.0) -> np.ndarray:
    """MVSNet scores (V, V) (diagonal 0) from camera centres (V, 3), points (P, 3) and their tracks (view
    indices, 0-based)."""
    n = len(centres)
    scores = np.zeros((n, n))
    for X, track in zip(xyz, tracks):
        track = np.unique(track)
        if len(track) < 2:
            continue
        rays = centres[track] - X
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        theta = np.degrees(np.arccos(np.clip(rays @ rays.T, -1, 1)))
        s = view_pair_score(theta, theta0, sigma1, sigma2)
        np.fill_diagonal(s, 0.0)
        scores[np.ix_(track, track)] += s
    return scores




def depth_range(z: np.ndarray, source: str) -> tuple[float, float]:
    """colmap2mvsnet's range from the z-depths of the points a view sees (positive ones)."""
    z = np.sort(np.asarray(z, np.float64)[np.asarray(z) > 0])
    if z.size == 0:
        raise MVSDataError(f"{source}: no 3D point in front of the camera, cannot set a depth range")
    lo, hi = z[int(z.size * 0.01)] * 0.75, z[min(int(z.size * 0.99), z.size - 1)] * 1.25
    _check_range(lo, hi, source)
    return float(lo), float(hi)


def _check_range(lo: float, hi: float, source: str) -> None:
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0 or lo >= hi:
        raise MVSDataError(f"{source}: depth range [{lo}, {hi}] must satisfy 0 < min < max")


def output_size(height: int, width: int, max_size: int | None) -> tuple[int, int]:
    """(H, W) of a photo after downscaling so that max(H, W) <= ``max_size``, aspect kept (nothing cropped)."""
    s = 1.0 if not max_size else min(1.0, max_size / max(height, width))
    h, w = max(1, round(height * s)), max(1, round(width * s))
    if min(h, w) < SIZE_MULTIPLE // 2:
        raise MVSDataError(f"image {width}x{height} with max_size={max_size} becomes {w}x{h}, too small for the "
                           f"network (sides of at least {SIZE_MULTIPLE // 2} px)")
    return h, w


def padded_size(sizes) -> tuple[int, int]:
    """The network size (H, W) that holds every (H, W) of ``sizes``: each side rounded up to a multiple of 64."""
    h, w = (max(int(size[i]) for size in sizes) for i in (0, 1))
    return -(-h // SIZE_MULTIPLE) * SIZE_MULTIPLE, -(-w // SIZE_MULTIPLE) * SIZE_MULTIPLE


def photo_stem(name: str) -> str:
    """The stem outputs of a photo are named by: ``IMG_5.jpg`` -> ``IMG_5`` (sub-folders joined with "_")."""
    path = Path(name)
    return "_".join((*path.parent.parts, path.stem)) if path.parent.parts else path.stem


def _check_stems(names: list[str], source: str) -> None:
    seen: dict[str, str] = {}
    for name in names:
        other = seen.setdefault(photo_stem(name), name)
        if other != name:
            raise MVSDataError(f"{source}: {other!r} and {name!r} would both be named {photo_stem(name)!r} in the "
                               "outputs; rename one of them")


def _resize_K(K_corner: np.ndarray, size: tuple[int, int], new: tuple[int, int]) -> np.ndarray:
    """Corner-convention K at ``size`` (H, W) -> the project's pixel-centre K at ``new`` (H, W), by the exact
    pixel-centre mapping (your photos are not tied to a released checkpoint's convention)."""
    K = K_corner.copy()
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return resized_intrinsics(K, size, new, "exact")


# ---------------------------------------------------------------------------------------- scenes


@dataclass
class MVSScene:
    """One scene ready for MVS: per view (V) the image path, K (3, 3) at its ``view_sizes`` entry, world->camera
    (4, 4), depth range (2,); pairs as in pair.txt, by position; ``size`` = (H, W) of the network images (padded,
    multiples of 64); ``file_sizes`` the files' (H, W), ``view_sizes`` the photos' (H, W) at the network's scale
    (the top-left part of ``size`` each view fills)."""

    names: list[str]
    paths: list[Path]
    K: np.ndarray
    extrinsics: np.ndarray
    depth_ranges: np.ndarray
    pairs: list[tuple[int, list[tuple[int, float]]]]
    size: tuple[int, int]
    file_sizes: list[tuple[int, int]]
    view_sizes: list[tuple[int, int]]
    #: the view id of each position, which outputs are named by (known poses: the cam files' numbers)
    ids: list[int] | None = None

    def view_id(self, position: int) -> int:
        return position if self.ids is None else self.ids[position]


def _image_size(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise MVSDataError(f"{path}: cannot decode image")
    return img.shape[:2]


def _disk_images(image_dir: Path) -> list[str]:
    return sorted(p.name for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _sparse_dir(scene: Path) -> Path | None:
    for d in (scene / "sparse", scene / "sparse" / "0"):
        if any((d / f"cameras{ext}").is_file() for ext in (".bin", ".txt")):
            return d
    return None


def colmap_scene(scene: str | Path, max_size: int | None = None, n_sources: int = 10) -> MVSScene:
    """An :class:`MVSScene` from ``scene/images`` and the COLMAP model in ``scene/sparse`` (or ``sparse/0``)."""
    scene = Path(scene)
    sparse, image_dir = _sparse_dir(scene), scene / "images"
    if sparse is None:
        raise FileNotFoundError(f"{scene}: no COLMAP model in sparse/ or sparse/0/")
    if not image_dir.is_dir():
        raise FileNotFoundError(f"{image_dir}: image folder not found")
    model = read_model(sparse)
    images = sorted(model.images.values(), key=lambda im: im.name)
    if len(images) < 2:
        raise MVSDataError(f"{sparse}: the model registers {len(images)} image(s), MVS needs at least 2")
    on_disk = set(_disk_images(image_dir))
    missing = [im.name for im in images if not (image_dir / im.name).is_file()]
    if missing:
        raise MVSDataError(f"{sparse}: images.txt names {missing[0]!r} but {image_dir / missing[0]} does not exist "
                           f"({len(missing)} of {len(images)} names missing; are images/ the ones the model was "
                           f"built from?)")
    unregistered = on_disk - {im.name for im in images}
    if unregistered:
        warnings.warn(f"{image_dir}: {len(unregistered)} image(s) not registered in the model are skipped "
                      f"(e.g. {sorted(unregistered)[0]!r})", stacklevel=2)

    _check_stems([im.name for im in images], str(sparse))
    index = {im.id: k for k, im in enumerate(images)}
    E = np.tile(np.eye(4), (len(images), 1, 1))
    Ks, file_sizes = [], []
    for k, im in enumerate(images):
        if im.camera_id not in model.cameras:
            raise MVSDataError(f"{sparse}: image {im.name!r} refers to camera {im.camera_id}, absent from cameras")
        cam = model.cameras[im.camera_id]
        h, w = _image_size(image_dir / im.name)
        if (w, h) != (cam.width, cam.height):
            raise MVSDataError(f"{image_dir / im.name}: file is {w}x{h} but its camera {cam.id} is "
                               f"{cam.width}x{cam.height}; the intrinsics are for another size (images resized "
                               f"after SfM?), use the images the model was built from")
        file_sizes.append((h, w))
        Ks.append(pinhole_K(cam, str(sparse)))
        E[k, :3, :3] = qvec_to_rotmat(im.qvec)
        E[k, :3, 3] = im.tvec
    view_sizes = [output_size(*fs, max_size) for fs in file_sizes]
    K = np.stack([_resize_K(Kc, fs, vs) for Kc, fs, vs in zip(Ks, file_sizes, view_sizes)])

    pids = sorted(model.points)
    xyz = np.array([model.points[p].xyz for p in pids]).reshape(-1, 3)
    tracks = [np.array([index[i] for i in model.points[p].image_ids if i in index], np.int64) for p in pids]
    centres = np.einsum("vji,vj->vi", E[:, :3, :3], -E[:, :3, 3])
    scores = track_view_scores(centres, xyz, tracks)
    ranges = []
    for k, im in enumerate(images):
        seen = [p for p in im.point3D_ids.tolist() if p in model.points]
        X = np.array([model.points[p].xyz for p in seen]).reshape(-1, 3)
        ranges.append(depth_range((X @ E[k, :3, :3].T + E[k, :3, 3])[:, 2], f"{sparse}: image {im.name!r}"))
    return MVSScene([im.name for im in images], [image_dir / im.name for im in images], K, E, np.array(ranges),
                    best_sources(scores, min(n_sources, len(images) - 1)), padded_size(view_sizes), file_sizes,
                    view_sizes)


def known_pose_scores(extrinsics: np.ndarray, K: np.ndarray, depth_ranges: np.ndarray, size: tuple[int, int]
                      ) -> np.ndarray:
    """Scores (V, V) without SfM points: each reference contributes one point, the centre of its frustum at the
    middle of its depth range; a source scores the MVSNet angle term of that point (so camera-centre distance
    relative to the depth sets it), times the cosine between the optical axes, and 0 if the point falls outside
    the source's image or behind it."""
    R, t = extrinsics[:, :3, :3], extrinsics[:, :3, 3]
    centres = np.einsum("vji,vj->vi", R, -t)
    axes = R[:, 2]
    n = len(extrinsics)
    scores = np.zeros((n, n))
    for i in range(n):
        X = centres[i] + axes[i] * depth_ranges[i].mean()
        Xs = np.einsum("vij,j->vi", R, X) + t
        p = np.einsum("vij,vj->vi", K, Xs)
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        inside = (Xs[:, 2] > 0) & (u >= 0) & (u <= size[1] - 1) & (v >= 0) & (v <= size[0] - 1)
        row = track_view_scores(centres[[i, *range(n)]], X[None], [np.arange(n + 1)])[0, 1:]
        scores[i] = np.where(inside, row * np.clip(axes @ axes[i], 0, None), 0.0)
        scores[i, i] = 0.0
    return scores


def _known_pose_views(image_dir: Path, cam_dir: Path) -> tuple[list[str], list[int]]:
    """The image names and view ids of a known-pose scene: one view per camera file and image. Ids are the numbers
    of MVSNet-style names (``00000005.jpg`` is view 5), else the position in name order; a camera file without
    its image, or an image without its camera file, is an error naming the file."""
    images = {Path(name).stem: name for name in _disk_images(image_dir)}
    cams = sorted(p.name[: -len("_cam.txt")] for p in cam_dir.glob("*_cam.txt")) if cam_dir.is_dir() else []
    for stem in cams:
        if stem not in images:
            raise MVSDataError(f"{cam_dir / (stem + '_cam.txt')}: its image {image_dir / stem}.* is missing "
                               f"(one of {', '.join(sorted(IMAGE_SUFFIXES))})")
    for stem, name in images.items():
        if stem not in cams:
            raise MVSDataError(f"{cam_dir / (stem + '_cam.txt')}: no camera file for image {name!r} (cams/ must hold "
                               "one per image)")
    stems = sorted(images)
    ids = [int(stem) for stem in stems] if all(stem.isdigit() for stem in stems) else list(range(len(stems)))
    return [images[stem] for stem in stems], ids


def known_pose_scene(scene: str | Path, max_size: int | None = None, n_sources: int = 10,
                     num_depths: int = 192) -> MVSScene:
    """An :class:`MVSScene` from ``scene/images/*`` and ``scene/cams/{stem}_cam.txt`` (K for the image file's size,
    pixel centres at integers); pairs from ``scene/pair.txt`` (in view ids: see :func:`_known_pose_views`) or
    :func:`known_pose_scores`. A 2-number depth line gives max = min + interval * ``num_depths``."""
    scene = Path(scene)
    image_dir, cam_dir = scene / "images", scene / "cams"
    if not image_dir.is_dir():
        raise FileNotFoundError(f"{image_dir}: image folder not found")
    names, ids = _known_pose_views(image_dir, cam_dir)
    if len(names) < 2:
        raise MVSDataError(f"{image_dir}: {len(names)} image(s), MVS needs at least 2")
    cams, file_sizes = [], []
    for name in names:
        cam_file = cam_dir / f"{Path(name).stem}_cam.txt"
        cam = read_cam_file(cam_file)
        h, w = _image_size(image_dir / name)
        file_sizes.append((h, w))
        cx, cy = cam.intrinsic[0, 2], cam.intrinsic[1, 2]
        if not (0 < cx < w and 0 < cy < h):
            raise MVSDataError(f"{cam_file}: principal point ({cx:g}, {cy:g}) lies outside the {w}x{h} image "
                               f"{name!r}; K must be for the image file's size")
        if not 0.25 < cx / (w / 2) < 1.75 or not 0.25 < cy / (h / 2) < 1.75:
            warnings.warn(f"{cam_file}: principal point ({cx:g}, {cy:g}) is far from the centre of the {w}x{h} "
                          f"image; is K for another image size?", stacklevel=2)
        lo = cam.depth_min
        hi = cam.depth_max if cam.depth_max is not None else lo + cam.depth_interval * num_depths
        _check_range(lo, hi, str(cam_file))
        cams.append((cam, (lo, hi)))
    view_sizes = [output_size(*fs, max_size) for fs in file_sizes]
    K = np.stack([c.intrinsic for c, _ in cams])
    K_out = K.copy()
    # file K is centre-convention: shift to corners, scale, shift back
    K_out[:, :2, 2] += 0.5
    K_out = np.stack([_resize_K(k, fs, vs) for k, fs, vs in zip(K_out, file_sizes, view_sizes)])
    E = np.stack([c.extrinsic for c, _ in cams])
    ranges = np.array([r for _, r in cams])
    pair_path = scene / "pair.txt"
    if pair_path.is_file():
        position = {view: i for i, view in enumerate(ids)}
        listed = read_pair_file(pair_path)
        bad = [v for ref, srcs in listed for v in (ref, *(s for s, _ in srcs)) if v not in position]
        if bad:
            known = "the numbers of the camera files" if ids != list(range(len(ids))) else "images in name order"
            raise MVSDataError(f"{pair_path}: view {bad[0]} has no camera file and image in {scene} (view ids: "
                               f"{known}, {ids[0]}..{ids[-1]})")
        pairs = [(position[ref], [(position[s], score) for s, score in srcs]) for ref, srcs in listed]
    else:
        pairs = best_sources(known_pose_scores(E, K, ranges, tuple(map(max, zip(*file_sizes)))), min(n_sources, len(names) - 1))
    return MVSScene(names, [image_dir / n for n in names], K_out, E, ranges, pairs, padded_size(view_sizes),
                    file_sizes, view_sizes, ids)


# --------------------------------------------------------------------------------------- dataset


class ColmapDataset(Dataset):
    """Test samples (no depth) of the scenes ``root/{scan}`` (``scans=["."]`` for ``root`` itself): a COLMAP
    model when ``sparse/`` exists, else the known-pose ``cams/`` folder.

    Sample: ``imgs`` (V, 3, H, W) in [0, 1], each photo resized to :func:`output_size` and padded at the right and
    bottom to the scene's :func:`padded_size`, ``proj_matrices`` (stage -> (V, 2, 4, 4)), ``depth_values`` (2,) of
    the reference, ``scan``, ``ref_view``, ``src_views``, ``filename``, ``image_name``, ``image_size`` (2,) the
    reference photo's (H, W) inside the padded image, ``depth_unit``.

    scale: multiplies the model's unit (translations, depth ranges) so that depth comes out in ``unit`` (e.g. 0.37
    and "m" when 1 scene unit is 0.37 m); without it depth is in the model's own unit, "scene units" for SfM.
    """

    #: the folder ``root`` must be, for messages
    LAYOUT = ("your scenes: <scan>/images/ with a COLMAP model in <scan>/sparse/ or MVSNet cams in <scan>/cams/, "
              "e.g. data.root=/data/my_photos data.test_scans=[.]")

    def __init__(self, root: str | Path, scans: list[str] = (".",), split: str = "test", n_views: int = 5,
                 max_size: int | None = None, num_depths: int = 192, seed: int = 0, scale: float | None = None,
                 unit: str | None = None) -> None:
        self.root = Path(root)
        if scale is not None and not (np.isfinite(scale) and scale > 0):
            raise MVSDataError(f"data.options.scale must be a positive number (scene units -> {unit or 'your unit'}), "
                               f"got {scale}")
        self.scale = None if scale is None else float(scale)
        self.depth_unit = unit or ("scene units" if self.scale is None else f"scene units x {self.scale:g}")
        self.scans = list(scans)
        self.n_views = int(n_views)
        if self.n_views < 2:
            raise MVSDataError(f"colmap n_views must be >= 2, got {self.n_views}")
        self.scenes: dict[str, MVSScene] = {}
        self.samples: list[tuple[str, int, list[int]]] = []
        for scan in self.scans:
            folder = self.root / scan
            if not folder.is_dir():
                raise MVSDataError(f"{folder}: scene {scan!r} not found under {self.root}")
            if _sparse_dir(folder) is not None:
                sc = colmap_scene(folder, max_size, n_sources=max(10, self.n_views - 1))
            elif (folder / "cams").is_dir():
                sc = known_pose_scene(folder, max_size, max(10, self.n_views - 1), num_depths)
            else:
                raise MVSDataError(f"{folder}: neither sparse/ (COLMAP model) nor cams/ (known poses) found")
            if self.scale is not None:
                sc.extrinsics[:, :3, 3] *= self.scale
                sc.depth_ranges = sc.depth_ranges * self.scale
            if len(sc.names) < self.n_views:
                raise MVSDataError(f"{folder}: {len(sc.names)} views, fewer than n_views={self.n_views}; "
                                   f"pass eval.n_views={len(sc.names)} (or fewer) to use them all")
            self.scenes[scan] = sc
            for ref, srcs in sc.pairs:
                if len(srcs) < self.n_views - 1:
                    raise MVSDataError(f"{folder}: view {ref} has {len(srcs)} sources, n_views={self.n_views} "
                                       f"needs {self.n_views - 1}; pass eval.n_views={len(srcs) + 1} (or fewer)")
                self.samples.append((scan, ref, [s for s, _ in srcs[: self.n_views - 1]]))

    def sample_key(self, idx: int) -> tuple[str, int]:
        """(scan name as in the samples' ``scan``, reference view id) of sample ``idx``, without reading it."""
        scan, ref, _ = self.samples[idx]
        return self.scan_name(scan), self.scenes[scan].view_id(ref)

    def sample_files(self, idx: int) -> list[NeededFile]:
        """The photos sample ``idx`` reads, each of the size its camera was read for (the model: at construction)."""
        scan, ref, srcs = self.samples[idx]
        sc = self.scenes[scan]
        return [NeededFile(sc.paths[v], "image", tuple(sc.file_sizes[v])) for v in (ref, *srcs)]

    def scan_name(self, scan: str) -> str:
        """The name outputs use: the folder's own name for the root scene "."."""
        return (self.root / scan).resolve().name if scan in (".", "") else scan

    def scan_pairs(self, scan: str) -> list[tuple[int, list[tuple[int, float]]]]:
        """The scan's whole pair list (every scored source, e.g. the 10 that fusion checks); ``scan`` as in
        :meth:`sample_key`."""
        folder = next(key for key in self.scenes if self.scan_name(key) == scan)
        sc = self.scenes[folder]
        return [(sc.view_id(ref), [(sc.view_id(s), score) for s, score in srcs]) for ref, srcs in sc.pairs]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, idx: int) -> dict:
        scan, ref, srcs = self.samples[idx]
        sc = self.scenes[scan]
        views = [ref, *srcs]
        h, w = sc.size
        imgs = []
        for v in views:
            img = read_image(sc.paths[v])
            if img.shape[:2] != sc.file_sizes[v]:
                raise MVSDataError(f"{sc.paths[v]}: size {img.shape[1]}x{img.shape[0]} differs from its camera's "
                                   f"{sc.file_sizes[v][1]}x{sc.file_sizes[v][0]}")
            vh, vw = sc.view_sizes[v]
            if img.shape[:2] != (vh, vw):
                img = cv2.resize(img, (vw, vh), interpolation=cv2.INTER_AREA)
            padded = np.zeros((h, w, 3), np.float32)  # right and bottom: K stays the photo's
            padded[:vh, :vw] = img
            imgs.append(torch.from_numpy(padded).permute(2, 0, 1))
        # "." (root itself) is named after the folder, so that outputs of several roots do not collide
        name = self.scan_name(scan)
        return make_sample(imgs, sc.extrinsics[views], sc.K[views], tuple(sc.depth_ranges[ref]), name,
                           sc.view_id(ref), [sc.view_id(s) for s in srcs], source=str(sc.paths[ref]),
                           image_name=sc.names[ref], image_size=torch.tensor(sc.view_sizes[ref]),
                           depth_unit=self.depth_unit)
