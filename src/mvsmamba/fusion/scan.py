"""Fusion of one scan folder in the MVSNet output layout into a coloured PLY with a JSON sidecar.

Layout read (``scan_dir``)::

    depth_est/{ref:08d}.pfm          float32 (H, W) depth in scene units (mm on DTU)
    confidence/{ref:08d}.pfm         final-stage confidence (H, W); {ref:08d}_stage1..3.pfm for "stage_product"
    confidence/{ref:08d}_ranking.pfm the network's ranking confidence (H, W), for "ranking"
    cams/{ref:08d}_cam.txt           MVSNet camera, K at the depth map's resolution
    images/{ref:08d}.jpg             the network-size input image (resized to the depth map if it differs)
    pair.txt                         MVSNet pair file (all listed sources are checked)
    views.json                       optional: {view id: file stem} where views are named after their photos
                                     (``depth_est/IMG_5.pfm``, ``cams/IMG_5_cam.txt``, ...); absent: ``{ref:08d}``

From the command line: ``python -m mvsmamba.tools.fuse`` (any ``fusion=`` config of conf/fusion/).
"""

from __future__ import annotations

import json
import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

import cv2
import numpy as np
import torch

from mvsmamba.data.io import MVSDataError, read_cam_file, read_image, read_pair_file, read_pfm
from mvsmamba.fusion.consistency import ConsistencyFusion, FusionView
from mvsmamba.fusion.ply import write_ply, write_sidecar
from mvsmamba.utils.atomic import atomic_path

__all__ = ["fuse_scan", "load_view", "view_paths", "view_stem", "view_stems", "write_view_stems", "CONFIDENCE_FILES",
           "VIEW_STEMS_FILE"]

PathLike = str | Path
log = logging.getLogger(__name__)

# confidence kind -> file suffixes multiplied together
CONFIDENCE_FILES = {
    "final": ("",),
    "stage_product": ("_stage1", "_stage2", "_stage3", ""),
    "ranking": ("_ranking",),  # the network's ranking confidence (mvsmamba.models.confidence), photo data sets'
}


VIEW_STEMS_FILE = "views.json"
_STEMS_CACHE: dict[Path, tuple[int, dict[int, str]]] = {}


def view_stems(scan_dir: PathLike) -> dict[int, str]:
    """{view id: file stem} of a prediction folder whose views are named after photos ({} without views.json)."""
    path = Path(scan_dir) / VIEW_STEMS_FILE
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        return {}
    cached = _STEMS_CACHE.get(path)
    if cached is None or cached[0] != stamp:
        try:
            stems = {int(k): str(v) for k, v in json.loads(path.read_text()).items()}
        except (OSError, ValueError, AttributeError) as error:
            raise MVSDataError(f"{path}: unreadable view names ({error})") from None
        cached = _STEMS_CACHE[path] = (stamp, stems)
    return cached[1]


def write_view_stems(scan_dir: PathLike, stems: Mapping[int, str]) -> None:
    """Add ``stems`` ({view id: file stem}) to the folder's views.json (written atomically; earlier ids kept)."""
    merged = {**view_stems(scan_dir), **{int(k): str(v) for k, v in stems.items()}}
    path = Path(scan_dir) / VIEW_STEMS_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({str(k): v for k, v in sorted(merged.items())}, indent=1))


def view_stem(scan_dir: PathLike, view: int) -> str:
    """The file stem of view ``view``: its photo's stem where views.json names it, else ``{view:08d}``."""
    return view_stems(scan_dir).get(int(view), f"{int(view):08d}")


def view_paths(scan_dir: PathLike, view: int) -> dict[str, Path]:
    """The files of view ``view`` in a prediction folder (layout above; ``*_png`` are the pictures beside the maps,
    ``confidence`` the final stage's, other stages by :func:`confidence_path`)."""
    scan_dir = Path(scan_dir)
    name = view_stem(scan_dir, view)
    return {"depth": scan_dir / "depth_est" / f"{name}.pfm", "depth_png": scan_dir / "depth_est" / f"{name}.png",
            "confidence": confidence_path(scan_dir, view), "confidence_png": scan_dir / "confidence" / f"{name}.png",
            "ranking_confidence": confidence_path(scan_dir, view, "_ranking"),
            "cam": scan_dir / "cams" / f"{name}_cam.txt", "image": scan_dir / "images" / f"{name}.jpg"}


def confidence_path(scan_dir: PathLike, view: int, suffix: str = "") -> Path:
    """``confidence/{stem}{suffix}.pfm``: suffix "" for the final stage, "_stage1".."_stage3" for the others."""
    return Path(scan_dir) / "confidence" / f"{view_stem(scan_dir, view)}{suffix}.pfm"


def _resized(array: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if array.shape[:2] == shape:
        return array
    return cv2.resize(array, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def _pfm_shape(path: Path) -> tuple[int, int]:
    """(H, W) of a PFM file from its header."""
    with path.open("rb") as stream:
        stream.readline()
        width, height = (int(v) for v in stream.readline().split())
    return height, width


def _padded(array: np.ndarray, shape: tuple[int, int] | None) -> np.ndarray:
    """``array`` (H, W, ...) with zeros at the right and bottom up to ``shape`` (0 depth: no surface; K holds)."""
    if shape is None or array.shape[:2] == tuple(shape):
        return array
    out = np.zeros((*shape, *array.shape[2:]), array.dtype)
    out[:array.shape[0], :array.shape[1]] = array
    return out


def load_view(scan_dir: PathLike, view: int, confidence: str = "final", device: str | torch.device = "cpu",
              dtype: torch.dtype = torch.float32, pad_to: tuple[int, int] | None = None) -> FusionView:
    """Read view ``view`` of ``scan_dir`` (layout above) as a :class:`FusionView` on ``device``; ``pad_to`` (H, W)
    pads the maps and image at the right and bottom (photos of several sizes fused together)."""
    if confidence not in CONFIDENCE_FILES:
        raise ValueError(f"confidence must be one of {sorted(CONFIDENCE_FILES)}, got {confidence!r}")
    paths = view_paths(scan_dir, view)
    depth = read_pfm(paths["depth"])
    if depth.ndim != 2:
        raise MVSDataError(f"{paths['depth']}: expected a one-channel depth map")
    conf = np.ones_like(depth)
    for suffix in CONFIDENCE_FILES[confidence]:
        conf = conf * _resized(read_pfm(confidence_path(scan_dir, view, suffix)), depth.shape)
    cam = read_cam_file(paths["cam"])
    image = _resized(read_image(paths["image"]), depth.shape)
    image8 = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)  # a quarter of the float memory

    def tensor(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)

    depth = np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)
    return FusionView(tensor(_padded(depth, pad_to)), tensor(_padded(conf, pad_to)), tensor(cam.intrinsic),
                      tensor(cam.extrinsic), torch.as_tensor(_padded(image8, pad_to), device=device))


class _ViewCache(Mapping):
    """The views of ``ids``, read on first use, the ``capacity`` most recently used kept in memory (a Tanks scene
    of 300 views at 1920x1024 would not fit at once)."""

    def __init__(self, ids: Iterable[int], load: Callable[[int], FusionView], capacity: int):
        self.ids, self.load, self.capacity = set(ids), load, max(1, capacity)
        self.cache: OrderedDict[int, FusionView] = OrderedDict()

    def __getitem__(self, view: int) -> FusionView:
        if view not in self.ids:
            raise KeyError(view)
        if view in self.cache:
            self.cache.move_to_end(view)
        else:
            self.cache[view] = self.load(view)
            if len(self.cache) > self.capacity:
                self.cache.popitem(last=False)
        return self.cache[view]

    def __contains__(self, view) -> bool:
        return view in self.ids

    def __iter__(self) -> Iterator[int]:
        return iter(sorted(self.ids))

    def __len__(self) -> int:
        return len(self.ids)


def fuse_scan(scan_dir: PathLike, fusion: ConsistencyFusion, output_ply: PathLike,
              views: Iterable[int] | None = None, device: str | torch.device = "cpu",
              dtype: torch.dtype = torch.float32, cached_views: int = 64) -> dict:
    """Fuse the reference views ``views`` (default: every reference of pair.txt) of ``scan_dir`` with ``fusion``,
    write ``output_ply`` and its sidecar ``{output_ply}.json``; returns that record
    (``points``, ``fusion`` settings, per-view counts, inputs, seconds). At most ``cached_views`` views are held
    in memory (on ``device``) at a time."""
    scan_dir = Path(scan_dir)
    start = time.perf_counter()
    pairs = [(ref, [s for s, _ in sources]) for ref, sources in read_pair_file(scan_dir / "pair.txt")]
    if views is not None:
        wanted = {int(v) for v in views}
        pairs = [p for p in pairs if p[0] in wanted]
    needed = sorted({ref for ref, _ in pairs} | {s for _, sources in pairs for s in sources})
    log.info("fusion of %s: %d reference views, %d views read", scan_dir.name, len(pairs), len(needed))
    # views named after photos may differ in size (one camera per photo size): padded to the largest
    shapes = {_pfm_shape(view_paths(scan_dir, v)["depth"]) for v in needed} if view_stems(scan_dir) else set()
    pad_to = tuple(map(max, zip(*shapes))) if len(shapes) > 1 else None
    loaded = _ViewCache(needed, lambda v: load_view(scan_dir, v, fusion.confidence, device, dtype, pad_to),
                        cached_views)
    cloud = fusion.fuse_views(loaded, pairs)
    write_ply(output_ply, cloud.points, cloud.colors)
    record = {"ply": str(output_ply), "scan_dir": str(scan_dir), "points": int(len(cloud.points)),
              "fusion": fusion.settings(), "reference_views": len(pairs), "points_per_view": cloud.counts,
              "seconds": round(time.perf_counter() - start, 3)}
    write_sidecar(output_ply, record)
    return record
