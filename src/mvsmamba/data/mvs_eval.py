"""Reader of the MVSNet "evaluation" layout (DTU test, Tanks-and-Temples, ETH3D), registered once per data set.

Layout of a scene folder ``root/{scan}`` (``root/{subset}/{scan}`` with the ``subset`` option)::

    images/{vid:08d}.jpg           full resolution
    {camera_set}/{vid:08d}_cam.txt  full-resolution K; depth line "MIN INTERVAL" or "MIN INTERVAL NUM MAX"
    pair.txt

Image preparation, in this order: optional ``crop_size`` (H, W) centre crop (Tanks: 1080 -> 1024 rows, i.e. 28 rows
off the top and the bottom, cy -= 28); optional ``max_size`` (H, W) resize: isotropic scale
s = min(1, max_h / h, max_w / w) (never upscaled), then each side floored to a multiple of 64 and K rescaled per axis
(row 0 by new_w / w, row 1 by new_h / h). The result must be a multiple of 64 on both sides.

Depth range of a sample (the reference's camera): a 4-number line gives [MIN, MAX]; a 2-number line gives
[MIN, MIN + INTERVAL * interval_scale * num_depths] (MVSNet's general_eval rule).

Test sets have no ground truth: samples hold no ``depth``/``mask``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from mvsmamba.data.io import Camera, MVSDataError, read_cam_file, read_image, read_pair_file
from mvsmamba.data.sample import SIZE_MULTIPLE, build_proj_matrices, check_image_size

__all__ = ["EVAL_DEFAULTS", "MVSEvalDataset", "DTUTestDataset", "TanksDataset", "ETH3DDataset", "prepare_view",
           "resized_size", "depth_range"]

# Per data set defaults (constructor arguments override them).
EVAL_DEFAULTS: dict[str, dict] = {
    "dtu_test": {"n_views": 5, "max_size": (832, 1152), "crop_size": None},
    "tanks": {"n_views": 21, "max_size": None, "crop_size": (1024, 1920)},
    "eth3d": {"n_views": 11, "max_size": (1600, 2432), "crop_size": None},
}
# Tanks intermediate scenes need the short-range cameras (cams_1); see TanksDataset for the warning rule.
LONG_RANGE_RATIO = 10.0


def resized_size(height: int, width: int, max_size: tuple[int, int]) -> tuple[int, int]:
    """(H, W) after the isotropic fit into ``max_size`` (H, W), no upscaling, each side floored to a multiple of 64."""
    scale = min(1.0, max_size[0] / height, max_size[1] / width)
    # + 1e-6: (max_h / h) * h may land just below max_h in floating point and lose a whole multiple of 64.
    return tuple(int(scale * side + 1e-6) // SIZE_MULTIPLE * SIZE_MULTIPLE for side in (height, width))


def prepare_view(img: np.ndarray, K: np.ndarray, crop_size: tuple[int, int] | None,
                 max_size: tuple[int, int] | None, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Image (H, W, 3) and its K (3, 3) -> the cropped/resized image and the matching K (see module docstring)."""
    K = np.array(K, dtype=np.float64)
    h, w = img.shape[:2]
    if crop_size is not None:
        ch, cw = int(crop_size[0]), int(crop_size[1])
        if h < ch or w < cw:
            raise MVSDataError(f"{source}: image size {w}x{h} (WxH) is smaller than the crop {cw}x{ch}")
        top, left = (h - ch) // 2, (w - cw) // 2
        img = img[top:top + ch, left:left + cw]
        K[0, 2] -= left
        K[1, 2] -= top
        h, w = ch, cw
    if max_size is not None:
        nh, nw = resized_size(h, w, max_size)
        if nh == 0 or nw == 0:
            raise MVSDataError(f"{source}: image size {w}x{h} (WxH) fitted into max size {max_size[1]}x{max_size[0]} "
                               f"leaves no multiple of {SIZE_MULTIPLE}")
        if (nh, nw) != (h, w):
            # INTER_AREA: the downscale averages instead of aliasing; K follows the community's per-row scaling.
            img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
            K[0] *= nw / w
            K[1] *= nh / h
            h, w = nh, nw
    check_image_size(h, w, source)
    return np.ascontiguousarray(img), K


def depth_range(cam: Camera, num_depths: int, interval_scale: float = 1.0) -> tuple[float, float]:
    """[depth_min, depth_max]: MAX of a 4-number depth line; for 2 numbers MIN + INTERVAL * interval_scale *
    num_depths, unless the second number exceeds the first: some Tanks-and-Temples camera sets write ``MIN MAX``
    there, and an interval is always far smaller than the nearest depth."""
    if cam.depth_max is not None:
        return cam.depth_min, cam.depth_max
    if cam.depth_interval > cam.depth_min:
        return cam.depth_min, cam.depth_interval
    return cam.depth_min, cam.depth_min + cam.depth_interval * interval_scale * num_depths


class MVSEvalDataset(Dataset):
    """Samples of the evaluation layout: every (scan, ref view of pair.txt) with its first ``n_views - 1`` sources.

    Each sample: ``imgs`` float32 (V, 3, H, W) in [0, 1]; ``proj_matrices`` {stage1..4: (V, 2, 4, 4)};
    ``depth_values`` float32 (2,) [min, max] in the cameras' unit; ``scan``, ``ref_view``, ``src_views`` (V-1,)
    long, ``filename`` = f"{scan}/{{}}/{ref:08d}" (format with e.g. "depth_est" to name outputs).

    Options: ``max_size``/``crop_size`` (H, W) or None (see module docstring), ``camera_set`` the cam folder name
    (a str, or a mapping subset -> folder where subset is the scene path's first component), ``subset`` a folder
    prepended to every scan, ``num_depths`` and ``interval_scale`` for 2-number depth lines, ``image_ext``.
    """

    kind = "dtu_test"

    def __init__(
        self,
        root: str | Path,
        scans: list[str],
        split: str = "test",
        n_views: int | None = None,
        seed: int = 0,
        max_size: tuple[int, int] | None | str = "default",
        crop_size: tuple[int, int] | None | str = "default",
        camera_set: str | Mapping[str, str] = "cams",
        subset: str | None = None,
        num_depths: int = 192,
        interval_scale: float = 1.0,
        image_ext: str = "jpg",
        long_range_ratio: float = LONG_RANGE_RATIO,
    ) -> None:
        defaults = EVAL_DEFAULTS[self.kind]
        self.root = Path(root)
        self.scans = list(scans)
        self.split = split
        self.n_views = int(defaults["n_views"] if n_views is None else n_views)
        self.seed = int(seed)  # unused: evaluation samples are deterministic
        self.max_size = _size(defaults["max_size"] if max_size == "default" else max_size)
        self.crop_size = _size(defaults["crop_size"] if crop_size == "default" else crop_size)
        self.camera_set = camera_set
        self.subset = subset
        self.num_depths = int(num_depths)
        self.interval_scale = float(interval_scale)
        self.image_ext = image_ext.lstrip(".")
        self.long_range_ratio = float(long_range_ratio)

        if self.n_views < 2:
            raise MVSDataError(f"{self.kind} n_views must be >= 2 (a reference and a source), got {self.n_views}")
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: {self.kind} root does not exist")
        if not self.scans:
            raise MVSDataError(f"{self.root}: {self.kind} needs at least one scan")

        self.cameras: dict[str, dict[int, Camera]] = {}
        self.samples: list[tuple[str, int, list[int]]] = []
        self.pairs: dict[str, list] = {}
        needed = self.n_views - 1
        for scan in self.scans:
            folder = self.scene_dir(scan)
            if not folder.is_dir():
                raise FileNotFoundError(f"{folder}: folder of scan {scan!r} not found")
            pair_path = folder / "pair.txt"
            pairs = read_pair_file(pair_path)
            self.pairs[scan] = pairs
            cams: dict[int, Camera] = {}
            for k, (ref, sources) in enumerate(pairs):
                if len(sources) < needed:
                    raise MVSDataError(f"{pair_path}: line {3 + 2 * k} lists {len(sources)} source views for ref "
                                       f"{ref} but n_views={self.n_views} needs {needed}")
                views = [ref, *(s for s, _ in sources[:needed])]
                for vid, line in zip(views, [2 + 2 * k] + [3 + 2 * k] * needed):
                    if not self.image_path(scan, vid).is_file():
                        raise MVSDataError(f"{pair_path}: line {line} names view {vid} but "
                                           f"{self.image_path(scan, vid)} does not exist")
                    if vid not in cams:
                        cams[vid] = read_cam_file(self.cam_path(scan, vid))
                self.samples.append((scan, ref, views[1:]))
            self.cameras[scan] = cams
            self._check_cameras(scan, cams)

        scan, ref, _ = self.samples[0] if self.samples else (None, None, None)
        if scan is None:
            raise MVSDataError(f"{self.root}: no samples (empty pair files?) for scans {self.scans}")
        path = self.image_path(scan, ref)
        self.image_size = prepare_view(read_image(path), self.cameras[scan][ref].intrinsic, self.crop_size,
                                       self.max_size, str(path))[0].shape[:2]

    def scene_dir(self, scan: str) -> Path:
        return self.root / self.subset / scan if self.subset else self.root / scan

    def _camera_folder(self, scan: str) -> str:
        if isinstance(self.camera_set, Mapping):
            subset = self.subset or Path(scan).parts[0]
            if subset not in self.camera_set:
                raise MVSDataError(f"{self.scene_dir(scan)}: camera_set names no folder for subset {subset!r} "
                                   f"(has {sorted(self.camera_set)})")
            return str(self.camera_set[subset])
        return str(self.camera_set)

    def image_path(self, scan: str, vid: int) -> Path:
        return self.scene_dir(scan) / "images" / f"{vid:08d}.{self.image_ext}"

    def cam_path(self, scan: str, vid: int) -> Path:
        return self.scene_dir(scan) / self._camera_folder(scan) / f"{vid:08d}_cam.txt"

    def _check_cameras(self, scan: str, cams: dict[int, Camera]) -> None:
        """Hook for per-data-set camera checks (Tanks: the long-range warning)."""

    def sample_key(self, idx: int) -> tuple[str, int]:
        """(scan, reference view id) of sample ``idx``, without reading it."""
        return self.samples[idx][0], self.samples[idx][1]

    def scan_pairs(self, scan: str) -> list[tuple[int, list[tuple[int, float]]]]:
        """The scan's whole pair list (every scored source, e.g. the 10 that fusion checks)."""
        return self.pairs[scan]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, idx: int) -> dict:
        scan, ref, src_views = self.samples[idx]
        imgs, extrinsics, intrinsics = [], [], []
        for vid in (ref, *src_views):
            path = self.image_path(scan, vid)
            cam = self.cameras[scan][vid]
            img, K = prepare_view(read_image(path), cam.intrinsic, self.crop_size, self.max_size, str(path))
            if img.shape[:2] != self.image_size:
                raise MVSDataError(f"{path}: prepared size {img.shape[1]}x{img.shape[0]} differs from the "
                                   f"data set's {self.image_size[1]}x{self.image_size[0]} (WxH)")
            imgs.append(torch.from_numpy(img).permute(2, 0, 1))
            extrinsics.append(cam.extrinsic)
            intrinsics.append(K)
        depth_min, depth_max = depth_range(self.cameras[scan][ref], self.num_depths, self.interval_scale)
        return {
            "imgs": torch.stack(imgs).contiguous(),
            "proj_matrices": build_proj_matrices(np.stack(extrinsics), np.stack(intrinsics)),
            "depth_values": torch.tensor([depth_min, depth_max], dtype=torch.float32),
            "scan": scan,
            "ref_view": ref,
            "src_views": torch.tensor(src_views, dtype=torch.long),
            "filename": f"{scan}/{{}}/{ref:08d}",
        }


def _size(size) -> tuple[int, int] | None:
    return None if size is None else (int(size[0]), int(size[1]))


class DTUTestDataset(MVSEvalDataset):
    """DTU test set (1600x1200 images, 2-number depth lines): resized to fit 832x1152 (H, W) by default."""

    kind = "dtu_test"
    LAYOUT = ("the DTU test set in the MVSNet evaluation layout (<scan>/images/, <scan>/cams/, <scan>/pair.txt), "
              "e.g. data.root=/data/dtu_test")


class TanksDataset(MVSEvalDataset):
    """Tanks-and-Temples (scans like "intermediate/Family", or ``subset="intermediate"`` and "Family"): 1920x1080
    centre-cropped to 1920x1024 (cy -= 28), 21 views.

    Long-range warning rule: for a scene of the intermediate subset (``subset`` or the scan's first path component
    is "intermediate"), if the median over its views of depth_max / depth_min exceeds ``long_range_ratio``
    (default 10; the short-range ``cams_1`` ranges are a few times depth_min), a warning says the long-range cameras
    seem to be in use (the main cause of low intermediate scores).
    """

    kind = "tanks"
    LAYOUT = ("Tanks-and-Temples in the MVSNet layout (intermediate/<scene>/ and advanced/<scene>/ with images/, cams_1/, pair.txt), "
              "e.g. data.root=/data/tankandtemples")

    def _check_cameras(self, scan: str, cams: dict[int, Camera]) -> None:
        subset = self.subset or Path(scan).parts[0]
        if subset != "intermediate" or not cams:
            return
        ratios = [hi / lo for lo, hi in (depth_range(c, self.num_depths, self.interval_scale) for c in cams.values())
                  if lo > 0]
        ratio = float(np.median(ratios)) if ratios else float("inf")
        if ratio > self.long_range_ratio:
            message = (f"{self.scene_dir(scan) / self._camera_folder(scan)}: median depth_max/depth_min {ratio:.1f} > "
                       f"{self.long_range_ratio:g} looks like the long-range cameras; the intermediate set needs the "
                       f"short-range ones (camera_set=cams_1)")
            warnings.warn(message, stacklevel=3)


class ETH3DDataset(MVSEvalDataset):
    """ETH3D (MVSNet-format high-res training scenes): 11 views, resized to fit 1600x2432 (H, W) by default."""

    kind = "eth3d"
    LAYOUT = ("ETH3D high-res scenes in the MVSNet layout (<scene>/images/, <scene>/cams/, <scene>/pair.txt), "
              "e.g. data.root=/data/eth3d")
