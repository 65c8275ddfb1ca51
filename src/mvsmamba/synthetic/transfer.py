"""Domain-randomised scenes for pretraining that transfers to real photographs, in the low-res BlendedMVS layout.

The DTU-like generator (:mod:`.generator`) draws one kind of scene under one rig; this one randomises what differs
between such scenes and real ones, per scene (deterministic in the data set's ``seed`` and the scene's name):

* geometry: 8-40 boxes, spheres, cylinders, thin panels and thin rods (0.5-2 % of their depth across) floating
  in the reference view's frustum, in front of an optional back wall and floor; they occlude each other;
* depth: the nearest surface at a log-uniform absolute distance (0.5-50 scene units), the scene 1.3-8 times as
  deep as it is near; each view's cam file brackets its depths with a random slack, as sparse points would;
* cameras: one pinhole camera per scene (focal length 0.7-2.2 image widths, principal point near the centre, image
  size from the setting's list, portrait ones included), views as a stereo-like parallel rig, an orbit around
  the scene or free poses, with baselines from stereo-like (1.5 % of the depth) to DTU-like wide (45 %);
* appearance: textures from the photographs installed packages ship (an allow-list: never a calibrated or stereo
  image), fractal noise, patterns, repetitive fine patterns and nearly uniform (low-texture) surfaces, a texel
  covering 1-4 pixels; a point light with soft shadows (a shadow map) and Blinn-Phong highlights, plus ambient light;
* sensor, per view: exposure, white balance, tone curve, blur, read and shot noise, JPEG at quality 35-95.

Scenes are named ``<setting>_<index>``; the setting fixes the families they draw from. ``train`` is what
pretraining sees; ``heldout`` has other textures (other photographs, other procedural families), other geometry
(a room of larger objects on the floor instead of a floating clutter) and other baselines (the gaps between the
training ranges), for validation that measures transfer rather than memory.

Without ``specular`` and ``sensor`` the images are view-consistent (Lambertian with shadows: functions of the 3D
point only), which the warp tests use; with them the true depth still explains the images far better than any
other.
"""
from __future__ import annotations

import functools
import importlib.util
import json
import os
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image  # Pillow reads the photographs' colour profiles without libpng's warnings

from mvsmamba.data.blendedmvs import blendedmvs_paths
from mvsmamba.data.io import (
    Camera,
    MVSDataError,
    write_cam_file,
    write_image,
    write_pair_file,
    write_pfm,
)
from mvsmamba.data.sample import SIZE_MULTIPLE, best_sources
from mvsmamba.synthetic.dtu_like import (
    _read_json,
    TEX_SIZE,
    Box,
    Cylinder,
    Quad,
    RayGrid,
    Scene,
    Sphere,
    ViewCamera,
    _dot,
    _fractal_noise,
    _frame,
    look_at,
    _pattern,
    depth_view_scores,
)
from mvsmamba.utils.resolvers import scene_names

__all__ = [
    "SETTINGS",
    "TRANSFER_VERSION",
    "Setting",
    "SyntheticTransfer",
    "generate_transfer",
    "make_transfer_scene",
    "photo_files",
    "scene_names",
]

TRANSFER_VERSION = 1
MANIFEST = "synthetic_transfer.json"
DEPTH_NUM = 192
N_BANK = 24  # textures per setting


# ------------------------------------------------------------------------------------------ settings


@dataclass(frozen=True)
class Setting:
    """The families one kind of scene draws from (ranges are (low, high); baselines are fractions of the median
    depth, drawn log-uniformly from one of the intervals)."""

    photos: tuple[str, ...]                       # allow-listed photographs ("package:file")
    procedural: tuple[str, ...]                   # procedural texture families (PROCEDURAL)
    layout: str                                   # "clutter" or "room"
    n_objects: tuple[int, int]
    baselines: tuple[tuple[float, float], ...]
    depth_ratio: tuple[float, float] = (1.3, 8.0)  # farthest / nearest surface
    rigs: tuple[str, ...] = ("stereo", "orbit", "free")


#: photographs that skimage and matplotlib ship in their wheels; skimage's motorcycle pair (a calibrated stereo
#: image with ground truth) and every other image with known geometry stay out
TRAIN_PHOTOS = ("skimage:astronaut.png", "skimage:chelsea.png", "skimage:coffee.png", "skimage:camera.png",
                "skimage:coins.png", "skimage:gravel.png", "skimage:grass.png", "skimage:page.png", "skimage:ihc.png",
                "skimage:retina.jpg", "matplotlib:grace_hopper.jpg")
HELDOUT_PHOTOS = ("skimage:rocket.jpg", "skimage:brick.png", "skimage:moon.png", "skimage:text.png",
                  "skimage:cell.png", "matplotlib:Minduka_Present_Blue_Pack.png", "matplotlib:logo2.png")

SETTINGS = {
    "train": Setting(TRAIN_PHOTOS, ("noise", "pattern", "fine_pattern", "flat"), "clutter", (8, 40),
                     ((0.015, 0.06), (0.12, 0.45))),
    "heldout": Setting(HELDOUT_PHOTOS, ("blobs", "dots", "flat"), "room", (4, 12), ((0.06, 0.12),)),
}


def setting_name(scene: str) -> str:
    """The setting a scene's name (``<setting>_<index>``) names; MVSDataError for any other name."""
    prefix = scene.rsplit("_", 1)[0]
    if prefix not in SETTINGS:
        raise MVSDataError(f"scene {scene!r}: transfer scenes are named <setting>_<index> with setting one of "
                           f"{', '.join(SETTINGS)}")
    return prefix


# ------------------------------------------------------------------------------------------ textures


def _package_dir(package: str) -> Path:
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise MVSDataError(f"the transfer generator's textures need the photographs {package} ships "
                           f"(pip install {'scikit-image' if package == 'skimage' else package})")
    return Path(next(iter(spec.submodule_search_locations)))


def photo_files(names: Sequence[str]) -> list[Path]:
    """The files of allow-listed photographs ("skimage:coffee.png") in the installed packages."""
    folders = {"skimage": lambda: _package_dir("skimage") / "data",
               "matplotlib": lambda: _package_dir("matplotlib") / "mpl-data" / "sample_data"}
    paths = []
    for name in names:
        package, file = name.split(":", 1)
        path = folders[package]() / file
        if not path.is_file():
            raise MVSDataError(f"{path}: photograph {name} is not installed (the transfer generator's textures)")
        paths.append(path)
    return paths


@functools.lru_cache(maxsize=4)
def read_photos(names: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """The allow-listed photographs (a tuple: cached) as float32 (H, W, 3) RGB in [0, 1], transparent parts over
    mid grey; shared arrays, never to be written to."""
    photos = []
    for path in photo_files(names):
        try:
            with Image.open(path) as img:
                rgba = np.asarray(img.convert("RGBA"), dtype=np.float32) / 255.0
        except OSError as error:
            raise MVSDataError(f"{path}: cannot read the photograph ({error})") from None
        # transparent logos over mid grey
        photos.append(np.ascontiguousarray(rgba[..., :3] * rgba[..., 3:] + 0.5 * (1 - rgba[..., 3:])))
    return tuple(photos)


def _normalise(tex: np.ndarray, low: float, high: float) -> np.ndarray:
    lo, hi = np.percentile(tex[::4, ::4], [1, 99])
    return np.clip(low + (high - low) * (tex - lo) / max(hi - lo, 1e-6), 0, 1).astype(np.float32)


def _fine_pattern(rng: np.random.Generator, size: int) -> np.ndarray:
    """Repetitive texture: checkers or stripes of a 3-8 texel period (ambiguous matches)."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    period = float(rng.choice([3, 4, 5, 6, 8]))
    angle = float(rng.choice([0.0, np.pi / 2, rng.uniform(0, np.pi)]))
    u = (np.cos(angle) * xx + np.sin(angle) * yy) / period
    v = (-np.sin(angle) * xx + np.cos(angle) * yy) / period
    p = (np.floor(u) + np.floor(v)) % 2 if rng.random() < 0.5 else 0.5 + 0.5 * np.sin(2 * np.pi * u)
    colours = rng.uniform(0, 1, size=(2, 3))
    return colours[0] + p[..., None] * (colours[1] - colours[0])


def _flat(rng: np.random.Generator, size: int) -> np.ndarray:
    """Nearly uniform surface: one colour with 1-3 % noise (low texture)."""
    return rng.uniform(0.15, 0.9, 3) + rng.uniform(0.01, 0.03) * (_fractal_noise(rng, size) - 0.5)


def _blobs(rng: np.random.Generator, size: int) -> np.ndarray:
    """Two colours split by thresholded smooth noise (held-out family)."""
    noise = _fractal_noise(rng, size).mean(2)
    p = (noise > np.median(noise)).astype(np.float32)
    p = cv2.GaussianBlur(p, (0, 0), rng.uniform(0.5, 2.0))
    colours = rng.uniform(0, 1, size=(2, 3))
    return colours[0] + p[..., None] * (colours[1] - colours[0])


def _dots(rng: np.random.Generator, size: int) -> np.ndarray:
    """Random discs on a plain ground (held-out family)."""
    tex = np.ones((size, size, 3), np.float32) * rng.uniform(0.1, 0.9, 3).astype(np.float32)
    for _ in range(int(rng.integers(60, 300))):
        centre = tuple(int(c) for c in rng.integers(0, size, 2))
        cv2.circle(tex, centre, int(rng.integers(2, 14)), tuple(float(c) for c in rng.uniform(0, 1, 3)), -1)
    return tex


#: procedural texture families: (rng, size) -> (size, size, 3) float
PROCEDURAL: dict[str, Callable[[np.random.Generator, int], np.ndarray]] = {
    "noise": _fractal_noise, "pattern": _pattern, "fine_pattern": _fine_pattern, "flat": _flat,
    "blobs": _blobs, "dots": _dots}


def _photo_texture(rng: np.random.Generator, photo: np.ndarray, size: int) -> np.ndarray:
    h, w = photo.shape[:2]
    side = int(rng.uniform(0.3, 1.0) * min(h, w))
    top, left = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
    crop = cv2.resize(np.ascontiguousarray(photo[top:top + side, left:left + side]), (size, size),
                      interpolation=cv2.INTER_AREA)
    return crop[:, ::-1] if rng.random() < 0.5 else crop


@functools.lru_cache(maxsize=2)
def transfer_textures(setting_name: str, seed: int) -> tuple[np.ndarray, ...]:
    """The setting's N_BANK float32 (512, 512, 3) textures in [0, 1]: half photographs (mixed with a little noise),
    half procedural, with a few nearly uniform ones whatever the families."""
    setting = SETTINGS[setting_name]
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(setting_name.encode()), 0x7E3]))
    photos = read_photos(setting.photos)
    bank = []
    for k in range(N_BANK):
        if k % 2 == 0:
            tex = _photo_texture(rng, photos[(k // 2) % len(photos)], TEX_SIZE)
            tex = tex + rng.uniform(0.0, 0.25) * (_fractal_noise(rng, TEX_SIZE) - 0.5)
            bank.append(_normalise(tex, 0.05, 0.95))
        else:
            family = setting.procedural[(k // 2) % len(setting.procedural)]
            tex = PROCEDURAL[family](rng, TEX_SIZE)
            bank.append(np.clip(tex, 0, 1).astype(np.float32) if family == "flat" else _normalise(tex, 0.05, 0.95))
    return tuple(bank)


# -------------------------------------------------------------------------------------------- scenes


@dataclass
class Material:
    """Blinn-Phong highlight of one primitive: strength ``ks`` (0 = matte) and ``shininess``."""

    ks: float
    shininess: float


@dataclass
class TransferScene:
    """Primitives with materials, a point light and the scene's cameras (world units are the scene's own)."""

    scene: Scene                    # the primitives and the texture bank (raycasting and albedo)
    materials: list[Material]
    light: np.ndarray               # (3,) point light position
    light_colour: np.ndarray        # (3,)
    ambient: float
    cameras: list[ViewCamera]
    image_size: tuple[int, int]
    shadow: ShadowMap
    rig: str = ""                   # the rig the cameras stand in (RIGS: "stereo", "orbit", "free")


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def _rotation(rng: np.random.Generator, degrees: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.normal(0.0, degrees))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _stereo_pose(rng, i, n_views, baseline, target):
    """Parallel to the reference, on a jittered grid in the image plane."""
    offset = np.array([(i % 4) - 1.5, (i // 4) - 0.5, 0.0]) * baseline + rng.normal(0, 0.15 * baseline, 3)
    E = np.eye(4)
    E[:3, :3] = _rotation(rng, 1.0)
    E[:3, 3] = -E[:3, :3] @ offset
    return E


def _aimed_pose(rng, centre, target, z_median):
    E = look_at(centre, target + rng.normal(0, 0.05 * z_median, 3))
    E[:3, :3] = _rotation(rng, 1.5) @ E[:3, :3]
    E[:3, 3] = -E[:3, :3] @ centre
    return E


def _orbit_pose(rng, i, n_views, baseline, target):
    """On a circle around the scene's centre, looking at it."""
    angle = 2 * np.pi * i / (n_views - 1) + rng.uniform(-0.3, 0.3)
    radius = baseline * rng.uniform(0.6, 1.4)
    centre = np.array([radius * np.cos(angle), 0.5 * radius * np.sin(angle), rng.normal(0, 0.1) * baseline])
    return _aimed_pose(rng, centre, target, target[2])


def _free_pose(rng, i, n_views, baseline, target):
    """Anywhere within about twice the baseline, looking at the scene's centre."""
    return _aimed_pose(rng, rng.normal(0, baseline, 3) * np.array([1.0, 0.6, 0.5]), target, target[2])


#: rigs: (rng, view index, views, baseline, target (3,)) -> world->camera (4, 4) of that view
RIGS = {"stereo": _stereo_pose, "orbit": _orbit_pose, "free": _free_pose}


def _depth_span(scene: Scene, cam: ViewCamera, height: int, width: int) -> tuple[float, float] | None:
    """(nearest, farthest) z-depth that ``cam`` sees at full resolution, None when it sees no surface."""
    depth = scene.raycast(cam.K, cam.extrinsic, height, width)[0]
    seen = depth[np.isfinite(depth) & (depth > 0)]
    return (float(seen.min()), float(seen.max())) if seen.size else None


class ClearView:
    """Accepts a source camera that keeps clear of the surfaces: its nearest surface at least ``clearance`` times
    the reference's nearest and its far/near at most the reference's far/near divided by ``clearance``, so every
    view's depth range stays within a bound of the reference's (a camera next to an object spans 1000s x)."""

    def __init__(self, scene: Scene, reference: ViewCamera, image_size: tuple[int, int], clearance: float):
        self.scene, self.image_size, self.clearance = scene, image_size, float(clearance)
        near, far = _depth_span(scene, reference, *image_size)
        self.min_near, self.max_ratio = self.clearance * near, far / near / self.clearance

    def __call__(self, cam: ViewCamera) -> bool:
        span = _depth_span(self.scene, cam, *self.image_size)
        return span is not None and span[0] >= self.min_near and span[1] / span[0] <= self.max_ratio


#: a rejected pose is redrawn at this fraction of the previous baseline (towards the reference's clear position)
CLEARANCE_SHRINK = 0.8
CLEARANCE_TRIES = 16


def _cameras(rng: np.random.Generator, setting: Setting, n_views: int, K: np.ndarray, z_median: float,
             clear: Callable[[ViewCamera], bool] | None = None) -> tuple[str, list[ViewCamera]]:
    """The rig's name and its cameras: view 0 at the origin looking down +z (y down); the others by the rig, at the
    drawn baseline. ``clear``: a test a source camera must pass, else its pose is redrawn (from the same rng) at a
    shrinking baseline; None draws each pose once (the scenes of the shipped checkpoint's data)."""
    low, high = setting.baselines[int(rng.integers(len(setting.baselines)))]
    baseline = _log_uniform(rng, low, high) * z_median
    rig = setting.rigs[int(rng.integers(len(setting.rigs)))]
    pose = RIGS[rig]
    target = np.array([0.0, 0.0, z_median])
    cams = [ViewCamera(K.copy(), np.eye(4))]
    for i in range(1, n_views):
        for attempt in range(CLEARANCE_TRIES if clear is not None else 1):
            E = pose(rng, i, n_views, baseline * CLEARANCE_SHRINK ** attempt, target)
            Kv = K.copy()
            Kv[:2, :2] *= 1.0 + rng.uniform(-0.01, 0.01)  # slight zoom differences
            cam = ViewCamera(Kv, E)
            if clear is None or clear(cam):
                break
        else:
            raise MVSDataError(f"no pose of view {i} of the {rig} rig keeps clear of the surfaces in "
                               f"{CLEARANCE_TRIES} draws")
        cams.append(cam)
    return rig, cams


def _material(rng: np.random.Generator) -> Material:
    return Material(float(rng.uniform(0.05, 0.6)) if rng.random() < 0.5 else 0.0, _log_uniform(rng, 5.0, 200.0))


def _texture_args(rng: np.random.Generator, depth: float, focal: float) -> dict:
    texel = depth * _log_uniform(rng, 1.0, 4.0) / focal  # a texel covers 1-4 pixels at that depth (no aliasing)
    return {"texture": int(rng.integers(N_BANK)), "texel_scale": texel, "tex_offset": rng.uniform(0, TEX_SIZE, 2),
            "tint": rng.uniform(0.6, 1.0, 3)}


def _box(rng, centre, size, frame, tex):
    return Box(centre, frame, half=size * rng.uniform(0.2, 0.6, 3), **tex)


def _sphere(rng, centre, size, frame, tex):
    return Sphere(centre, frame, radius=size * rng.uniform(0.25, 0.55), **tex)


def _cylinder(rng, centre, size, frame, tex):
    height = size * rng.uniform(0.5, 1.5)
    return Cylinder(centre - frame[:, 2] * height / 2, frame, radius=size * rng.uniform(0.15, 0.45), height=height,
                    **tex)


def _panel(rng, centre, size, frame, tex):  # a thin plate
    return Quad(centre, frame, half=size * rng.uniform(0.3, 0.8, 2), **tex)


def _rod(rng, centre, size, frame, tex):  # a thin structure, 0.5-2 % of its depth across
    length = size * rng.uniform(2.0, 6.0)
    return Cylinder(centre - frame[:, 2] * length / 2, frame, radius=centre[2] * rng.uniform(0.0025, 0.01),
                    height=length, **tex)


#: object kinds: (rng, centre (3,), size, frame (3, 3), texture arguments) -> primitive
OBJECTS = {"box": _box, "sphere": _sphere, "cylinder": _cylinder, "panel": _panel, "rod": _rod}
#: the kinds each layout draws from, uniformly (a kind listed twice is drawn twice as often)
OBJECT_KINDS = {"clutter": ("box", "sphere", "cylinder", "panel", "rod", "rod"),
                "room": ("box", "box", "sphere", "cylinder", "rod")}


def _object(rng: np.random.Generator, kind: str, centre: np.ndarray, size: float, tex: dict):
    return OBJECTS[kind](rng, centre, size, _frame(rng.normal(size=3), rng.uniform(0, 2 * np.pi)), tex)


def _unproject(K: np.ndarray, u: float, v: float, z: float) -> np.ndarray:
    return z * np.linalg.solve(K, np.array([u, v, 1.0]))


def make_transfer_scene(name: str, seed: int, image_sizes: Sequence[Sequence[int]], n_views: int,
                        camera_clearance: float = 0.0) -> TransferScene:
    """The scene ``name`` (``<setting>_<index>``) of data set ``seed``: geometry, light and cameras.

    ``camera_clearance`` in (0, 1] keeps every source camera clear of the surfaces (:class:`ClearView`: each view's
    depth range within a bound of the reference's); 0 draws the poses as version 1 did, the same scenes bit for bit
    (the data the shipped checkpoint was trained on)."""
    if not 0.0 <= camera_clearance <= 1.0:
        raise MVSDataError(f"camera_clearance must be within [0, 1] (0 = off), got {camera_clearance}")
    setting = SETTINGS[setting_name(name)]
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(name.encode()), 0x5CE]))
    height, width = (int(s) for s in image_sizes[int(rng.integers(len(image_sizes)))])
    focal = width * rng.uniform(0.7, 2.2)
    K = np.array([[focal, 0.0, (width - 1) / 2 + rng.uniform(-0.02, 0.02) * width],
                  [0.0, focal * (1 + rng.uniform(-0.003, 0.003)), (height - 1) / 2 + rng.uniform(-0.02, 0.02) * height],
                  [0.0, 0.0, 1.0]])
    z_near = _log_uniform(rng, 0.5, 50.0)
    z_far = z_near * _log_uniform(rng, *setting.depth_ratio)
    z_median = float(np.sqrt(z_near * z_far))
    half_w, half_h = width / (2 * focal), height / (2 * focal)  # tangent of the half fields of view

    prims, materials = [], []

    def add(prim, material=None):
        prims.append(prim)
        materials.append(material or _material(rng))

    room = setting.layout == "room"
    floor_y = z_median * half_h * rng.uniform(0.3, 0.9)
    if room or rng.random() < 0.8:  # back wall, facing the cameras, tilted up to ~25 degrees
        normal = np.array([rng.normal(0, 0.25), rng.normal(0, 0.25), -1.0])
        wall_half = np.array([3.0, 3.0]) * z_far * max(half_w, half_h) * 1.5
        add(Quad(np.array([0.0, 0.0, z_far]), _frame(normal, rng.uniform(0, 2 * np.pi)), half=wall_half,
                 **_texture_args(rng, z_far, focal)))
    has_floor = room or rng.random() < 0.6
    if has_floor:  # below the cameras (y down), from behind them to the wall
        normal = np.array([rng.normal(0, 0.05), -1.0, rng.normal(0, 0.05)])
        add(Quad(np.array([0.0, floor_y, z_far / 2]), _frame(normal, 0.0), half=np.array([z_far * 0.75, 3.0 * z_far]),
                 **_texture_args(rng, z_median, focal)))
    kinds = OBJECT_KINDS[setting.layout]
    for _ in range(int(rng.integers(setting.n_objects[0], setting.n_objects[1] + 1))):
        kind = kinds[int(rng.integers(len(kinds)))]
        z = _log_uniform(rng, z_near, z_far * 0.9)
        u, v = rng.uniform(-0.1, 1.1) * width, rng.uniform(-0.1, 1.1) * height
        size = z * _log_uniform(rng, 0.05, 0.3) * (2.0 if room else 1.0)
        centre = _unproject(K, u, v, z)
        if room and has_floor and kind != "rod":  # standing on the floor
            centre[1] = floor_y - size * 0.45
        add(_object(rng, kind, centre, size, _texture_args(rng, z, focal)))
    if rng.random() < 0.7:  # something near the cameras: strong occlusions and a wide depth range
        z = z_near
        add(_object(rng, kinds[int(rng.integers(len(kinds)))], _unproject(K, rng.uniform(0, width),
                                                                          rng.uniform(0, height), z),
                    z * _log_uniform(rng, 0.05, 0.2), _texture_args(rng, z, focal)))

    scene = Scene(prims, seed, np.zeros((1, 3)), np.ones(1), np.zeros(1), 1.0,
                  transfer_textures(setting_name(name), seed))
    clear = ClearView(scene, ViewCamera(K, np.eye(4)), (height, width), camera_clearance) if camera_clearance else None
    rig, cameras = _cameras(rng, setting, n_views, K, z_median, clear)
    light = np.array([rng.uniform(-1, 1), rng.uniform(-1.0, 0.2), rng.uniform(-0.4, 0.6)]) * z_median
    colour = rng.uniform(0.85, 1.15, 3)
    shadow = ShadowMap.render(scene, light, np.array([0.0, 0.0, z_median]))
    return TransferScene(scene, materials, light, colour / colour.mean(), float(rng.uniform(0.1, 0.5)), cameras,
                         (height, width), shadow, rig)


# ------------------------------------------------------------------------------------------- shading


@dataclass
class ShadowMap:
    """Depth seen from the point light (a 384x384 pinhole of 110 degrees aimed at the scene), for visibility."""

    K: np.ndarray
    extrinsic: np.ndarray
    depth: np.ndarray   # (S, S), inf = nothing

    SIZE = 384

    @classmethod
    def render(cls, scene: Scene, light: np.ndarray, target: np.ndarray) -> ShadowMap:
        size = cls.SIZE
        f = (size / 2) / np.tan(np.deg2rad(55.0))
        K = np.array([[f, 0.0, (size - 1) / 2], [0.0, f, (size - 1) / 2], [0.0, 0.0, 1.0]])
        E = look_at(light, target)
        depth, _, _ = scene.raycast(K, E, size, size)
        return cls(K, E, depth)

    def visibility(self, points: np.ndarray) -> np.ndarray:
        """Fraction (N,) of a 3x3 neighbourhood of the map that sees ``points`` (N, 3) lit (1 outside the map)."""
        X = points @ self.extrinsic[:3, :3].T + self.extrinsic[:3, 3]
        z = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * X[:, 0] / z + self.K[0, 2]
            v = self.K[1, 1] * X[:, 1] / z + self.K[1, 2]
        size = self.SIZE
        inside = (z > 0) & (u >= 0) & (u <= size - 1) & (v >= 0) & (v <= size - 1)
        lit = np.zeros(len(points))
        ui, vi = np.rint(np.where(inside, u, 0)).astype(int), np.rint(np.where(inside, v, 0)).astype(int)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                seen = self.depth[np.clip(vi + dy, 0, size - 1), np.clip(ui + dx, 0, size - 1)]
                lit += z <= seen * 1.02 + 1e-9
        return np.where(inside, lit / 9.0, 1.0)


def _world_points(cam: ViewCamera, depth: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) of z-depth ``depth`` (H, W) seen by ``cam``."""
    height, width = depth.shape
    grid = RayGrid.from_camera(cam.K, cam.extrinsic, height, width)
    ray = np.stack(np.broadcast_arrays(grid.a[None, :] - grid.skew * grid.b[:, None], grid.b[:, None],
                                       np.ones((height, 1))), -1)
    return (ray * depth[..., None]) @ cam.extrinsic[:3, :3] + grid.centre


def render_view(world: TransferScene, cam: ViewCamera, specular: bool) -> tuple[np.ndarray, np.ndarray]:
    """Linear radiance (H, W, 3) and z-depth (H, W) (0 = nothing hit) of one view."""
    height, width = world.image_size
    depth, ids, grid = world.scene.raycast(cam.K, cam.extrinsic, height, width)
    hit = np.isfinite(depth)
    z = np.where(hit, depth, 0.0)
    albedo, normal = world.scene.albedo_normal(grid, z, ids)
    points = _world_points(cam, z)
    to_light = world.light - points
    to_light /= np.maximum(np.linalg.norm(to_light, axis=-1, keepdims=True), 1e-12)
    lambert = np.clip(_dot(normal, to_light), 0, None)
    visible = np.ones((height, width))
    visible[hit] = world.shadow.visibility(points[hit])
    direct = (1 - world.ambient) * lambert * visible
    radiance = albedo * (world.ambient + direct)[..., None] * world.light_colour
    if specular:
        ks = np.array([m.ks for m in world.materials])[np.maximum(ids, 0)]
        shininess = np.array([m.shininess for m in world.materials])[np.maximum(ids, 0)]
        to_camera = cam.centre - points
        half = to_light + to_camera / np.maximum(np.linalg.norm(to_camera, axis=-1, keepdims=True), 1e-12)
        half /= np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
        highlight = ks * np.clip(_dot(normal, half), 0, 1) ** shininess * visible * (lambert > 0)
        radiance = radiance + highlight[..., None] * world.light_colour
    sky = np.linspace(0.55, 0.85, height)[:, None, None] * np.array([0.8, 0.9, 1.0])
    radiance = np.where(hit[..., None], radiance, sky)
    return radiance.astype(np.float32), z.astype(np.float32)


def apply_sensor(radiance: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """One exposure of ``radiance`` (H, W, 3): gain, white balance, tone curve, blur, read and shot noise; returns
    the image in [0, 1] and the JPEG quality to write it with."""
    img = radiance * _log_uniform(rng, 0.75, 1.33) * rng.uniform(0.93, 1.07, 3).astype(np.float32)
    img = np.clip(img, 0, 1) ** rng.uniform(0.85, 1.15)
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), rng.uniform(0.3, 1.0))
    noise = rng.uniform(0.001, 0.01) + rng.uniform(0, 0.012) * np.sqrt(np.clip(img, 0, 1))
    img = img + noise * rng.standard_normal(img.shape)
    return np.clip(img, 0, 1).astype(np.float32), int(rng.integers(35, 96))


# ----------------------------------------------------------------------------------------- generation


def _params(scenes, image_sizes, n_views, n_sources, seed, specular, sensor, camera_clearance=0.0) -> dict:
    settings = sorted({setting_name(s) for s in scenes})
    params = {"version": TRANSFER_VERSION, "scenes": [str(s) for s in scenes],
              "image_sizes": [[int(h), int(w)] for h, w in image_sizes], "n_views": int(n_views),
              "n_sources": int(n_sources), "seed": int(seed), "specular": bool(specular), "sensor": bool(sensor),
              "photos": {name: list(SETTINGS[name].photos) for name in settings}}
    if camera_clearance:  # recorded only when on: version-1 folders keep their manifests and names
        params["camera_clearance"] = float(camera_clearance)
    return params


#: parameters that a manifest records only where they are not their default (version-1 manifests have none)
OPTIONAL_PARAMS = {"camera_clearance": 0.0}


def _holds(manifest: dict | None, params: dict) -> bool:
    """Whether a complete set's manifest has ``params``' parameters and every one of its scenes."""
    if not isinstance(manifest, dict) or not set(params["scenes"]) <= set(manifest.get("scenes", [])):
        return False
    same = all(manifest.get(key) == value for key, value in params.items() if key not in ("scenes", "photos"))
    # absent from both means the default: a version-1 request must not read a set of cleared cameras
    same = same and all(manifest.get(key, default) == params.get(key, default)
                        for key, default in OPTIONAL_PARAMS.items())
    photos = manifest.get("photos") or {}
    return same and all(photos.get(setting) == files for setting, files in params["photos"].items())


def _depth_line(rng: np.random.Generator, depth: np.ndarray, path: Path) -> tuple[float, float]:
    valid = depth[depth > 0]
    if valid.size == 0:
        raise MVSDataError(f"{path}: the view sees no surface")
    return float(valid.min()) * rng.uniform(0.75, 0.97), float(valid.max()) * rng.uniform(1.03, 1.3)


def write_scene(root: Path, name: str, seed: int, image_sizes, n_views: int, n_sources: int, specular: bool,
                sensor: bool, camera_clearance: float = 0.0) -> None:
    """Render scene ``name`` into ``root/name`` in the BlendedMVS layout."""
    world = make_transfer_scene(name, seed, image_sizes, n_views, camera_clearance)
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(name.encode()), 0x5E5]))
    depths = []
    for vid, cam in enumerate(world.cameras):
        paths = blendedmvs_paths(root, name, vid)
        radiance, depth = render_view(world, cam, specular)
        image, quality = apply_sensor(radiance, rng) if sensor else (np.clip(radiance, 0, 1), 100)
        write_image(paths["image"], image, jpeg_quality=quality)
        write_pfm(paths["depth"], depth)
        d_min, d_max = _depth_line(rng, depth, paths["depth"])
        write_cam_file(paths["cam"], Camera(cam.extrinsic, cam.K, d_min, (d_max - d_min) / (DEPTH_NUM - 1),
                                            DEPTH_NUM, d_max))
        depths.append(depth)
    scores = depth_view_scores(world.cameras, np.stack(depths))
    write_pair_file(root / name / "cams" / "pair.txt", best_sources(scores, min(n_sources, n_views - 1)))


def generate_transfer(root: str | Path, scenes: Sequence[str], image_sizes=((128, 192),), n_views: int = 8,
                      n_sources: int = 7, seed: int = 0, specular: bool = True, sensor: bool = True,
                      workers: int | None = None, camera_clearance: float = 0.0) -> Path:
    """Write ``scenes`` under ``root`` (skipping scenes already complete) and the manifest last; returns ``root``.

    A folder whose manifest records other parameters is an error (:class:`SyntheticTransfer` keys folders by
    parameters, so that does not happen through it). ``workers``: threads (default: every core).
    ``camera_clearance``: see :func:`make_transfer_scene` (0: version-1 scenes).
    """
    root = Path(root)
    for h, w in image_sizes:
        if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE:
            raise ValueError(f"image size {w}x{h} (WxH) is not a multiple of {SIZE_MULTIPLE}")
    if n_views < 2 or n_sources < 1:
        raise ValueError(f"need n_views >= 2 and n_sources >= 1, got {n_views}, {n_sources}")
    params = _params(scenes, image_sizes, n_views, n_sources, seed, specular, sensor, camera_clearance)
    manifest = root / MANIFEST
    if manifest.is_file():
        if json.loads(manifest.read_text()) == params:
            return root
        raise MVSDataError(f"{root} holds a transfer set of other parameters ({manifest}); use another folder")
    root.mkdir(parents=True, exist_ok=True)

    def one(name: str) -> None:
        done = root / name / "cams" / "pair.txt"  # written last: the scene is complete
        if not done.is_file():
            write_scene(root, name, seed, image_sizes, n_views, n_sources, specular, sensor, camera_clearance)

    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        list(pool.map(one, params["scenes"]))
    manifest.write_text(json.dumps(params, indent=1))
    return root


class SyntheticTransfer:
    """The transfer set as a generator of folders for :class:`~mvsmamba.data.datamodule.MVSDataModule` (as
    :class:`~mvsmamba.synthetic.SyntheticDTU`): :meth:`folder` names the folder of ``parent`` for these
    parameters and scenes (``transfer-8v-seed0-<hash>``), :meth:`__call__` generates what is missing there."""

    def __init__(self, image_sizes=((128, 192),), n_views: int = 8, n_sources: int = 7, seed: int = 0,
                 specular: bool = True, sensor: bool = True, camera_clearance: float = 0.0):
        self.image_sizes = [(int(h), int(w)) for h, w in image_sizes]
        self.n_views, self.n_sources, self.seed = int(n_views), int(n_sources), int(seed)
        self.specular, self.sensor = bool(specular), bool(sensor)
        self.camera_clearance = float(camera_clearance)

    def params(self, scenes) -> dict:
        return _params(scenes, self.image_sizes, self.n_views, self.n_sources, self.seed, self.specular, self.sensor,
                       self.camera_clearance)

    def folder(self, parent: str | Path, scenes) -> Path:
        """The folder of these parameters and scenes; a complete folder of the same parameters that holds every
        one of ``scenes`` is reused (a scene's files depend on its name and the parameters alone), so testing a
        few scenes of a generated set generates nothing."""
        params = self.params(scenes)
        digest = zlib.crc32(json.dumps(params, sort_keys=True).encode()) & 0xFFFFFFFF
        exact = Path(parent) / f"transfer-{self.n_views}v-seed{self.seed}-{digest:08x}"
        if exact.is_dir():
            return exact
        for candidate in sorted(Path(parent).glob(f"transfer-{self.n_views}v-seed{self.seed}-*")):
            if _holds(_read_json(candidate / MANIFEST), params):
                return candidate
        return exact

    def is_complete(self, folder: str | Path) -> bool:
        return (Path(folder) / MANIFEST).is_file()

    def __call__(self, parent: str | Path, scans) -> Path:
        folder = self.folder(parent, scans)
        if _holds(_read_json(folder / MANIFEST), self.params(scans)):  # a complete set that holds them all
            return folder
        return generate_transfer(folder, scans, self.image_sizes, self.n_views, self.n_sources,
                                 self.seed, self.specular, self.sensor, camera_clearance=self.camera_clearance)
