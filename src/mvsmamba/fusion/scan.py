"""Fusion of one scan's prediction folder (layout: :mod:`mvsmamba.data.predictions`) into a coloured PLY with a
JSON sidecar.

From the command line: ``python -m mvsmamba.tools.fuse`` (any ``fusion=`` config of conf/fusion/).
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
import torch

from mvsmamba.data.io import read_pair_file
from mvsmamba.data.predictions import PAIR_FILE, depth_shape, read_view, view_stems
from mvsmamba.fusion.consistency import ConsistencyFusion, FusionView
from mvsmamba.fusion.ply import write_ply, write_sidecar

__all__ = ["fuse_scan", "load_view"]

PathLike = str | Path
log = logging.getLogger(__name__)


def _padded(array: np.ndarray, shape: tuple[int, int] | None) -> np.ndarray:
    """``array`` (H, W, ...) with zeros at the right and bottom up to ``shape`` (0 depth: no surface; K holds)."""
    if shape is None or array.shape[:2] == tuple(shape):
        return array
    out = np.zeros((*shape, *array.shape[2:]), array.dtype)
    out[:array.shape[0], :array.shape[1]] = array
    return out


def load_view(scan_dir: PathLike, view: int, confidence: str = "final", device: str | torch.device = "cpu",
              dtype: torch.dtype = torch.float32, pad_to: tuple[int, int] | None = None) -> FusionView:
    """Read view ``view`` of ``scan_dir`` (:func:`mvsmamba.data.predictions.read_view`) as a :class:`FusionView` on
    ``device``; ``pad_to`` (H, W) pads the maps and image at the right and bottom (photos of several sizes fused
    together)."""
    depth, conf, cam, image8 = read_view(scan_dir, view, confidence)

    def tensor(a):
        return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)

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
    pairs = [(ref, [s for s, _ in sources]) for ref, sources in read_pair_file(scan_dir / PAIR_FILE)]
    if views is not None:
        wanted = {int(v) for v in views}
        pairs = [p for p in pairs if p[0] in wanted]
    needed = sorted({ref for ref, _ in pairs} | {s for _, sources in pairs for s in sources})
    log.info("fusion of %s: %d reference views, %d views read", scan_dir.name, len(pairs), len(needed))
    # views named after photos may differ in size (one camera per photo size): padded to the largest
    shapes = {depth_shape(scan_dir, v) for v in needed} if view_stems(scan_dir) else set()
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
