"""Reader of the low-res BlendedMVS layout (training and validation, e.g. fine-tuning before Tanks-and-Temples).

Layout under ``root``::

    {scan}/blended_images/{vid:08d}.jpg        768x576 (any size that is a multiple of 64 is accepted)
    {scan}/rendered_depth_maps/{vid:08d}.pfm   same size, scene units, 0 = no depth
    {scan}/cams/{vid:08d}_cam.txt              K at image size; depth line DEPTH_MIN DEPTH_INTERVAL DEPTH_NUM DEPTH_MAX
    {scan}/cams/pair.txt

Normalisation: each scene has its own arbitrary unit, so every scene is rescaled by
``factor = 100 / min over the scene's views of DEPTH_MIN``: the scene's nearest depth_min becomes 100 and the extrinsic
translations, depth maps and depth ranges are multiplied by the same factor (K unchanged; the geometry is only
rescaled). The factor is returned per sample as ``depth_scale`` (with the robust-training scale folded in).
Mask = valid depth within the reference view's [DEPTH_MIN, DEPTH_MAX].
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from mvsmamba.data.file_checks import NeededFile
from mvsmamba.data.io import MVSDataError, read_cam_file, read_depth_map, read_image, read_pair_file
from mvsmamba.data.sample import check_image_size, make_sample
from mvsmamba.data.sampling import (SampleRandomness, choose_sources, jitter_colours, source_view_range,
                                    source_view_weights)

__all__ = ["BlendedMVSDataset", "blendedmvs_paths", "NORMALISED_DEPTH_MIN"]

SPLITS = ("train", "val", "test")
NORMALISED_DEPTH_MIN = 100.0


def blendedmvs_paths(root: Path, scan: str, vid: int) -> dict[str, Path]:
    """The image, depth and camera files of view ``vid`` of ``scan``."""
    base = Path(root) / scan
    return {"image": base / "blended_images" / f"{vid:08d}.jpg",
            "depth": base / "rendered_depth_maps" / f"{vid:08d}.pfm",
            "cam": base / "cams" / f"{vid:08d}_cam.txt"}



class BlendedMVSDataset(Dataset):
    """BlendedMVS samples: every (scan, ref view of the scan's pair.txt); the sample dict is DTUTrainDataset's
    (``light`` omitted) plus ``depth_scale`` (float, scene units -> sample units).

    Robust training (``split="train"`` only): the ``n_views - 1`` sources are drawn at random from the
    ``n_candidates`` best-scored ones and, if ``depth_scale_range`` is given, a scale s ~ U(range) multiplies the
    translations, depths and depth range on top of the normalisation. ``color_jitter`` (train only): brightness and
    contrast jitter (0.5, 0.5) per view. ``image_size`` (H, W): if given, the files must have it; null: every scene
    has the first scene's size; ``per_scene``: each scene has its own (e.g. portrait and landscape), so a batch holds
    one sample (``sizes_vary`` is true; the data module refuses a larger batch). Randomness is seeded exactly as in
    :class:`DTUTrainDataset`. ``source_views`` ``{min, max}`` (train only): each training batch has its own number
    of sources, min..max of at most ``n_views - 1``, drawn by the data module's sampler (one count per batch; see
    :class:`~mvsmamba.data.sampling.EpochSampler`), so one network learns stereo pairs and multi-view sets;
    uniformly, or by ``weights`` (one relative weight per count, e.g. ``[1, 1, 1, 3]`` for half the batches at max).
    """

    #: the folder ``root`` must be, for messages
    LAYOUT = ("low-res BlendedMVS (<scan>/blended_images/, <scan>/rendered_depth_maps/, <scan>/cams/), "
              "e.g. data.root=/data/blendedmvs")

    def __init__(
        self,
        root: str | Path,
        scans: list[str],
        split: str = "train",
        n_views: int = 11,
        robust_training: bool = False,
        n_candidates: int = 10,
        depth_scale_range: tuple[float, float] | None = None,
        color_jitter: bool = False,
        image_size: tuple[int, int] | None = None,
        seed: int = 0,
        source_views: dict[str, Any] | None = None,
    ) -> None:
        self.root = Path(root)
        self.scans = list(scans)
        self.split = split
        self.n_views = int(n_views)
        self.train = split == "train"
        self.robust_training = bool(robust_training) and self.train
        self.color_jitter = bool(color_jitter) and self.train
        self.n_candidates = int(n_candidates)
        self.depth_scale_range = None if depth_scale_range is None else (float(depth_scale_range[0]),
                                                                         float(depth_scale_range[1]))
        self.seed = int(seed)
        self._rng = SampleRandomness(seed)

        if split not in SPLITS:
            raise MVSDataError(f"BlendedMVS split must be one of {', '.join(SPLITS)}, got {split!r}")
        if self.n_views < 2:
            raise MVSDataError(f"BlendedMVS n_views must be >= 2 (a reference and a source), got {self.n_views}")
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: BlendedMVS root does not exist")
        if not self.scans:
            raise MVSDataError(f"{self.root}: BlendedMVS needs at least one scan")
        needed = self.n_views - 1
        if self.robust_training and self.n_candidates < needed:
            raise MVSDataError(f"BlendedMVS n_candidates={self.n_candidates} is fewer than the n_views-1={needed} "
                               f"sources")
        #: (low, high) sources per training batch, which the sampler draws; None: always n_views - 1
        self.source_views = source_view_range(source_views, needed) if self.train else None
        #: the probabilities of each count of ``source_views`` (its ``weights``); None: uniform
        self.source_view_weights = source_view_weights(source_views, self.source_views)
        self._source_count = needed

        self.cameras: dict[str, dict] = {}
        self.factors: dict[str, float] = {}
        self._ranked: dict[tuple[str, int], list[int]] = {}
        self.samples: list[tuple[str, int, list[int]]] = []
        self.pairs: dict[str, list] = {}
        #: whether scenes may differ in size (``image_size="per_scene"``)
        self.sizes_vary = image_size == "per_scene"
        self.image_size: tuple[int, int] | None = None if image_size is None or self.sizes_vary else (
            int(image_size[0]), int(image_size[1]))
        self.scan_sizes: dict[str, tuple[int, int]] = {}
        for scan in self.scans:
            self._index_scan(scan, needed)

    def _index_scan(self, scan: str, needed: int) -> None:
        folder = self.root / scan
        if not folder.is_dir():
            raise MVSDataError(f"{folder}: BlendedMVS scene {scan!r} not found under {self.root}")
        pair_path = folder / "cams" / "pair.txt"
        pairs = read_pair_file(pair_path)
        self.pairs[scan] = pairs
        for ref, sources in pairs:
            if len(sources) < needed:
                raise MVSDataError(f"{pair_path}: pair.txt lists {len(sources)} source views for ref {ref} but "
                                   f"n_views={self.n_views} needs {needed}")
        view_ids = sorted({ref for ref, _ in pairs} | {s for _, srcs in pairs for s, _ in srcs})
        cams = {}
        for vid in view_ids:
            path = blendedmvs_paths(self.root, scan, vid)["cam"]
            cam = read_cam_file(path)
            if cam.depth_max is None:
                raise MVSDataError(f"{path}: BlendedMVS needs the 4-number depth line "
                                   f"(DEPTH_MIN DEPTH_INTERVAL DEPTH_NUM DEPTH_MAX), got 2 numbers")
            if not 0 < cam.depth_min < cam.depth_max or not np.isfinite(cam.depth_max):
                raise MVSDataError(f"{path}: depth range [{cam.depth_min}, {cam.depth_max}] needs 0 < min < max")
            cams[vid] = cam
        self.cameras[scan] = cams
        self.factors[scan] = NORMALISED_DEPTH_MIN / min(c.depth_min for c in cams.values())
        for ref, sources in pairs:
            self._ranked[(scan, ref)] = [s for s, _ in sorted(sources, key=lambda p: -p[1])]
            self.samples.append((scan, ref, [s for s, _ in sources]))

        first = blendedmvs_paths(self.root, scan, pairs[0][0])["image"]
        height, width = read_image(first).shape[:2]
        check_image_size(height, width, str(first))
        self.scan_sizes[scan] = (height, width)
        if self.sizes_vary:
            return
        if self.image_size is None:
            self.image_size = (height, width)
        elif self.image_size != (height, width):
            raise MVSDataError(f"{first}: image size {width}x{height} differs from the expected "
                               f"{self.image_size[1]}x{self.image_size[0]} (option image_size or the first scene)")

    def sample_key(self, idx: int) -> tuple[str, int]:
        """(scan, reference view id) of sample ``idx``, without reading it."""
        return self.samples[idx][0], self.samples[idx][1]

    def scan_pairs(self, scan: str) -> list[tuple[int, list[tuple[int, float]]]]:
        """The scan's whole pair list (every scored source, e.g. the 10 that fusion checks)."""
        return self.pairs[scan]

    def sample_files(self, idx: int) -> list[NeededFile]:
        """Every file sample ``idx`` may read, in any epoch: the images of the reference and of each source it
        may draw (the ``n_candidates`` best under robust training), the reference's depth map, the cameras."""
        scan, ref, sources = self.samples[idx]
        drawn = self._ranked[(scan, ref)][:self.n_candidates] if self.robust_training else sources[:self.n_views - 1]
        size = self.scan_sizes[scan]
        return [*(NeededFile(blendedmvs_paths(self.root, scan, vid)["image"], "image", size) for vid in (ref, *drawn)),
                NeededFile(blendedmvs_paths(self.root, scan, ref)["depth"], "depth", size),
                *(NeededFile(blendedmvs_paths(self.root, scan, vid)["cam"], "camera") for vid in (ref, *drawn))]

    def set_epoch(self, epoch: int | None) -> None:
        """Seed the draws by training epoch (see :class:`~mvsmamba.data.sampling.SampleRandomness`)."""
        self._rng.set_epoch(epoch)

    def set_source_count(self, sources: int) -> None:
        """The number of source views of the next samples (the sampler's draw from ``source_views``)."""
        low, high = self.source_views or (self.n_views - 1, self.n_views - 1)
        if not low <= sources <= high:
            raise MVSDataError(f"{sources} source views is outside this data set's {low}..{high}")
        self._source_count = int(sources)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, idx: int) -> dict:
        scan, ref, sources = self.samples[idx]
        rng = self._rng(idx)
        src_views, extra = choose_sources(sources, self._ranked[(scan, ref)], self._source_count, rng,
                                          robust=self.robust_training, n_candidates=self.n_candidates,
                                          scale_range=self.depth_scale_range)
        scale = self.factors[scan] * extra
        view_ids = [ref, *src_views]
        height, width = self.scan_sizes[scan]

        imgs, extrinsics, intrinsics = [], [], []
        for vid in view_ids:
            path = blendedmvs_paths(self.root, scan, vid)["image"]
            img = torch.from_numpy(read_image(path)).permute(2, 0, 1)
            if img.shape[1:] != (height, width):
                raise MVSDataError(f"{path}: image size {img.shape[2]}x{img.shape[1]} differs from the data set's "
                                   f"{width}x{height}")
            imgs.append(jitter_colours(img, rng) if self.color_jitter else img)
            cam = self.cameras[scan][vid]
            E = cam.extrinsic.copy()
            E[:3, 3] *= scale
            extrinsics.append(E)
            intrinsics.append(cam.intrinsic.copy())

        depth_path = blendedmvs_paths(self.root, scan, ref)["depth"]
        raw = read_depth_map(depth_path)
        if raw.shape != (height, width):
            raise MVSDataError(f"{depth_path}: depth map size {raw.shape[1]}x{raw.shape[0]} differs from the image "
                               f"size {width}x{height}")
        cam = self.cameras[scan][ref]
        mask = ((raw >= cam.depth_min) & (raw <= cam.depth_max)).astype(np.float32)
        depth = raw * np.float32(scale)
        return make_sample(imgs, np.stack(extrinsics), np.stack(intrinsics),
                           (cam.depth_min * scale, cam.depth_max * scale), scan, ref, src_views, depth=depth,
                           mask=mask, source=str(depth_path), depth_scale=float(scale))
