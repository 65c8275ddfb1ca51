"""Reader of the MVSNet "evaluation" layout (DTU test, Tanks-and-Temples, ETH3D), one class per data set.

Layout of a scene folder ``root/{scan}`` (``root/{subset}/{scan}`` with the ``subset`` option)::

    images/{vid:08d}.jpg           full resolution
    {camera_set}/{vid:08d}_cam.txt  full-resolution K; depth line "MIN INTERVAL", "MIN MAX" or "MIN INTERVAL NUM MAX"
    pair.txt                       the sources fusion checks
    new_pair.txt                   optional (Tanks): the sources of the network's input, when ``pair_file="auto"``

Image preparation, in this order, as the released test loaders do it: optional ``crop_size`` (H, W) centre crop
(Tanks: 1080 -> 1024 rows, i.e. 28 rows off the top and the bottom, cy -= 28); then either ``max_size`` (H, W), a
bound: isotropic scale s = min(1, max_h / h, max_w / w), then each side floored to a multiple of 64 (the MVSMamba
authors' ``scale_mvs_input``: DTU's 1200x1600 in the bound 864x1152 gives 832x1152, in 1200x1600 gives 1152x1600),
or ``image_size`` (H, W): exactly that size (MVSFormer++'s ETH3D resize). The image is resampled with
``interpolation`` (bilinear, OpenCV's default, as the authors) and K follows by ``intrinsics`` ("authors": the two
rows scaled by the ratios; see :data:`~mvsmamba.data.sample.RESIZE_CONVENTIONS`). The result must be a multiple of
64 on both sides.

Depth range of a sample (the reference's camera): a 4-number line gives [MIN, MAX]; "MIN MAX" (the second number
larger: some Tanks camera sets) gives [MIN, MAX]; "MIN INTERVAL" gives [MIN, MIN + INTERVAL * interval_scale * n],
n = ``num_depths`` (``depth_end="span"``, as training) or ``num_depths - 1`` (``"arange"``: the last of the
authors' ``np.arange`` test hypotheses, which their network reads as the far end: DTU [425, 931.15]).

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

from mvsmamba.data.file_checks import NeededFile
from mvsmamba.data.io import Camera, MVSDataError, read_cam_file, read_image, read_pair_file
from mvsmamba.data.sample import SIZE_MULTIPLE, check_image_size, make_sample, resized_intrinsics

__all__ = ["EVAL_DEFAULTS", "INTERPOLATIONS", "MVSEvalDataset", "DTUTestDataset", "TanksDataset", "ETH3DDataset",
           "prepare_view", "resized_size", "depth_range"]

# Per data set defaults (constructor arguments override them): the paper's test settings.
EVAL_DEFAULTS: dict[str, dict] = {
    "dtu_test": {"n_views": 5, "max_size": (864, 1152), "image_size": None, "crop_size": None, "depth_end": "arange"},
    "tanks": {"n_views": 21, "max_size": None, "image_size": None, "crop_size": (1024, 1920), "depth_end": "span"},
    "eth3d": {"n_views": 11, "max_size": None, "image_size": (1600, 2432), "crop_size": None, "depth_end": "span"},
}
#: image resampling by name (bilinear is OpenCV's default and the released test loaders')
INTERPOLATIONS = {"linear": cv2.INTER_LINEAR, "area": cv2.INTER_AREA}
#: how many hypothesis intervals a 2-number depth line spans: num_depths ("span") or num_depths - 1 ("arange")
DEPTH_ENDS = {"span": 0, "arange": 1}
# Tanks intermediate scenes need the short-range cameras (cams_1); see TanksDataset for the warning rule.
LONG_RANGE_RATIO = 10.0


def resized_size(height: int, width: int, max_size: tuple[int, int]) -> tuple[int, int]:
    """(H, W) after the isotropic fit into ``max_size`` (H, W), no upscaling, each side floored to a multiple of 64."""
    scale = min(1.0, max_size[0] / height, max_size[1] / width)
    # + 1e-6: (max_h / h) * h may land just below max_h in floating point and lose a whole multiple of 64.
    return tuple(int(scale * side + 1e-6) // SIZE_MULTIPLE * SIZE_MULTIPLE for side in (height, width))


def prepare_view(img: np.ndarray, K: np.ndarray, crop_size: tuple[int, int] | None,
                 max_size: tuple[int, int] | None, source: str, image_size: tuple[int, int] | None = None,
                 interpolation: str = "linear", intrinsics: str = "authors") -> tuple[np.ndarray, np.ndarray]:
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
    if image_size is not None:
        nh, nw = int(image_size[0]), int(image_size[1])
    elif max_size is not None:
        nh, nw = resized_size(h, w, max_size)
        if nh == 0 or nw == 0:
            raise MVSDataError(f"{source}: image size {w}x{h} (WxH) fitted into max size {max_size[1]}x{max_size[0]} "
                               f"leaves no multiple of {SIZE_MULTIPLE}")
    else:
        nh, nw = h, w
    if (nh, nw) != (h, w):
        img = cv2.resize(img, (nw, nh), interpolation=INTERPOLATIONS[interpolation])
        K = resized_intrinsics(K, (h, w), (nh, nw), intrinsics)
        h, w = nh, nw
    check_image_size(h, w, source)
    return np.ascontiguousarray(img), K


def depth_range(cam: Camera, num_depths: int, interval_scale: float = 1.0,
                depth_end: str = "span") -> tuple[float, float]:
    """[depth_min, depth_max] of a camera file's depth line (rules in the module docstring)."""
    if cam.depth_max is not None:
        return cam.depth_min, cam.depth_max
    if cam.depth_interval > cam.depth_min:  # "MIN MAX": an interval is always far smaller than the nearest depth
        return cam.depth_min, cam.depth_interval
    steps = num_depths - DEPTH_ENDS[depth_end]
    return cam.depth_min, cam.depth_min + cam.depth_interval * interval_scale * steps


class MVSEvalDataset(Dataset):
    """Samples of the evaluation layout: every (scan, ref view of pair.txt) with its first ``n_views - 1`` sources.

    Each sample: ``imgs`` float32 (V, 3, H, W) in [0, 1]; ``proj_matrices`` {stage1..4: (V, 2, 4, 4)};
    ``depth_values`` float32 (2,) [min, max] in the cameras' unit; ``scan``, ``ref_view``, ``src_views`` (V-1,)
    long, ``filename`` = f"{scan}/{{}}/{ref:08d}" (format with e.g. "depth_est" to name outputs).

    Options: ``max_size``/``image_size``/``crop_size`` (H, W) or None, ``interpolation``, ``intrinsics`` and
    ``depth_end`` (see module docstring), ``camera_set`` the cam folder name (a str, or a mapping subset -> folder
    where subset is the scene path's first component), ``pair_file`` ("pair.txt", or "auto": new_pair.txt where it
    exists) for the network's sources (fusion always checks pair.txt's), ``subset`` a folder prepended to every
    scan, ``num_depths`` and ``interval_scale`` for 2-number depth lines, ``image_ext``.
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
        image_size: tuple[int, int] | None | str = "default",
        interpolation: str = "linear",
        intrinsics: str = "authors",
        depth_end: str = "default",
        camera_set: str | Mapping[str, str] = "cams",
        pair_file: str = "pair.txt",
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
        # an explicit bound replaces a default exact size, and the other way round
        if image_size == "default":
            image_size = None if max_size not in ("default", None) else defaults["image_size"]
        if max_size == "default" and image_size is not None:
            self.max_size = None
        self.resize_to = _size(image_size)
        self.depth_end = defaults["depth_end"] if depth_end == "default" else depth_end
        for name, value, known in (("interpolation", interpolation, INTERPOLATIONS),
                                   ("depth_end", self.depth_end, DEPTH_ENDS), ("pair_file", pair_file,
                                                                                {"pair.txt", "auto"})):
            if value not in known:
                raise MVSDataError(f"{self.kind} {name} must be one of {sorted(known)}, got {value!r}")
        if self.max_size is not None and self.resize_to is not None:
            raise MVSDataError(f"{self.kind}: give max_size (a bound) or image_size (an exact size), not both")
        self.interpolation, self.intrinsics, self.pair_file = interpolation, intrinsics, pair_file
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
            self.pairs[scan] = read_pair_file(folder / "pair.txt")
            pair_path = folder / "new_pair.txt"
            if self.pair_file != "auto" or not pair_path.is_file():
                pair_path = folder / "pair.txt"
            pairs = read_pair_file(pair_path) if pair_path.name != "pair.txt" else self.pairs[scan]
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
        self.image_size = self._prepare(read_image(path), self.cameras[scan][ref].intrinsic, str(path))[0].shape[:2]

    def _prepare(self, img: np.ndarray, K: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
        return prepare_view(img, K, self.crop_size, self.max_size, source, self.resize_to, self.interpolation,
                            self.intrinsics)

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
        """The scan's pair.txt (every scored source, e.g. the 10 that fusion checks)."""
        return self.pairs[scan]

    def sample_files(self, idx: int) -> list[NeededFile]:
        """The files sample ``idx`` reads: its views' images (any size: each is cropped and resized) and cameras."""
        scan, ref, src_views = self.samples[idx]
        return [*(NeededFile(self.image_path(scan, vid), "image") for vid in (ref, *src_views)),
                *(NeededFile(self.cam_path(scan, vid), "camera") for vid in (ref, *src_views))]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, idx: int) -> dict:
        scan, ref, src_views = self.samples[idx]
        imgs, extrinsics, intrinsics = [], [], []
        for vid in (ref, *src_views):
            path = self.image_path(scan, vid)
            cam = self.cameras[scan][vid]
            img, K = self._prepare(read_image(path), cam.intrinsic, str(path))
            if img.shape[:2] != self.image_size:
                raise MVSDataError(f"{path}: prepared size {img.shape[1]}x{img.shape[0]} differs from the "
                                   f"data set's {self.image_size[1]}x{self.image_size[0]} (WxH)")
            imgs.append(torch.from_numpy(img).permute(2, 0, 1))
            extrinsics.append(cam.extrinsic)
            intrinsics.append(K)
        depth_min, depth_max = depth_range(self.cameras[scan][ref], self.num_depths, self.interval_scale,
                                           self.depth_end)
        return make_sample(imgs, np.stack(extrinsics), np.stack(intrinsics), (depth_min, depth_max), scan, ref,
                           src_views, source=str(self.image_path(scan, ref)))


def _size(size) -> tuple[int, int] | None:
    return None if size is None else (int(size[0]), int(size[1]))


class DTUTestDataset(MVSEvalDataset):
    """DTU test set (1200x1600 images, 2-number depth lines): 5 views in the bound 864x1152, i.e. 832x1152 (H, W),
    depth range [425, 931.15], as the authors test MVSMamba (``max_size=(1200, 1600)``: 1152x1600, MVSMamba*)."""

    kind = "dtu_test"
    LAYOUT = ("the DTU test set in the MVSNet evaluation layout (<scan>/images/, <scan>/cams/, <scan>/pair.txt), "
              "e.g. data.root=/data/dtu_test")


class TanksDataset(MVSEvalDataset):
    """Tanks-and-Temples (scans like "intermediate/Family", or ``subset="intermediate"`` and "Family"): 1920x1080
    centre-cropped to 1920x1024 (cy -= 28), 21 views, no resize.

    Long-range warning rule: for a scene of the intermediate subset (``subset`` or the scan's first path component
    is "intermediate"), if the median over its views of depth_max / depth_min exceeds ``long_range_ratio``
    (default 10; the short-range ``cams_1`` ranges are a few times depth_min), a warning says the long-range cameras
    seem to be in use (the main cause of low intermediate scores).
    """

    kind = "tanks"
    LAYOUT = ("Tanks-and-Temples in the MVSNet layout (intermediate/<scene>/ and advanced/<scene>/ with images/, "
              "cams_1/, pair.txt), e.g. data.root=/data/tankandtemples")

    def _check_cameras(self, scan: str, cams: dict[int, Camera]) -> None:
        subset = self.subset or Path(scan).parts[0]
        if subset != "intermediate" or not cams:
            return
        ratios = [hi / lo for lo, hi in (depth_range(c, self.num_depths, self.interval_scale) for c in cams.values())
                  if lo > 0]
        ratio = float(np.median(ratios)) if ratios else float("inf")
        if ratio > self.long_range_ratio:
            message = (f"{self.scene_dir(scan) / self._camera_folder(scan)}: median depth_max/depth_min "
                       f"{ratio:.1f} > {self.long_range_ratio:g} looks like the long-range cameras; the "
                       "intermediate set needs the short-range ones (camera_set=cams_1)")
            warnings.warn(message, stacklevel=3)


class ETH3DDataset(MVSEvalDataset):
    """ETH3D (MVSNet-format high-res training scenes): 11 views resized to exactly 1600x2432 (H, W), as MVSFormer++
    (whose protocol the paper follows) resizes them."""

    kind = "eth3d"
    LAYOUT = ("ETH3D high-res scenes in the MVSNet layout (<scene>/images/, <scene>/cams/, <scene>/pair.txt), "
              "e.g. data.root=/data/eth3d")
