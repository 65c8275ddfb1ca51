"""Procedural DTU-like data set written in the MVSNet DTU training layout (see :mod:`mvsmamba.data.dtu`).

Scenes (one per scan, seeded by ``seed`` and the scan name): a textured background plane with boxes, spheres,
cylinders and tilted quads standing on it. Textures mix the photographs matplotlib ships as sample data with
value noise, checkers and stripes. Shading is Lambertian under ``lights`` directional lights plus ambient, so it is
view-independent and photo-consistent. Depth is exact analytic ray casting; all values are z-depths in mm.

Cameras, shared by all scans as in DTU: ``n_views`` on a spherical cap (a sunflower spiral of polar angle up to
28 deg around the cap axis, i.e. rings of growing elevation), 530-570 mm from the scene centre and looking at it,
fx ~ fy ~ 2.26 W, principal point near the centre with per-view jitter (intrinsics rounded to 1/64 px so that the
raw and image cameras cast bit-identical rays). Depth maps are rendered at DTU's raw size
``2 * (H + 2 my, W + 2 mx)`` with margins in DTU's proportion (44/512, 80/640) using the raw camera
``K_raw = [[2 fx, 0, 2 (cx + mx)], [0, 2 fy, 2 (cy + my)], [0, 0, 1]]``: raw pixel (2 (x + mx), 2 (y + my)) looks
along the ray of image pixel (x, y) (integer pixel coordinates are pixel centres), which is exactly the pixel that
the reader's nearest downsampling by 2 and centre crop keep.

pair.txt scores (MVSNet's view-selection score over dense surface points instead of sparse SfM points): for a
reference view, ~500 pixels on a regular grid of its depth map in every scan are surface points X; X counts for j if
it projects inside j's image with a depth within 1 % of j's own depth there (visible), adding
exp(-(theta - 5)^2 / (2 sigma^2)) with theta the triangulation angle at X in degrees, sigma = 1 if theta <= 5 else 10.
"""

from __future__ import annotations

import functools
import json
import shutil
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from matplotlib import cbook, colormaps

from mvsmamba.data.dtu import cam_path, dtu_paths
from mvsmamba.data.sample import best_sources, view_pair_score
from mvsmamba.data.io import Camera, MVSDataError, write_cam_file, write_image, write_pair_file, write_pfm

__all__ = [
    "GENERATOR_VERSION",
    "DEFAULT_SCANS",
    "DEPTH_RANGE",
    "generate_dtu_like",
    "SyntheticDTU",
    "make_cameras",
    "make_scene",
    "raw_geometry",
    "Scene",
    "ViewCamera",
]

GENERATOR_VERSION = 1
DEFAULT_SCANS = tuple(f"scan{i}" for i in range(1, 9))
DEPTH_MIN, DEPTH_INTERVAL = 425.0, 2.5           # DTU's cam-file depth line
DEPTH_RANGE = (425.0, 425.0 + 2.5 * 1.06 * 192)  # the reader's [425, 933.8]
MANIFEST = "synthetic_dtu.json"
PARTIAL = "synthetic_dtu.partial"
LAYOUT_DIRS = ("Cameras", "Rectified", "Rectified_raw", "Depths_raw")
CAM_TO_IMAGE = 4.0


# -------------------------------------------------------------------------------------------- cameras


@dataclass
class ViewCamera:
    """One view: ``K`` (3, 3) at image size (pixels), ``extrinsic`` (4, 4) world->camera (mm)."""

    K: np.ndarray
    extrinsic: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        R, t = self.extrinsic[:3, :3], self.extrinsic[:3, 3]
        return -R.T @ t


def _q64(x):
    return np.round(np.asarray(x) * 64.0) / 64.0


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World -> camera (4, 4) of a camera at ``centre`` (3,) aimed at ``target`` (3,), image "down" along world +y."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)  # image "down" follows world +y
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    E = np.eye(4)
    E[:3, :3] = np.stack([x, y, z])
    E[:3, 3] = -E[:3, :3] @ centre
    return E


def make_cameras(n_views: int, image_size: tuple[int, int], seed: int) -> list[ViewCamera]:
    """``n_views`` DTU-like cameras (shared by every scan) for images of ``image_size`` = (H, W)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA3]))
    height, width = image_size
    golden = np.pi * (3.0 - np.sqrt(5.0))
    cams = []
    for i in range(n_views):
        theta = np.deg2rad(28.0) * np.sqrt((i + 0.5) / n_views)
        phi = i * golden
        radius = rng.uniform(530.0, 570.0)
        centre = radius * np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)])
        target = rng.uniform(-5.0, 5.0, size=3)
        f = 2.26 * width * (1.0 + rng.uniform(-0.005, 0.005))
        K = np.array([[f * (1.0 + rng.uniform(-0.002, 0.002)), 0.0, (width - 1) / 2 + rng.uniform(-1.5, 1.5)],
                      [0.0, f, (height - 1) / 2 + rng.uniform(-1.5, 1.5)],
                      [0.0, 0.0, 1.0]])
        K[:2] = _q64(K[:2])
        cams.append(ViewCamera(K, look_at(centre, target)))
    return cams


def raw_geometry(image_size: tuple[int, int]) -> tuple[int, int, tuple[int, int]]:
    """(my, mx, raw (h, w)) for an image of ``image_size``, in DTU's proportion (512x640 -> 1200x1600)."""
    height, width = image_size
    my, mx = int(round(height * 44 / 512)), int(round(width * 80 / 640))
    return my, mx, (2 * (height + 2 * my), 2 * (width + 2 * mx))


def raw_camera(K: np.ndarray, my: int, mx: int) -> np.ndarray:
    """Image-size K -> raw-size K whose even pixels inside the crop cast the image pixels' rays."""
    K_raw = K.copy()
    K_raw[0, 2] += mx
    K_raw[1, 2] += my
    K_raw[:2] *= 2.0
    return K_raw


@dataclass
class RayGrid:
    """The rays of a pinhole camera's pixel grid (integer pixel coordinates are pixel centres).

    Separable: the camera-frame ray of pixel (x, y) is ``(a[x] - skew * b[y], b[y], 1)``, so the ray parameter t
    is the camera z-depth and a rotated ray grid costs two broadcast adds (no per-pixel matrix product).
    """

    a: np.ndarray          # (W,) (x - cx) / fx
    b: np.ndarray          # (H,) (y - cy) / fy
    skew: float            # K[0, 1] / fx
    rotation: np.ndarray   # (3, 3) world->camera
    centre: np.ndarray     # (3,) camera centre in world, mm

    @classmethod
    def from_camera(cls, K: np.ndarray, extrinsic: np.ndarray, height: int, width: int) -> "RayGrid":
        R, t = extrinsic[:3, :3], extrinsic[:3, 3]
        return cls((np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0],
                   (np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1],
                   float(K[0, 1] / K[0, 0]), R, -R.T @ t)

    def crop(self, rows: slice, cols: slice) -> "RayGrid":
        return RayGrid(self.a[cols], self.b[rows], self.skew, self.rotation, self.centre)

    def local(self, frame: np.ndarray, origin: np.ndarray, ys: np.ndarray | None = None, xs: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Ray origin (3,) and directions in the frame (columns = axes in world) placed at ``origin``: (H, W, 3)
        for the whole grid, or (N, 3) for the pixels (ys, xs)."""
        M = self.rotation @ frame  # d_local = d_cam @ R @ frame
        M1 = M[1] - self.skew * M[0]
        o = (self.centre - origin) @ frame
        if ys is None:
            return o, self.a[None, :, None] * M[0] + (self.b[:, None, None] * M1 + M[2])
        return o, self.a[xs, None] * M[0] + (self.b[ys, None] * M1 + M[2])


# ----------------------------------------------------------------------------------------- primitives


def _frame(normal: np.ndarray, yaw: float) -> np.ndarray:
    """Orthonormal frame (columns a, b, n) with third axis ``normal`` and in-plane rotation ``yaw``."""
    n = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(helper, n)
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * a + s * b, -s * a + c * b, n], axis=1)


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


@dataclass
class Primitive:
    """A surface in its local frame: ``frame`` (3, 3) columns = local axes in world, ``origin`` (3,) in mm.

    Subclasses intersect and describe the surface in local coordinates only.
    """

    origin: np.ndarray
    frame: np.ndarray
    texture: int = 0
    texel_scale: float = 1.0
    tex_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))
    tint: np.ndarray = field(default_factory=lambda: np.ones(3))

    def bound(self) -> tuple[np.ndarray, float]:
        """Bounding sphere (world centre, radius); infinite for unbounded surfaces."""
        raise NotImplementedError

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Nearest positive t (...) of local rays o (3,) + t d (..., 3); inf where missed."""
        raise NotImplementedError

    def surface(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local hit points (N, 3) -> local normals (N, 3) and surface coordinates (N, 2) in mm."""
        raise NotImplementedError


def _plane_t(o: np.ndarray, d: np.ndarray, height: float) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (height - o[2]) / d[..., 2]
    return np.where(t > 1e-6, t, np.inf)


@dataclass
class Plane(Primitive):
    """Infinite plane through ``origin`` with normal ``frame[:, 2]``."""

    def bound(self):
        return self.origin, np.inf

    def intersect(self, o, d):
        return _plane_t(o, d, 0.0)

    def surface(self, q):
        return np.broadcast_to(np.array([0.0, 0.0, 1.0]), q.shape), q[:, :2]


@dataclass
class Quad(Plane):
    """Rectangle of half sizes ``half`` (2,) in the local xy plane."""

    half: np.ndarray = field(default_factory=lambda: np.ones(2))

    def bound(self):
        return self.origin, float(np.linalg.norm(self.half))

    def intersect(self, o, d):
        t = _plane_t(o, d, 0.0)
        with np.errstate(invalid="ignore"):
            inside = (np.abs(o[0] + t * d[..., 0]) <= self.half[0]) & (np.abs(o[1] + t * d[..., 1]) <= self.half[1])
        return np.where(inside, t, np.inf)


@dataclass
class Box(Primitive):
    """Box of half extents ``half`` (3,) centred at ``origin``."""

    half: np.ndarray = field(default_factory=lambda: np.ones(3))

    def bound(self):
        return self.origin, float(np.linalg.norm(self.half))

    def intersect(self, o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-self.half - o) / d, (self.half - o) / d
        near = np.minimum(t1, t2).max(axis=-1)
        far = np.maximum(t1, t2).min(axis=-1)
        return np.where((near <= far) & (near > 1e-6), near, np.inf)

    def surface(self, q):
        axis = np.argmax(np.abs(q) / self.half, axis=1)
        rows = np.arange(len(q))
        normal = np.zeros_like(q)
        normal[rows, axis] = np.sign(q[rows, axis])
        # The two in-face coordinates, shifted per face so that faces show different texture regions.
        uv = np.take_along_axis(q, np.array([[1, 2], [0, 2], [0, 1]])[axis], axis=1)
        return normal, uv + 97.0 * (2 * axis + (normal[rows, axis] > 0))[:, None]


@dataclass
class Sphere(Primitive):
    """Sphere of ``radius`` centred at ``origin`` (the frame only orients its texture)."""

    radius: float = 1.0

    def bound(self):
        return self.origin, self.radius

    def intersect(self, o, d):
        a = _dot(d, d)
        b = _dot(d, o)
        disc = b * b - a * (float(o @ o) - self.radius ** 2)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        return np.where((disc >= 0) & (t > 1e-6), t, np.inf)

    def surface(self, q):
        n = q / self.radius
        uv = np.stack([np.arctan2(n[:, 1], n[:, 0]), np.arccos(np.clip(n[:, 2], -1, 1))], 1) * self.radius
        return n, uv


@dataclass
class Cylinder(Primitive):
    """Closed cylinder along local z from 0 to ``height``, of ``radius``."""

    radius: float = 1.0
    height: float = 1.0

    def bound(self):
        return self.origin + self.frame[:, 2] * self.height / 2, float(np.hypot(self.radius, self.height / 2))

    def intersect(self, o, d):
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        a = dx * dx + dy * dy
        b = o[0] * dx + o[1] * dy
        disc = b * b - a * (o[0] ** 2 + o[1] ** 2 - self.radius ** 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / a
            z = o[2] + t * dz
            t = np.where((disc >= 0) & (t > 1e-6) & (z >= 0) & (z <= self.height), t, np.inf)
            for h in (0.0, self.height):  # the two caps
                t_cap = _plane_t(o, d, h)
                r2 = (o[0] + t_cap * dx) ** 2 + (o[1] + t_cap * dy) ** 2
                t = np.minimum(t, np.where(r2 <= self.radius ** 2, t_cap, np.inf))
        return t

    def surface(self, q):
        rho = np.hypot(q[:, 0], q[:, 1])
        part = np.argmin(np.stack([np.abs(rho - self.radius), np.abs(q[:, 2]), np.abs(q[:, 2] - self.height)], 1), 1)
        on_side = (part == 0)[:, None]
        zeros = np.zeros(len(q))
        side = np.stack([q[:, 0] / np.maximum(rho, 1e-9), q[:, 1] / np.maximum(rho, 1e-9), zeros], 1)
        cap = np.stack([zeros, zeros, np.where(part == 1, -1.0, 1.0)], 1)
        uv_side = np.stack([self.radius * np.arctan2(q[:, 1], q[:, 0]), q[:, 2]], 1)
        return np.where(on_side, side, cap), np.where(on_side, uv_side, q[:, :2] + 211.0)


# ------------------------------------------------------------------------------------------- textures

TEX_SIZE = 512
N_TEXTURES = 16


def _value_noise(rng: np.random.Generator, cells: int, size: int) -> np.ndarray:
    """Periodic RGB value noise (size, size, 3) on a ``cells`` x ``cells`` lattice (``size`` a multiple)."""
    step = size // cells
    lattice = np.pad(rng.random((cells, cells, 3), dtype=np.float32), ((1, 2), (1, 2), (0, 0)), mode="wrap")
    up = cv2.resize(lattice, ((cells + 3) * step, (cells + 3) * step), interpolation=cv2.INTER_CUBIC)
    return up[step:step + size, step:step + size]


def _fractal_noise(rng: np.random.Generator, size: int) -> np.ndarray:
    octaves = [c for c in (4, 8, 16, 32, 64, 128, 256) if c <= size // 2]
    # Persistence close to 1 keeps the fine octaves strong: matching needs texture at the pixel scale.
    out = sum(0.85 ** k * _value_noise(rng, c, size) for k, c in enumerate(octaves))
    return out * rng.uniform(0.3, 1.0, size=3).astype(np.float32)


def _pattern(rng: np.random.Generator, size: int) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    angle = rng.uniform(0, np.pi)
    period = rng.uniform(8.0, 40.0)
    u = (np.cos(angle) * xx + np.sin(angle) * yy) / period
    v = (-np.sin(angle) * xx + np.cos(angle) * yy) / period
    patterns = (lambda: (np.floor(u) + np.floor(v)) % 2,                  # checkers
                lambda: 0.5 + 0.5 * np.sin(2 * np.pi * u),               # stripes
                lambda: (np.floor(u) % 2) * 0.5 + (np.floor(v * 1.7) % 2) * 0.5)  # plaid
    p = patterns[int(rng.integers(len(patterns)))]()
    colours = rng.uniform(0, 1, size=(2, 3))
    return colours[0] + p[..., None] * (colours[1] - colours[0])


@functools.lru_cache(maxsize=1)
def _photographs() -> tuple[np.ndarray, ...]:
    """RGB float images shipped with matplotlib (never downloaded); empty if none can be read."""
    photos = []
    for name in ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png", "logo2.png"):
        try:
            img = cv2.imread(str(cbook.get_sample_data(name, asfileobj=False)), cv2.IMREAD_UNCHANGED)
        except (OSError, ValueError):
            continue
        if img is None:
            continue
        img = img.astype(np.float64) / 255.0
        rgb = img[..., 2::-1]
        if img.shape[2] == 4:  # composite transparent logos over mid grey
            rgb = rgb * img[..., 3:] + 0.5 * (1 - img[..., 3:])
        photos.append(rgb)
    try:
        dem = np.load(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False))["elevation"]
        dem = (dem - dem.min()) / max(float(np.ptp(dem)), 1e-9)
        photos.append(colormaps["terrain"](dem)[..., :3])
    except (OSError, ValueError, KeyError):
        pass
    return tuple(photos)


def texture_bank(seed: int) -> tuple[np.ndarray, ...]:
    """The N_TEXTURES float32 (512, 512, 3) textures in [0, 1] shared by the scans of one seed (scans differ in
    which textures, offsets, scales and tints their surfaces use)."""
    return make_textures(np.random.default_rng(np.random.SeedSequence([seed, 0x7E8])), N_TEXTURES, _photographs())


def make_textures(rng: np.random.Generator, count: int, photos: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """``count`` float32 (512, 512, 3) textures in [0, 1], each a mix of a photograph, noise and a pattern."""
    textures = []
    for _ in range(count):
        parts = [_fractal_noise(rng, TEX_SIZE), _pattern(rng, TEX_SIZE)]
        weights = [rng.uniform(0.4, 1.0), rng.uniform(0.15, 0.5)]
        if photos:
            photo = photos[int(rng.integers(len(photos)))]
            h, w = photo.shape[:2]
            side = int(rng.uniform(0.35, 1.0) * min(h, w))
            top, left = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
            tile = TEX_SIZE // int(rng.choice([2, 4]))  # photo tiles of 1/2 or 1/4 of the texture, repeated
            crop = cv2.resize(np.ascontiguousarray(photo[top:top + side, left:left + side]), (tile, tile),
                              interpolation=cv2.INTER_AREA)
            crop = np.tile(crop[:, ::-1] if rng.random() < 0.5 else crop, (TEX_SIZE // tile, TEX_SIZE // tile, 1))
            parts.append(crop)
            weights.append(rng.uniform(0.6, 1.5))
        tex = sum(w * p for w, p in zip(weights, parts))
        lo, hi = np.percentile(tex[::4, ::4], [1, 99])
        textures.append(np.clip(0.08 + 0.84 * (tex - lo) / max(hi - lo, 1e-6), 0, 1).astype(np.float32))
    return tuple(textures)


def sample_texture(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping lookup of ``tex`` (S, S, 3) at texel coordinates ``uv`` (N, 2) -> (N, 3)."""
    size = tex.shape[0]
    i0 = np.floor(uv).astype(np.int64)
    f = (uv - i0)[..., None]
    x0, y0 = i0[:, 0] % size, i0[:, 1] % size
    x1, y1 = (x0 + 1) % size, (y0 + 1) % size
    top = tex[y0, x0] * (1 - f[:, 0]) + tex[y0, x1] * f[:, 0]
    bottom = tex[y1, x0] * (1 - f[:, 0]) + tex[y1, x1] * f[:, 0]
    return top * (1 - f[:, 1]) + bottom * f[:, 1]


# ---------------------------------------------------------------------------------------------- scene


@dataclass
class Scene:
    """Primitives (index 0 = background plane), textures, and lights: ``light_dirs`` (L, 3) unit vectors towards
    the lights, ``light_power`` (L,), ``ambient`` (L,); ``texel_mm`` = texture texel size in mm."""

    primitives: list[Primitive]
    seed: int
    light_dirs: np.ndarray
    light_power: np.ndarray
    ambient: np.ndarray
    texel_mm: float
    textures: tuple[np.ndarray, ...] | None = None  # texture_bank(seed), built on first shading

    def raycast(self, K: np.ndarray, extrinsic: np.ndarray, height: int, width: int
                ) -> tuple[np.ndarray, np.ndarray, RayGrid]:
        """Z-depth (H, W) in mm (inf = nothing hit), primitive id (H, W) (-1 = none) and the ray grid."""
        grid = RayGrid.from_camera(K, extrinsic, height, width)
        depth = np.full((height, width), np.inf)
        ids = np.full((height, width), -1, dtype=np.int64)
        for k, prim in enumerate(self.primitives):
            rows, cols = _screen_box(prim, K, extrinsic, height, width)
            if rows.start >= rows.stop or cols.start >= cols.stop:
                continue
            t = prim.intersect(*grid.crop(rows, cols).local(prim.frame, prim.origin))
            closer = t < depth[rows, cols]
            depth[rows, cols][closer] = t[closer]
            ids[rows, cols][closer] = k
        return depth, ids, grid

    def render_depth(self, K: np.ndarray, extrinsic: np.ndarray, height: int, width: int
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Float32 z-depth (H, W) in mm, 0 where invalid, and the validity mask (hit, inside DEPTH_RANGE)."""
        depth, _, _ = self.raycast(K, extrinsic, height, width)
        return valid_depth(depth)

    def albedo_normal(self, grid: RayGrid, depth: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Albedo (H, W, 3) and world normals facing the camera (H, W, 3) of the hits (zeros elsewhere)."""
        if self.textures is None:
            self.textures = texture_bank(self.seed)
        albedo = np.zeros(depth.shape + (3,), dtype=np.float32)
        normal = np.zeros(depth.shape + (3,))
        for k, prim in enumerate(self.primitives):
            ys, xs = np.nonzero(ids == k)
            if not len(ys):
                continue
            o, d = grid.local(prim.frame, prim.origin, ys, xs)
            n, uv = prim.surface(o + depth[ys, xs][:, None] * d)
            n = np.where((_dot(n, d) > 0)[:, None], -n, n)  # two-sided surfaces: face the camera
            normal[ys, xs] = n[:, :1] * prim.frame[:, 0] + n[:, 1:2] * prim.frame[:, 1] + n[:, 2:] * prim.frame[:, 2]
            albedo[ys, xs] = sample_texture(self.textures[prim.texture],
                                            uv / (self.texel_mm * prim.texel_scale) + prim.tex_offset) * prim.tint
        return albedo, normal

    def shade(self, albedo: np.ndarray, normal: np.ndarray, light: int) -> np.ndarray:
        """Lambertian image (H, W, 3) in [0, 1] under light ``light``."""
        lambert = np.clip(_dot(normal, self.light_dirs[light]), 0, None)
        gain = (self.ambient[light] + self.light_power[light] * lambert).astype(np.float32)
        return np.clip(albedo * gain[..., None], 0, 1)


def valid_depth(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d32 = depth.astype(np.float32)
    valid = np.isfinite(depth) & (d32 >= np.float32(DEPTH_RANGE[0])) & (d32 <= np.float32(DEPTH_RANGE[1]))
    return np.where(valid, d32, np.float32(0)), valid


def _screen_box(prim: Primitive, K: np.ndarray, E: np.ndarray, height: int, width: int) -> tuple[slice, slice]:
    """Pixel rows and columns containing the projection of the primitive's bounding sphere (conservative:
    the projection of the camera-aligned cube around it)."""
    centre, radius = prim.bound()
    everything = slice(0, height), slice(0, width)
    if not np.isfinite(radius):
        return everything
    c = E[:3, :3] @ centre + E[:3, 3]
    corners = c + radius * np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    if corners[:, 2].min() <= 1.0:
        return everything
    x = K[0, 0] * corners[:, 0] / corners[:, 2] + K[0, 1] * corners[:, 1] / corners[:, 2] + K[0, 2]
    y = K[1, 1] * corners[:, 1] / corners[:, 2] + K[1, 2]
    return (slice(max(int(np.floor(y.min())), 0), min(int(np.ceil(y.max())) + 1, height)),
            slice(max(int(np.floor(x.min())), 0), min(int(np.ceil(x.max())) + 1, width)))


def _scan_rng(seed: int, scan: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(scan.encode())]))


def make_lights(n_lights: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DTU-like lighting conditions (same for every scan): directions (L, 3), power (L,), ambient (L,)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x119]))
    k = np.arange(n_lights)
    azimuth = 2 * np.pi * k / max(n_lights - 1, 1) + rng.uniform(-0.3, 0.3, n_lights)
    polar = np.deg2rad(np.where(k == n_lights - 1, 5.0, rng.uniform(25.0, 55.0, n_lights)))
    dirs = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), -np.cos(polar)], 1)
    return dirs, rng.uniform(0.55, 0.9, n_lights), rng.uniform(0.15, 0.4, n_lights)


def make_scene(scan: str, seed: int, image_size: tuple[int, int], n_lights: int = 7,
               textures: tuple[np.ndarray, ...] | None = None) -> Scene:
    """The procedural scene of ``scan`` (deterministic in ``seed`` and the scan name); ``textures`` is
    ``texture_bank(seed)`` if already built (else built when first shaded).

    Background plane at z ~ 120 mm facing the cameras (which sit at z < 0), 4-7 objects standing on it within
    110 mm of the axis and rising at most ~150 mm towards the cameras: the depths seen fall in ~480-880 mm, inside
    DEPTH_RANGE (a pixel outside it would be masked out).
    """
    rng = _scan_rng(seed, scan)

    def tex_kwargs():
        return {"texture": int(rng.integers(N_TEXTURES)), "texel_scale": float(rng.uniform(0.8, 1.6)),
                "tex_offset": rng.uniform(0, TEX_SIZE, 2), "tint": rng.uniform(0.75, 1.0, 3)}

    ground_z = rng.uniform(110.0, 130.0)
    tilt = rng.normal(0.0, 0.06, 2)
    ground_n = np.array([tilt[0], tilt[1], -1.0])
    prims: list[Primitive] = [Plane(np.array([0.0, 0.0, ground_z]), _frame(ground_n, rng.uniform(0, 2 * np.pi)),
                                    **tex_kwargs())]
    up = ground_n / np.linalg.norm(ground_n)  # towards the cameras
    builders = (_make_box, _make_sphere, _make_cylinder, _make_quad)
    for _ in range(int(rng.integers(4, 8))):
        r = 110.0 * np.sqrt(rng.random())
        a = rng.uniform(0, 2 * np.pi)
        foot = np.array([r * np.cos(a), r * np.sin(a), ground_z])
        prims.append(builders[int(rng.integers(len(builders)))](rng, foot, up, tex_kwargs()))
    dirs, power, ambient = make_lights(n_lights, seed)
    # Texels ~1.25 image pixels at 600 mm, so the texture detail scales with the rendering resolution.
    texel_mm = 1.25 * 600.0 / (2.26 * image_size[1])
    return Scene(prims, seed, dirs, power, ambient, texel_mm, textures)


def _make_box(rng, foot, up, tex):
    half = np.array([rng.uniform(15, 50), rng.uniform(15, 50), rng.uniform(15, 60)])
    frame = _frame(up + rng.normal(0, 0.08, 3), rng.uniform(0, 2 * np.pi))
    return Box(foot + frame[:, 2] * half[2] * 0.95, frame, half=half, **tex)


def _make_sphere(rng, foot, up, tex):
    radius = rng.uniform(20, 60)
    return Sphere(foot + up * radius * 0.8, _frame(rng.normal(size=3), 0.0), radius=radius, **tex)


def _make_cylinder(rng, foot, up, tex):
    radius = rng.uniform(15, 40)
    if rng.random() < 0.5:  # upright
        frame = _frame(up + rng.normal(0, 0.05, 3), rng.uniform(0, 2 * np.pi))
        return Cylinder(foot - up * 2.0, frame, radius=radius, height=rng.uniform(30, 120), **tex)
    height = rng.uniform(50, 140)
    axis = _frame(up, rng.uniform(0, 2 * np.pi))[:, 0]
    frame = _frame(axis, rng.uniform(0, 2 * np.pi))
    return Cylinder(foot + up * radius * 0.9 - axis * height / 2, frame, radius=radius, height=height, **tex)


def _make_quad(rng, foot, up, tex):
    lean = _frame(up, rng.uniform(0, 2 * np.pi))[:, 0]
    tilt = rng.uniform(0.35, 1.05)
    normal = up * np.cos(tilt) + lean * np.sin(tilt)
    half = np.array([rng.uniform(30, 70), rng.uniform(30, 70)])
    return Quad(foot + up * rng.uniform(40, 75), _frame(normal, rng.uniform(0, 2 * np.pi)), half=half, **tex)


# ----------------------------------------------------------------------------------------------- pairs


def depth_view_scores(cams: list[ViewCamera], depths: np.ndarray, points: int = 500) -> np.ndarray:
    """Scores (V, V) of source j for reference i (diagonal -inf) from image-size depth maps (V, H, W), 0 = invalid,
    using about ``points`` pixels of every reference on a regular grid."""
    n, height, width = depths.shape
    stride = max(1, int(np.sqrt(height * width / points)))
    R = np.stack([c.extrinsic[:3, :3] for c in cams])
    t = np.stack([c.extrinsic[:3, 3] for c in cams])
    K = np.stack([c.K for c in cams])
    centres = np.stack([c.centre for c in cams])
    ys, xs = np.mgrid[0:height:stride, 0:width:stride]
    scores = np.full((n, n), -np.inf)
    for i, cam in enumerate(cams):
        d = depths[i, ys, xs]
        keep = d > 0
        y_n = (ys[keep] - cam.K[1, 2]) / cam.K[1, 1]
        x_n = (xs[keep] - cam.K[0, 2] - cam.K[0, 1] * y_n) / cam.K[0, 0]
        X_cam = np.stack([x_n, y_n, np.ones_like(x_n)], 1) * d[keep][:, None]
        X = np.einsum("pi,ij->pj", X_cam - t[i], R[i])                   # (P, 3) world
        Xs = np.einsum("vij,pj->vpi", R, X) + t[:, None]                 # (V, P, 3) in every camera
        z = Xs[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.rint(K[:, None, 1, 1] * Xs[..., 1] / z + K[:, None, 1, 2])
            u = np.rint((K[:, None, 0, 0] * Xs[..., 0] + K[:, None, 0, 1] * Xs[..., 1]) / z + K[:, None, 0, 2])
        inside = (z > 0) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
        seen = depths[np.arange(n)[:, None], np.where(inside, v, 0).astype(int), np.where(inside, u, 0).astype(int)]
        visible = inside & (seen > 0) & (np.abs(seen - z) < 0.01 * z)
        r_ref = centres[i] - X
        r_src = centres[:, None] - X[None]
        cos = np.einsum("pi,vpi->vp", r_ref, r_src) / (np.linalg.norm(r_ref, axis=1) * np.linalg.norm(r_src, axis=2))
        theta = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        scores[i] = np.sum(np.where(visible, view_pair_score(theta), 0.0), axis=1)
        scores[i, i] = -np.inf
    return scores




# ------------------------------------------------------------------------------------------ generation


def _params(scans, image_size, n_views, lights, seed, n_sources, raw_images=False) -> dict:
    params = {"version": GENERATOR_VERSION, "scans": [str(s) for s in scans],
              "image_size": [int(image_size[0]), int(image_size[1])], "n_views": int(n_views),
              "lights": int(lights), "seed": int(seed), "n_sources": int(n_sources)}
    if raw_images:
        params["raw_images"] = True
    return params


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _clear_previous(root: Path) -> None:
    ours = (root / MANIFEST).is_file() or (root / PARTIAL).is_file()
    present = [d for d in LAYOUT_DIRS if (root / d).exists()]
    if present and not ours:
        raise MVSDataError(f"{root}: holds {', '.join(present)} but no {MANIFEST}; refusing to overwrite data "
                           f"the synthetic generator did not write")
    for d in present:
        shutil.rmtree(root / d)
    (root / MANIFEST).unlink(missing_ok=True)


def generate_dtu_like(
    root: str | Path,
    scans: tuple[str, ...] | list[str] = DEFAULT_SCANS,
    image_size: tuple[int, int] = (128, 192),
    n_views: int = 49,
    lights: int = 7,
    seed: int = 0,
    n_sources: int = 10,
    raw_images: bool = False,
) -> Path:
    """Write a synthetic data set in the DTU training layout under ``root`` and return ``root``.

    ``raw_images``: also write ``Rectified_raw/`` at the raw size (high-resolution training reads its centre crop of
    twice the image size).

    ``image_size`` = (H, W) of the rectified images; raw depth maps are at DTU's raw size (see module docstring).
    Cached: the manifest ``synthetic_dtu.json`` (all parameters + version) is written last; a call with the same
    parameters returns at once, different parameters regenerate (only over data this generator wrote).
    """
    root = Path(root)
    params = _params(scans, image_size, n_views, lights, seed, n_sources, raw_images)
    manifest = root / MANIFEST
    if manifest.is_file() and _read_json(manifest) == params:
        return root
    if n_views < 2 or lights < 1 or n_sources < 1 or not params["scans"]:
        raise ValueError(f"need n_views >= 2, lights >= 1, n_sources >= 1 and a scan, got {params}")
    root.mkdir(parents=True, exist_ok=True)
    _clear_previous(root)
    (root / PARTIAL).write_text(json.dumps(params))

    height, width = params["image_size"]
    my, mx, (raw_h, raw_w) = raw_geometry((height, width))
    cams = make_cameras(n_views, (height, width), seed)
    for vid, cam in enumerate(cams):
        K_file = cam.K.copy()
        K_file[:2] /= CAM_TO_IMAGE
        write_cam_file(cam_path(root, vid), Camera(cam.extrinsic, K_file, DEPTH_MIN, DEPTH_INTERVAL))

    textures = texture_bank(seed)

    def render_scan(scan: str) -> np.ndarray:
        scene = make_scene(scan, seed, (height, width), lights, textures)
        depths = np.zeros((n_views, height, width), dtype=np.float32)
        crop = (slice(2 * my, 2 * (my + height), 2), slice(2 * mx, 2 * (mx + width), 2))
        for vid, cam in enumerate(cams):
            paths = [dtu_paths(root, scan, vid, light) for light in range(lights)]
            depth, ids, grid = scene.raycast(raw_camera(cam.K, my, mx), cam.extrinsic, raw_h, raw_w)
            raw_depth, raw_valid = valid_depth(depth)
            write_pfm(paths[0]["depth"], raw_depth)
            write_image(paths[0]["mask"], raw_valid.astype(np.uint8) * 255)
            # The image pixels are the raw pixels the reader keeps: even rows/columns inside the crop.
            albedo, normal = scene.albedo_normal(grid.crop(*crop), depth[crop], ids[crop])
            depths[vid] = raw_depth[crop]
            for light, p in enumerate(paths):
                write_image(p["image"], scene.shade(albedo, normal, light))
            if raw_images:
                raw_albedo, raw_normal = scene.albedo_normal(grid, depth, ids)
                for light, p in enumerate(paths):
                    p["raw_image"].parent.mkdir(parents=True, exist_ok=True)
                    write_image(p["raw_image"], scene.shade(raw_albedo, raw_normal, light))
        return depth_view_scores(cams, depths)

    # numpy and PNG encoding release the GIL: two scans at a time use both cores.
    with ThreadPoolExecutor(max_workers=2) as pool:
        scores = sum(pool.map(render_scan, params["scans"]))

    write_pair_file(root / "Cameras" / "pair.txt", best_sources(scores, min(n_sources, n_views - 1)))
    manifest.write_text(json.dumps(params, indent=1))
    (root / PARTIAL).unlink()
    return root


class SyntheticDTU:
    """The embedded data set as a generator of folders: :meth:`folder` names the folder of ``parent`` that holds the
    set for these parameters and scans (``128x192-49v-7l-10src-seed0-<hash>``), :meth:`__call__` generates it there
    when it is not complete. Sets with other parameters live in other folders, so jobs of a sweep over generator
    options never overwrite each other's data; the data module locks the folder while it reads it."""

    def __init__(self, image_size: tuple[int, int] = (128, 192), n_views: int = 49, lights: int = 7,
                 n_sources: int = 10, seed: int = 0, raw_images: bool = False):
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.n_views, self.lights, self.n_sources = int(n_views), int(lights), int(n_sources)
        self.seed, self.raw_images = int(seed), bool(raw_images)

    def params(self, scans) -> dict:
        """The generator's manifest for ``scans``: every parameter and the generator version."""
        return _params(scans, self.image_size, self.n_views, self.lights, self.seed, self.n_sources,
                       self.raw_images)

    def folder(self, parent: str | Path, scans) -> Path:
        params = self.params(scans)
        digest = zlib.crc32(json.dumps(params, sort_keys=True).encode()) & 0xFFFFFFFF
        height, width = self.image_size
        name = (f"{height}x{width}-{self.n_views}v-{self.lights}l-{self.n_sources}src-seed{self.seed}"
                f"{'-raw' if self.raw_images else ''}-{digest:08x}")
        return Path(parent) / name

    def is_complete(self, folder: str | Path) -> bool:
        """Whether ``folder`` holds a finished set (its manifest, written last, is there)."""
        return (Path(folder) / MANIFEST).is_file()

    def __call__(self, parent: str | Path, scans) -> Path:
        folder = self.folder(parent, scans)
        return generate_dtu_like(folder, scans=scans, image_size=self.image_size, n_views=self.n_views,
                                 lights=self.lights, seed=self.seed, n_sources=self.n_sources,
                                 raw_images=self.raw_images)
