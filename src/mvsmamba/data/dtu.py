"""Reader of the MVSNet-preprocessed DTU training layout (the real data set and the synthetic one alike).

Layout under ``root``::

    Cameras/pair.txt
    Cameras/train/{vid:08d}_cam.txt                      K for 1/4 of the rectified size, depth line "425 2.5"
    Rectified/{scan}_train/rect_{vid+1:03d}_{light}_r5000.png   file ids 1-based, lights 0..6 (real: 640x512)
    Depths_raw/{scan}/depth_map_{vid:04d}.pfm            raw size (real: 1600x1200), mm, 0 = no depth
    Depths_raw/{scan}/depth_visual_{vid:04d}.png         mask = png > 10

Preparation as in the MVSTER/MVSMamba family: raw depth and mask are nearest-downsampled by 2 and centre-cropped
to the rectified size (:func:`raw_to_image`); the rectified image is used as is; K_full = 4 K_file (first two rows).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from mvsmamba.data.file_checks import NeededFile
from mvsmamba.data.io import MVSDataError, read_cam_file, read_depth_map, read_image, read_mask, read_pair_file, read_pfm
from mvsmamba.data.sample import check_image_size, make_sample
from mvsmamba.data.sampling import SampleRandomness, choose_sources, jitter_colours

__all__ = ["DTUTrainDataset", "centre_crop", "raw_to_image", "dtu_paths", "cam_path"]

SPLITS = ("train", "val", "test")
CAM_TO_IMAGE = 4.0  # the cam files' K is for 1/4 of the rectified image size


def cam_path(root: Path, vid: int) -> Path:
    """The camera file of view ``vid`` (0-based); DTU's cameras are shared by all scans."""
    return root / "Cameras" / "train" / f"{vid:08d}_cam.txt"


def dtu_paths(root: Path, scan: str, vid: int, light: int) -> dict[str, Path]:
    """The image, raw depth and raw mask files of view ``vid`` (0-based) of ``scan`` under light ``light``."""
    return {
        "image": root / "Rectified" / f"{scan}_train" / f"rect_{vid + 1:03d}_{light}_r5000.png",
        "raw_image": root / "Rectified_raw" / scan / f"rect_{vid + 1:03d}_{light}_r5000.png",
        "depth": root / "Depths_raw" / scan / f"depth_map_{vid:04d}.pfm",
        "mask": root / "Depths_raw" / scan / f"depth_visual_{vid:04d}.png",
    }


def centre_crop(x: np.ndarray, height: int, width: int, source: str = "map") -> np.ndarray:
    """(h, w, ...) -> the centred (height, width) window, starting at ((h - height) // 2, (w - width) // 2)."""
    h, w = x.shape[:2]
    if h < height or w < width:
        raise MVSDataError(f"{source}: size {w}x{h} is smaller than the crop {width}x{height}")
    top, left = (h - height) // 2, (w - width) // 2
    return x[top:top + height, left:left + width]


def raw_to_image(raw: np.ndarray, height: int, width: int, source: str = "raw map") -> np.ndarray:
    """Raw-size depth or mask (h, w) -> (height, width): nearest downsample to (h // 2, w // 2), then centre crop
    starting at ((h // 2 - height) // 2, (w // 2 - width) // 2). Real DTU: 1200x1600 -> 600x800 -> 512x640."""
    h, w = raw.shape[:2]
    half = cv2.resize(raw, (w // 2, h // 2), interpolation=cv2.INTER_NEAREST)
    if half.shape[0] < height or half.shape[1] < width:
        raise MVSDataError(f"{source}: raw size {w}x{h} halved is {w // 2}x{h // 2}, smaller than the "
                           f"image size {width}x{height}")
    top, left = (half.shape[0] - height) // 2, (half.shape[1] - width) // 2
    return half[top:top + height, left:left + width]



class DTUTrainDataset(Dataset):
    """DTU training samples: every (scan, ref view from pair.txt, light).

    Robust training (``split="train"`` only): the ``n_views - 1`` sources are drawn at random from the
    ``n_candidates`` best-scored ones and a scale s ~ U(depth_scale_range) multiplies the extrinsic translations,
    the depth maps and the depth range. ``color_jitter`` (train only) applies brightness/contrast jitter (0.5, 0.5)
    to each view independently.

    Randomness (:class:`~mvsmamba.data.sampling.SampleRandomness`): in training, a function of (seed, idx, epoch),
    so draws change every epoch, do not depend on which worker loads ``idx``, and repeat exactly in a resumed run.
    """

    #: the folder ``root`` must be, for messages
    LAYOUT = ("the DTU training set as MVSNet preprocesses it (Cameras/train/, Cameras/pair.txt, Rectified/, Depths_raw/), "
              "e.g. data.root=/data/dtu_training")

    def __init__(
        self,
        root: str | Path,
        scans: list[str],
        split: str = "train",
        n_views: int = 5,
        lights: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6),
        robust_training: bool = False,
        n_candidates: int = 10,
        depth_scale_range: tuple[float, float] = (0.8, 1.25),
        color_jitter: bool = False,
        interval_scale: float = 1.06,
        num_depths: int = 192,
        seed: int = 0,
        raw: bool = False,
        raw_crop: tuple[int, int] = (1024, 1280),
    ) -> None:
        self.root = Path(root)
        #: high-resolution training (the paper's MVSMamba*): Rectified_raw images and raw depths, centre-cropped to
        #: raw_crop (DTU: 1200x1600 -> 1024x1280, twice the standard crop, so K = 2 x the 640x512 K)
        self.raw = bool(raw)
        self.raw_crop = (int(raw_crop[0]), int(raw_crop[1]))
        self.scans = list(scans)
        self.split = split
        self.n_views = int(n_views)
        self.lights = tuple(int(i) for i in lights)
        self.train = split == "train"
        self.robust_training = bool(robust_training) and self.train
        self.color_jitter = bool(color_jitter) and self.train
        self.n_candidates = int(n_candidates)
        self.depth_scale_range = (float(depth_scale_range[0]), float(depth_scale_range[1]))
        self.interval_scale = float(interval_scale)
        self.num_depths = int(num_depths)
        self.seed = int(seed)
        self._rng = SampleRandomness(seed)

        if split not in SPLITS:
            raise MVSDataError(f"DTU split must be one of {', '.join(SPLITS)}, got {split!r}")
        if self.n_views < 2:
            raise MVSDataError(f"DTU n_views must be >= 2 (a reference and at least one source), got {self.n_views}")
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: DTU root does not exist")
        if not self.scans or not self.lights:
            raise MVSDataError(f"{self.root}: DTU needs at least one scan and one light, got scans={self.scans} "
                               f"lights={self.lights}")
        for scan in self.scans:
            images = self.root / "Rectified_raw" / scan if self.raw else self.root / "Rectified" / f"{scan}_train"
            for folder in (images, self.root / "Depths_raw" / scan):
                if not folder.is_dir():
                    raise FileNotFoundError(f"{folder}: folder of scan {scan!r} not found")

        pair_path = self.root / "Cameras" / "pair.txt"
        self.pairs = read_pair_file(pair_path)
        needed = self.n_views - 1
        if self.robust_training and self.n_candidates < needed:
            raise MVSDataError(f"DTU n_candidates={self.n_candidates} is fewer than the n_views-1={needed} sources")
        for ref, sources in self.pairs:
            if len(sources) < needed:
                raise MVSDataError(f"{pair_path}: pair.txt lists {len(sources)} source views for ref {ref} but "
                                   f"n_views={self.n_views} needs {needed}")

        view_ids = sorted({ref for ref, _ in self.pairs} | {s for _, srcs in self.pairs for s, _ in srcs})
        self.cameras = {vid: read_cam_file(cam_path(self.root, vid)) for vid in view_ids}
        self.samples = [(scan, light, ref, [s for s, _ in srcs])
                        for scan in self.scans for ref, srcs in self.pairs for light in self.lights]
        # Sources ordered best score first; candidate pools for robust training.
        self._ranked = {ref: [s for s, _ in sorted(srcs, key=lambda p: -p[1])] for ref, srcs in self.pairs}

        first = dtu_paths(self.root, self.scans[0], self.pairs[0][0], self.lights[0])
        first_depth = read_pfm(first["depth"])
        if self.raw:
            height, width = self.raw_crop
            check_image_size(height, width, f"raw_crop {list(self.raw_crop)}")
            centre_crop(read_image(first["raw_image"]), height, width, str(first["raw_image"]))
            centre_crop(first_depth, height, width, str(first["depth"]))
        else:
            height, width = read_image(first["image"]).shape[:2]
            check_image_size(height, width, str(first["image"]))
            raw_to_image(first_depth, height, width, str(first["depth"]))
        self.image_size = (height, width)
        #: (H, W) of every raw depth map and mask: one camera rig, one sensor (real DTU: 1200x1600)
        self.raw_size = first_depth.shape[:2]
        self._files: dict[tuple, tuple[NeededFile, NeededFile]] = {}  # see _view_files, _reference_files

    def _raw_sized(self, raw: np.ndarray, path: Path, what: str) -> np.ndarray:
        """``raw`` if it has the data set's raw size; a map of another size would be cropped out of place."""
        if raw.shape[:2] != self.raw_size:
            raise MVSDataError(f"{path}: {what} is {raw.shape[1]}x{raw.shape[0]} (WxH), the data set's raw maps "
                               f"are {self.raw_size[1]}x{self.raw_size[0]} (first: view {self.pairs[0][0]} of "
                               f"{self.scans[0]})")
        return raw

    def sample_key(self, idx: int) -> tuple[str, int]:
        """(scan, reference view id) of sample ``idx``, without reading it."""
        scan, _, ref, _ = self.samples[idx]
        return scan, ref

    def scan_pairs(self, scan: str) -> list[tuple[int, list[tuple[int, float]]]]:
        """The scan's whole pair list (every scored source, e.g. the 10 that fusion checks)."""
        return self.pairs

    def sample_files(self, idx: int) -> list[NeededFile]:
        """Every file sample ``idx`` may read, in any epoch: the images of the reference and of each source it
        may draw (the ``n_candidates`` best under robust training), the reference's raw depth map and mask, the
        cameras."""
        scan, light, ref, sources = self.samples[idx]
        drawn = self._ranked[ref][:self.n_candidates] if self.robust_training else sources[:self.n_views - 1]
        views = [self._view_files(scan, vid, light) for vid in (ref, *drawn)]
        return [*(image for image, _ in views), *self._reference_files(scan, ref), *(cam for _, cam in views)]

    def _view_files(self, scan: str, vid: int, light: int) -> tuple[NeededFile, NeededFile]:
        """(image, camera) of one view under one light; memoised: the samples of a scan share their views' files."""
        key = (scan, vid, light)
        if key not in self._files:
            image_key, image_shape = ("raw_image", None) if self.raw else ("image", self.image_size)
            self._files[key] = (NeededFile(dtu_paths(self.root, scan, vid, light)[image_key], "image", image_shape),
                                NeededFile(cam_path(self.root, vid), "camera"))
        return self._files[key]

    def _reference_files(self, scan: str, ref: int) -> tuple[NeededFile, NeededFile]:
        """(depth map, mask) of a reference view, shared by its samples under every light; memoised."""
        key = (scan, ref, None)
        if key not in self._files:
            paths = dtu_paths(self.root, scan, ref, 0)
            self._files[key] = (NeededFile(paths["depth"], "depth", self.raw_size),
                                NeededFile(paths["mask"], "mask", self.raw_size))
        return self._files[key]

    def set_epoch(self, epoch: int | None) -> None:
        """Seed the draws by training epoch (see :class:`~mvsmamba.data.sampling.SampleRandomness`)."""
        self._rng.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, idx: int) -> dict:
        scan, light, ref, sources = self.samples[idx]
        rng = self._rng(idx)
        src_views, scale = choose_sources(sources, self._ranked[ref], self.n_views - 1, rng,
                                          robust=self.robust_training, n_candidates=self.n_candidates,
                                          scale_range=self.depth_scale_range)
        view_ids = [ref, *src_views]
        height, width = self.image_size

        imgs, extrinsics, intrinsics = [], [], []
        # raw mode: K for the standard image doubled (the raw crop is the standard region at twice the resolution)
        image_scale = CAM_TO_IMAGE * (2.0 if self.raw else 1.0)
        prepare = (lambda x, src: centre_crop(x, height, width, src)) if self.raw else \
            (lambda x, src: raw_to_image(x, height, width, src))
        for vid in view_ids:
            path = dtu_paths(self.root, scan, vid, light)["raw_image" if self.raw else "image"]
            image = read_image(path)
            if self.raw:
                image = centre_crop(image, height, width, str(path))
            img = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)
            if img.shape[1:] != (height, width):
                raise MVSDataError(f"{path}: image size {img.shape[2]}x{img.shape[1]} differs from the data set's "
                                   f"{width}x{height}")
            imgs.append(jitter_colours(img, rng) if self.color_jitter else img)
            cam = self.cameras[vid]
            E = cam.extrinsic.copy()
            E[:3, 3] *= scale
            K = cam.intrinsic.copy()
            K[:2] *= image_scale
            extrinsics.append(E)
            intrinsics.append(K)

        ref_paths = dtu_paths(self.root, scan, ref, light)
        raw_depth = self._raw_sized(read_depth_map(ref_paths["depth"]), ref_paths["depth"], "depth map")
        raw_mask = self._raw_sized(read_mask(ref_paths["mask"]), ref_paths["mask"], "mask")
        depth = prepare(raw_depth, str(ref_paths["depth"])) * np.float32(scale)
        mask = prepare(raw_mask.astype(np.float32), str(ref_paths["mask"]))
        cam = self.cameras[ref]
        depth_max = cam.depth_min + cam.depth_interval * self.interval_scale * self.num_depths
        return make_sample(imgs, np.stack(extrinsics), np.stack(intrinsics), (cam.depth_min * scale, depth_max * scale),
                           scan, ref, src_views, depth=depth, mask=mask, source=str(ref_paths["depth"]), light=light)
