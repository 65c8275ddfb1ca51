"""``data=photos``: a folder of photographs -> COLMAP's poses (pycolmap, cached) -> the test samples of the
registered photos (:class:`~mvsmamba.data.colmap.ColmapDataset` on the undistorted scene).

A folder that already holds a COLMAP model (``images/`` and ``sparse/``) skips SfM. Photos SfM cannot place, files
that do not decode and files that are not images are named in a warning, counted and listed in the index the
evaluation writes (:func:`mvsmamba.photos.report.after_evaluation`); the others go on.
"""
from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mvsmamba.data.colmap import ColmapDataset, _sparse_dir, qvec_to_rotmat, read_model
from mvsmamba.data.io import MVSDataError
from mvsmamba.photos.folder import Photo, list_photos
from mvsmamba.photos.sfm import SfmOptions, cached_sfm, summary_line

__all__ = ["PhotosDataset"]

log = logging.getLogger(__name__)


class PhotosDataset(ColmapDataset):
    """Test samples of the photos in ``root`` (``scans`` must be ``["."]``: the folder is the scene, named after
    it). sfm: :class:`~mvsmamba.photos.sfm.SfmOptions` fields (``max_size`` is this data set's); n_views: at
    most the registered photos (fewer registered: all of them, with a warning); known_distance: ``[photo_a,
    photo_b, distance]``, the distance between the two cameras in ``unit``, which sets ``scale``;
    fallback_cache_dir: where the model goes when ``root`` is read-only.

    ``photos``: every file of the folder (:class:`~mvsmamba.photos.folder.Photo`), with its status; ``sfm``: the
    SfM record (or ``{"existing_model": path}``)."""

    LAYOUT = ("your photographs: a folder of JPEG, PNG, TIFF or BMP files, e.g. data.root=/my/photos (or images/ "
              "with a COLMAP model in sparse/)")

    def __init__(self, root: str | Path, scans: Sequence[str] = (".",), split: str = "test", n_views: int = 5,
                 max_size: int | None = 640, num_depths: int = 192, seed: int = 0, scale: float | None = None,
                 unit: str | None = None, known_distance: Sequence | None = None,
                 sfm: Mapping | None = None, fallback_cache_dir: str | Path | None = None) -> None:
        folder = Path(root)
        if list(scans) not in (["."], [""]):
            raise MVSDataError(f"data=photos reads one folder of photos (data.root); data.test_scans must be [.], "
                               f"got {list(scans)}")
        self.folder = folder
        scene, self.photos, self.sfm = self._scene(folder, max_size, seed, dict(sfm or {}), fallback_cache_dir)
        registered = [p for p in self.photos if p.status == "registered"]
        if int(n_views) > len(registered):
            log.warning("%d photos registered, fewer than n_views=%d: each depth map uses all %d", len(registered),
                        int(n_views), len(registered))
            n_views = len(registered)
        if known_distance is not None:
            scale = self._scale_from(scene, known_distance, unit)
        super().__init__(scene, ["."], split, n_views, max_size, num_depths, seed, scale, unit)

    # ------------------------------------------------------------------------------------------ scene

    def _scene(self, folder: Path, max_size, seed, sfm: dict, fallback) -> tuple[Path, list[Photo], dict]:
        if _sparse_dir(folder) is not None and (folder / "images").is_dir():
            photos = list_photos(folder / "images")
            names = {im.name for im in read_model(_sparse_dir(folder)).images.values()}
            for photo in photos:
                if photo.name in names:
                    photo.status = "registered"
                elif photo.status == "found":
                    photo.status, photo.reason = "unregistered", "not in the COLMAP model"
            log.info("%s holds a COLMAP model: SfM skipped", folder)
            return folder, photos, {"existing_model": str(_sparse_dir(folder))}
        photos = list_photos(folder)
        readable = [p for p in photos if p.status == "found"]
        for photo in photos:
            if photo.status != "found":
                log.warning("%s: skipped, %s", folder / photo.name, photo.reason)
        if not readable:
            others = f" ({len(photos)} other files)" if photos else ""
            raise MVSDataError(f"{folder}: no photographs found{others}; data.root must be a folder of photos "
                               f"({', '.join(sorted({'.jpg', '.png', '.tif', '.bmp'}))}, ...)")
        if len(readable) < 2:
            raise MVSDataError(f"{folder}: one photo ({readable[0].name}); MVS needs at least 2 overlapping photos "
                               "taken from different positions")
        fields = set(SfmOptions.__dataclass_fields__)
        unknown = set(sfm) - fields
        if unknown:
            raise MVSDataError(f"data.options.sfm: unknown options {sorted(unknown)} (known: {sorted(fields)})")
        options = SfmOptions(**{"seed": seed, **sfm, "max_size": int(max_size or 100_000)})
        scene, record = cached_sfm(folder, readable, options, Path(fallback) if fallback else None)
        for photo in readable:
            if photo.name in record["unregistered"]:
                photo.status, photo.reason = "unregistered", record["unregistered"][photo.name]
                log.warning("%s: not registered, %s; the other photos go on", folder / photo.name, photo.reason)
            else:
                photo.status = "registered"
        log.info("%s", summary_line(record))
        return scene, photos, record

    def _scale_from(self, scene: Path, known: Sequence, unit: str | None) -> float:
        """Scene units -> ``unit`` from the distance between two photos' cameras."""
        if len(known) != 3:
            raise MVSDataError(f"data.options.known_distance must be [photo_a, photo_b, distance], got {list(known)}")
        a, b, distance = str(known[0]), str(known[1]), float(known[2])
        model = read_model(_sparse_dir(scene))
        centres = {}
        for im in model.images.values():
            R = qvec_to_rotmat(im.qvec)
            centres[im.name] = -R.T @ im.tvec
            centres[Path(im.name).stem] = centres[im.name]
        missing = [n for n in (a, b) if n not in centres]
        if missing:
            raise MVSDataError(f"data.options.known_distance names {missing[0]!r}, which is not a registered photo")
        apart = float(np.linalg.norm(centres[a] - centres[b]))
        if not (distance > 0 and apart > 0):
            raise MVSDataError(f"data.options.known_distance: {a} and {b} must be apart and the distance > 0")
        log.info("scale: %s and %s are %.4g scene units apart, %g %s: 1 scene unit = %.4g %s", a, b, apart, distance,
                 unit or "units", distance / apart, unit or "units")
        return distance / apart

    def scan_name(self, scan: str) -> str:
        """Outputs are named after the photos' folder (not the cache's)."""
        return self.folder.resolve().name
