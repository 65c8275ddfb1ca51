"""COLMAP's structure from motion through its Python bindings (pycolmap, the ``photos`` extra): SIFT features,
matching, incremental mapping and undistortion to pinhole images, in-process, cached.

The cache of a folder lives in ``<photos>/.mvsmamba/sfm_<key>/`` (or ``<fallback>/<folder name>_<key>/`` where the
photos' folder is read-only), keyed by the photos' names and bytes, the options and pycolmap's version, so a rerun
reuses it and a changed photo or option makes a new one. It is built in a ``.partial`` folder and renamed when
complete: a run that fails or is killed leaves nothing a rerun would take for a model. Inside::

    photos/        while it runs: the photos as the user sees them (EXIF orientation applied), what SfM reads
    database.db    features and matches
    sparse/        the largest model (COLMAP binary)
    scene/         images/ (undistorted, pinhole, longest side <= max_size) and sparse/: what MVS reads
    sfm.json       the record: options, registered and unregistered photos (with the reason), reprojection
                   error, points, seconds per stage
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

from mvsmamba.data.io import MVSDataError
from mvsmamba.photos.folder import Photo, oriented_copy, writable_folder

__all__ = ["SfmOptions", "Stages", "cached_sfm", "import_pycolmap", "MATCHERS"]

log = logging.getLogger(__name__)

#: bump when what the cache holds changes
SFM_VERSION = 2
RECORD = "sfm.json"
#: matchers by name; "auto": exhaustive up to ``exhaustive_max`` photos, sequential (name order) beyond
MATCHERS = ("auto", "exhaustive", "sequential", "spatial")


def import_pycolmap():
    """pycolmap, or MVSDataError naming the extra that installs it."""
    try:
        import pycolmap  # here: an optional dependency (the photos extra)
    except ImportError:
        raise MVSDataError("data=photos runs COLMAP through pycolmap, which is not installed: "
                           "pip install -e \".[photos]\" (or pip install pycolmap)") from None
    return pycolmap


@dataclass(frozen=True)
class SfmOptions:
    """What SfM does (all in the cache key). max_image_size: longest side SIFT sees; camera_model: COLMAP's model
    per camera (one camera per photo size: a phone's photos share one); matcher: :data:`MATCHERS` ("spatial" needs GPS in the photos' EXIF);
    exhaustive_max: the photos up to which "auto" matches every pair; sequential_overlap: the neighbours in name
    order each photo is matched with; max_size: longest side of the undistorted images MVS reads; num_threads:
    -1 every core (not in the key: it changes the time, not the model's purpose)."""

    max_image_size: int = 1600
    camera_model: str = "SIMPLE_RADIAL"
    matcher: str = "auto"
    exhaustive_max: int = 40
    sequential_overlap: int = 10
    max_size: int = 640
    num_threads: int = -1
    seed: int = 0

    def key(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "num_threads"}

    def matcher_for(self, n_photos: int) -> str:
        if self.matcher not in MATCHERS:
            raise MVSDataError(f"data.options.sfm.matcher must be one of {', '.join(MATCHERS)}, got {self.matcher!r}")
        if self.matcher != "auto":
            return self.matcher
        return "exhaustive" if n_photos <= self.exhaustive_max else "sequential"


class Stages:
    """Seconds per stage, each logged when it starts and ends (the run's log file has the lines), with a spinner
    and the elapsed time on a terminal (COLMAP reports no progress within a stage)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str, what: str) -> Iterator[None]:
        log.info("%s: %s", name, what)
        start = time.perf_counter()
        with _spinner(f"{name}: {what}"):
            yield
        self.seconds[name] = round(time.perf_counter() - start, 2)
        log.info("%s: done in %.1f s", name, self.seconds[name])


def _spinner(text: str):
    if not sys.stderr.isatty():
        return contextlib.nullcontext()
    progress = Progress(SpinnerColumn(), TextColumn(text), TimeElapsedColumn(), transient=True)
    progress.add_task(text, total=None)
    return progress


def cache_key(photos: list[Photo], options: SfmOptions, pycolmap_version: str) -> str:
    content = {"version": SFM_VERSION, "pycolmap": pycolmap_version, "options": options.key(),
               "photos": [(p.name, p.sha256) for p in photos]}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


def cache_folder(folder: Path, key: str, fallback: Path | None) -> Path:
    """Where the model of ``folder`` with ``key`` lives: beside the photos, else under ``fallback``."""
    beside = folder / ".mvsmamba"
    if writable_folder(beside):
        return beside / f"sfm_{key}"
    if fallback is None or not writable_folder(Path(fallback)):
        raise MVSDataError(f"{folder} is not writable and neither is data.options.fallback_cache_dir={fallback}: "
                           "set it to a folder you can write (e.g. data.options.fallback_cache_dir=/tmp/sfm)")
    log.info("%s is read-only: the SfM model goes to %s", folder, fallback)
    return Path(fallback) / f"{folder.resolve().name}_{key}"


def cached_sfm(folder: Path, photos: list[Photo], options: SfmOptions, fallback: Path | None) -> tuple[Path, dict]:
    """The undistorted scene (``scene/``) of the readable ``photos`` of ``folder`` and its record: from the cache
    when it holds them, else computed (see the module's docstring)."""
    pycolmap = import_pycolmap()
    key = cache_key(photos, options, pycolmap.__version__)
    target = cache_folder(folder, key, fallback)
    if (target / RECORD).is_file():
        record = json.loads((target / RECORD).read_text())
        log.info("SfM: reusing the model of %d photos in %s", len(record["registered"]), target)
        return target / "scene", {**record, "reused": True}
    partial = target.with_name(f"{target.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        record = _run(pycolmap, folder, photos, options, partial)
        record["key"] = key
        (partial / RECORD).write_text(json.dumps(record, indent=1))
        shutil.rmtree(target, ignore_errors=True)
        os.replace(partial, target)
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return target / "scene", {**record, "reused": False}


def _quiet(pycolmap) -> None:
    """COLMAP's own log lines to warnings only (our stages log what happens)."""
    with contextlib.suppress(AttributeError):
        pycolmap.logging.minloglevel = 1


def _run(pycolmap, folder: Path, photos: list[Photo], options: SfmOptions, work: Path) -> dict:
    _quiet(pycolmap)
    stages = Stages()
    image_dir, database = work / "photos", work / "database.db"
    for photo in photos:
        oriented_copy(folder / photo.name, image_dir / photo.name, photo)
    device = pycolmap.Device.cpu
    threads = options.num_threads
    with stages("extraction", f"SIFT features of {len(photos)} photos (longest side {options.max_image_size})"):
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.max_image_size, extraction.num_threads, extraction.use_gpu = options.max_image_size, threads, False
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = options.camera_model
        by_size: dict[tuple[int, int], list[str]] = {}
        for photo in photos:  # one camera per photo size (one call of SINGLE mode per size)
            by_size.setdefault(photo.size, []).append(photo.name)
        for names in by_size.values():
            pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                      reader_options=reader, extraction_options=extraction, device=device)
    matcher = options.matcher_for(len(photos))
    with stages("matching", f"{matcher} matching"):
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads, matching.use_gpu = threads, False
        if matcher == "sequential":
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = options.sequential_overlap
            pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing, device=device)
        else:
            getattr(pycolmap, f"match_{matcher}")(database, matching_options=matching, device=device)
    with stages("mapping", f"incremental mapping of {len(photos)} photos"):
        mapping = pycolmap.IncrementalPipelineOptions()
        mapping.num_threads, mapping.random_seed = threads, options.seed
        registered = [0]

        def next_image() -> None:  # COLMAP registers one photo after the other
            registered[0] += 1
            if not sys.stderr.isatty():
                return
            print(f"\rmapping: {registered[0]}/{len(photos)} photos registered", end="", file=sys.stderr, flush=True)

        models = pycolmap.incremental_mapping(database, image_dir, work / "models", mapping,
                                              next_image_callback=next_image)
        if sys.stderr.isatty():
            print(file=sys.stderr)
    if not models:
        raise MVSDataError(f"{folder}: SfM registered none of the {len(photos)} photos (too few matches: do the "
                           "photos overlap, with texture, taken from different positions?)")
    sizes = {k: m.num_reg_images() for k, m in models.items()}
    best = max(sizes, key=lambda k: (sizes[k], -k))
    model = models[best]
    names = {model.image(i).name for i in model.reg_image_ids()}
    if len(names) < 2:
        raise MVSDataError(f"{folder}: SfM registered {len(names)} of {len(photos)} photos, MVS needs at least 2")
    elsewhere = {model_.image(i).name: k for k, model_ in models.items() if k != best for i in model_.reg_image_ids()}
    unregistered = {}
    for photo in photos:
        if photo.name in names:
            continue
        if photo.name in elsewhere:
            unregistered[photo.name] = (f"in a separate SfM model of {sizes[elsewhere[photo.name]]} photos that "
                                        "shares too few matches with the main one")
        else:
            unregistered[photo.name] = "SfM could not place it (too few matches with the other photos)"
    (work / "sparse").mkdir(parents=True)
    model.write(work / "sparse")
    with stages("undistortion", f"{len(names)} photos to pinhole images (longest side {options.max_size})"):
        undistort = pycolmap.UndistortCameraOptions()
        undistort.max_image_size = options.max_size
        pycolmap.undistort_images(work / "scene", work / "sparse", image_dir, undistort_options=undistort,
                                  num_threads=threads)
    shutil.rmtree(image_dir)  # the copies: scene/images holds what MVS reads
    for extra in ("stereo", "run-colmap-geometric.sh", "run-colmap-photometric.sh"):  # PatchMatch's, not ours
        path = work / "scene" / extra
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
    return {"version": SFM_VERSION, "pycolmap": pycolmap.__version__, "options": options.key(), "matcher": matcher,
            "photos": [p.name for p in photos], "registered": sorted(names), "unregistered": unregistered,
            "models": len(models), "reprojection_error_px": round(float(model.compute_mean_reprojection_error()), 4),
            "points3D": int(model.num_points3D()), "seconds": stages.seconds}


def summary_line(record: Mapping) -> str:
    return (f"SfM registered {len(record['registered'])} of {len(record['photos'])} photos, "
            f"{record['points3D']:,} points, reprojection error {record['reprojection_error_px']:.2f} px")
