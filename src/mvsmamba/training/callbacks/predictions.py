"""Write what the test loop predicts in the MVSNet output layout that :mod:`mvsmamba.fusion.scan` reads
(its :func:`~mvsmamba.fusion.scan.view_paths` names the files), with what produced every view.

Per scan folder under ``output_dir``: ``depth_est/{ref:08d}.pfm`` (depth, scene units) and ``.png`` (colour map with
a colour bar), ``confidence/{ref:08d}.pfm`` (final stage) and ``_stage1..3.pfm`` (earlier stages at full size, for
Tanks' confidence product) and ``.png``, ``cams/{ref:08d}_cam.txt`` (K at the depth map's resolution),
``confidence/{ref:08d}_ranking.pfm`` (the network's ranking confidence, which the photo data sets' fusion reads),
``images/{ref:08d}.jpg`` (the network's input image: the points' colours), and ``depth_est/{ref:08d}.json``, the
view's record: the producer's id and, where there is ground truth, the view's depth-error sums. It is written last,
so a view is complete exactly when its record names the current producer. :func:`write_scan_pairs` adds
``pair.txt`` (the data set's pair list restricted to the views written). ``output_dir/producer.json`` describes the
producer (weights, network, data options): a rerun reuses views only of the same producer; a record that no view
names (an evaluation that failed before its first view) is replaced. Every file is written atomically.

Samples that carry ``image_name`` (photos, COLMAP scenes) are named by the photo's stem instead of ``{ref:08d}``
(``views.json`` maps view ids to stems, :func:`~mvsmamba.fusion.scan.view_stems`); samples that carry
``image_size`` (a photo padded to the network's size) are cropped back to it: maps, image and cameras at the
photo's size at the network's scale (the padding is at the right and bottom, so K holds as it is).
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback

from mvsmamba.data.colmap import photo_stem
from mvsmamba.data.io import Camera, MVSDataError, write_cam_file, write_image, write_pair_file, write_pfm
from mvsmamba.fusion.scan import CONFIDENCE_FILES, confidence_path, view_paths, view_stem, write_view_stems
from mvsmamba.metrics import view_sums
from mvsmamba.utils.atomic import atomic_path

#: the four stages' confidence files, coarsest first (the last stage's has no suffix)
STAGE_SUFFIXES = CONFIDENCE_FILES["stage_product"]
PRODUCER_FILE = "producer.json"
log = logging.getLogger(__name__)


def weights_digest(module: torch.nn.Module) -> str:
    """SHA-256 (16 hex digits) of a module's state dict, names and bytes: the same weights give the same digest,
    whatever file or format they came from."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(str(tensor.dtype).encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def producer_id(producer: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(producer, sort_keys=True, default=str).encode()).hexdigest()[:16]


def record_path(scan_dir: str | Path, ref: int) -> Path:
    return Path(scan_dir) / "depth_est" / f"{view_stem(scan_dir, ref)}.json"


def _write_json(path: Path, value: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(value, indent=1))


def read_view_record(scan_dir: str | Path, ref: int) -> dict | None:
    try:
        return json.loads(record_path(scan_dir, ref).read_text())
    except (OSError, ValueError):
        return None


def is_written(scan_dir: str | Path, ref: int, producer: str | None = None, png: bool = False) -> bool:
    """Whether view ``ref`` is complete: the files fusion needs (and the PNGs when ``png``), and, given
    ``producer``, a record naming that producer."""
    paths = view_paths(scan_dir, ref)
    needed = ("depth", "confidence", "ranking_confidence", "cam", "image") + \
        (("depth_png", "confidence_png") if png else ())
    if not all(paths[k].is_file() for k in needed):
        return False
    if producer is None:
        return True
    record = read_view_record(scan_dir, ref)
    return record is not None and record.get("producer") == producer


def claim_output_dir(output_dir: Path, producer: Mapping[str, Any], overwrite: bool) -> str:
    """Make ``output_dir`` this producer's: an empty folder, one of the same producer (its views are reused), or
    any folder with ``overwrite`` (its views are redone). Returns the producer's id; raises MVSDataError for a
    folder of another producer."""
    ident = producer_id(producer)
    path = output_dir / PRODUCER_FILE
    # a record no view names (an evaluation that failed before its first view) holds nothing to mix: replaced
    if path.is_file() and not overwrite and _has_views(output_dir):
        try:
            theirs = json.loads(path.read_text())
        except ValueError:
            theirs = None
        if isinstance(theirs, Mapping) and theirs.get("id") == ident:
            return ident
        if isinstance(theirs, Mapping):
            changed = sorted(k for k in set(producer) | set(theirs.get("producer", {}))
                             if producer.get(k) != theirs.get("producer", {}).get(k))
            why = f"another producer (differs in: {', '.join(changed)})"
        else:
            why = f"an unreadable {PRODUCER_FILE}"
        raise MVSDataError(f"{output_dir} holds predictions of {why}; reusing them would mix runs. Use another "
                           "eval.output_dir, or eval.overwrite=true to redo every view there")
    if not path.is_file() and not overwrite and any(output_dir.glob("*/depth_est/*.pfm")):
        raise MVSDataError(f"{output_dir} holds depth maps that record no producer (an older version or another "
                           "tool); use another eval.output_dir, or eval.overwrite=true to redo every view there")
    _write_json(path, {"id": ident, "producer": dict(producer)})
    return ident


def _has_views(output_dir: Path) -> bool:
    """Whether any scan folder of ``output_dir`` holds a written view (its record)."""
    return any(output_dir.glob("*/depth_est/*.json"))


class PredictionWriter(Callback):
    """Writes depth, confidence, cameras, images and the view's record of every test sample under
    ``output_dir/{scan}``.

    png: also write colour-mapped PNGs of depth and confidence (with colour bars). producer: the id of what
    produces the maps (:func:`claim_output_dir`). thresholds: the precision thresholds of the per-view sums.
    ``written``: {scan: set of reference ids} written by this run; ``seconds``: the test loop's wall time. Views
    named after photos log a line each (``depth 3/10: IMG_5``), for the log file where no progress bar shows.
    """

    def __init__(self, output_dir: str | Path, png: bool = True, producer: str = "",
                 thresholds: Sequence[float] = (1.0, 2.0, 4.0)):
        self.output_dir = Path(output_dir)
        self.png = bool(png)
        self.producer = producer
        self.thresholds = tuple(thresholds)
        self.written: dict[str, set[int]] = {}
        self.seconds: float | None = None
        self._start = 0.0

    def scan_dir(self, scan: str) -> Path:
        return self.output_dir / scan

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.written, self._start = {}, time.perf_counter()

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.seconds = time.perf_counter() - self._start

    def on_test_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: dict,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        depth = outputs["depth"].detach().float().cpu()
        stages = outputs["confidence_stages"].detach().float().cpu().numpy()
        ranking = outputs.get("ranking_confidence")
        ranking = ranking.detach().float().cpu().numpy() if ranking is not None else None
        extrinsics = batch["proj_matrices"]["stage4"][:, 0, 0].double().cpu().numpy()
        intrinsics = batch["proj_matrices"]["stage4"][:, 0, 1, :3, :3].double().cpu().numpy()
        ranges = batch["depth_values"].double().cpu().numpy()
        images = batch["imgs"][:, 0].permute(0, 2, 3, 1).float().cpu().numpy()
        for i, (scan, ref) in enumerate(zip(batch["scan"], batch["ref_view"].tolist())):
            scan_dir, ref = self.scan_dir(scan), int(ref)
            if "image_name" in batch:  # named after the photo, before any of its files is written
                write_view_stems(scan_dir, {ref: photo_stem(batch["image_name"][i])})
                done = sum(map(len, self.written.values())) + 1
                total = int(sum(trainer.num_test_batches)) * len(batch["scan"])
                log.info("depth %d/%d: %s (%.1f s)", done, total, batch["image_name"][i],
                         time.perf_counter() - self._start)
            h, w = (int(v) for v in batch["image_size"][i]) if "image_size" in batch else depth.shape[1:]
            view_depth, view_stages = depth[i, :h, :w].numpy(), stages[i, :, :h, :w]
            paths = view_paths(scan_dir, ref)
            write_pfm(paths["depth"], view_depth)
            for suffix, confidence in zip(STAGE_SUFFIXES, view_stages):
                write_pfm(confidence_path(scan_dir, ref, suffix), confidence)
            if ranking is not None:  # what the photo data sets' fusion reads (CONFIDENCE_FILES["ranking"])
                write_pfm(paths["ranking_confidence"], ranking[i, :h, :w])
            lo, hi = float(ranges[i, 0]), float(ranges[i, -1])
            write_cam_file(paths["cam"], Camera(extrinsics[i], intrinsics[i], lo, (hi - lo) / 192, 192, hi))
            write_image(paths["image"], images[i, :h, :w])
            if self.png:
                from mvsmamba.visualization import depth_to_rgb, save_confidence_png
                from mvsmamba.visualization.colormaps import save_png

                unit = batch["depth_unit"][i] if "depth_unit" in batch else "mm"
                save_png(paths["depth_png"], depth_to_rgb(view_depth, (lo, hi), label=f"depth ({unit})"))
                save_confidence_png(paths["confidence_png"], view_stages[-1])
            sums = None
            if "depth_gt" in outputs:
                sums = view_sums(depth[i], outputs["depth_gt"][i].detach().cpu(), outputs["mask"][i].detach().cpu(),
                                 self.thresholds)
            _write_json(record_path(scan_dir, ref), {"producer": self.producer, "sums": sums})
            self.written.setdefault(scan, set()).add(ref)


def views_records(output_dir: Path, keys: Iterable[tuple[str, int]],
                  producer: str) -> tuple[list[dict], list[tuple[str, int]]]:
    """The records of the views ``keys`` (in that order) that ``producer`` wrote, and the keys of the others."""
    records, missing = [], []
    for scan, ref in keys:
        record = read_view_record(output_dir / scan, ref)
        if record is None or record.get("producer") != producer:
            missing.append((scan, ref))
        else:
            records.append(record)
    return records, missing


def write_scan_pairs(scan_dir: Path, pairs: list[tuple[int, list[tuple[int, float]]]],
                     producer: str | None = None) -> Path:
    """pair.txt of a prediction folder: the references written (by this run or earlier runs of the same producer),
    each with its sources that were written too."""
    done = {ref for ref, _ in pairs if is_written(scan_dir, ref, producer)}
    kept = [(ref, [(s, score) for s, score in sources if s in done]) for ref, sources in pairs if ref in done]
    path = scan_dir / "pair.txt"
    write_pair_file(path, kept)
    return path


__all__ = ["PredictionWriter", "claim_output_dir", "is_written", "views_records",
           "weights_digest", "write_scan_pairs"]
