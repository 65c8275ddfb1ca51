"""The end of a ``data=photos`` evaluation: the index of what became of every photo, the pictures (the cloud from
a few cameras, a contact sheet) and the summary, all under the evaluation's output folder::

    index.json                    per photo: status (and why not registered), size, camera, the files named after it
    pictures/cloud.png            the fused cloud from three of the cameras (backed off a little)
    pictures/contact_sheet.png    photo / depth / confidence per registered photo
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from mvsmamba.data.io import read_image, read_pfm
from mvsmamba.data.predictions import view_paths
from mvsmamba.fusion.ply import read_ply
from mvsmamba.photos.dataset import PhotosDataset
from mvsmamba.utils.atomic import atomic_path
from mvsmamba.visualization.colormaps import save_png
from mvsmamba.visualization.photos import cloud_picture, contact_sheet

__all__ = ["after_evaluation", "photo_index"]

log = logging.getLogger(__name__)
INDEX = "index.json"
#: rows of the contact sheet at most (a long sequence keeps every n-th photo)
SHEET_ROWS = 24


def _photos_dataset(datamodule) -> Any:
    dataset = getattr(datamodule, "datasets", {}).get("test")
    dataset = getattr(dataset, "dataset", dataset)  # the Subset of the views a rerun still had to write
    return dataset if isinstance(dataset, PhotosDataset) else None


def photo_index(dataset, scan_dir: Path, output_dir: Path) -> list[dict]:
    """Per file of the photos' folder: its status and, when registered, its view id, camera (K and world->camera
    at the depth map's size (W, H)) and output files (relative to ``output_dir``, None where not written)."""
    scene = dataset.scenes["."]
    position = {name: k for k, name in enumerate(scene.names)}
    rows = []
    for photo in dataset.photos:
        row = photo.as_dict()
        k = position.get(photo.name)
        if k is not None:
            view = scene.view_id(k)
            h, w = scene.view_sizes[k]
            paths = view_paths(scan_dir, view)
            row.update(view=view, camera={"size": [w, h], "K": scene.K[k].round(6).tolist(),
                                          "world_to_camera": scene.extrinsics[k].round(8).tolist()},
                       files={key: str(path.relative_to(output_dir)) if path.is_file() else None
                              for key, path in paths.items()})
        rows.append(row)
    return rows


def _pictures(dataset, scan_dir: Path, ply: str | None, pictures: Path) -> dict[str, str]:
    scene, unit, out = dataset.scenes["."], dataset.depth_unit, {}
    written = [k for k in range(len(scene.names)) if view_paths(scan_dir, scene.view_id(k))["depth"].is_file()]
    if ply:
        cloud = read_ply(ply)
        chosen = sorted({written[0], written[len(written) // 2], written[-1]}) if written else []
        views = [(Path(scene.names[k]).stem, scene.K[k], scene.extrinsics[k], scene.view_sizes[k]) for k in chosen]
        out["cloud"] = str(save_png(pictures / "cloud.png", cloud_picture(cloud.points, cloud.colors, views, unit)))
    rows, ranked = [], True
    for k in written[:: max(1, -(-len(written) // SHEET_ROWS))]:
        paths = view_paths(scan_dir, scene.view_id(k))
        # the confidence that orders the errors (docs/confidence.md), where the network wrote it: which pixels to trust
        ranked = ranked and paths["ranking_confidence"].is_file()
        rows.append((Path(scene.names[k]).stem, read_image(paths["image"]), read_pfm(paths["depth"]),
                     paths, tuple(scene.depth_ranges[k])))
    key = "ranking_confidence" if ranked else "confidence"
    rows = [(title, image, depth, read_pfm(paths[key]), depth_range) for title, image, depth, paths, depth_range in rows]
    if rows:
        label = "ranking confidence" if ranked else "confidence"
        out["contact_sheet"] = str(save_png(pictures / "contact_sheet.png",
                                            contact_sheet(rows, unit, confidence_label=label)))
    return out


def after_evaluation(datamodule, trainer, output_dir: str | Path, record: dict) -> dict:
    """For a ``data=photos`` evaluation (nothing otherwise): write the index and pictures, log the summary and
    return what goes into results.json (``photos``: counts, SfM, points, seconds per stage, where things are)."""
    dataset = _photos_dataset(datamodule)
    if dataset is None:
        return {}
    output_dir = Path(output_dir)
    scan = dataset.scan_name(".")
    scan_dir = output_dir / "predictions" / scan
    fused = (record.get("fusion") or {}).get(scan) or {}
    ply = fused.get("ply")
    index = photo_index(dataset, scan_dir, output_dir)
    pictures = _pictures(dataset, scan_dir, ply, output_dir / "pictures")
    # the prediction writer, found by what it exposes (training's callbacks sit above this room)
    writer = next((c for c in trainer.callbacks if hasattr(c, "written") and hasattr(c, "seconds")), None)
    seconds = dict(dataset.sfm.get("seconds", {})) if not dataset.sfm.get("reused") else {"sfm (cached)": 0.0}
    if writer is not None and writer.seconds is not None:
        seconds["depth"] = round(writer.seconds, 2)
    if ply and Path(f"{ply}.json").is_file():
        seconds["fusion"] = json.loads(Path(f"{ply}.json").read_text()).get("seconds")
    counts = {status: sum(p["status"] == status for p in index) for status in dict.fromkeys(p["status"] for p in index)}
    summary = {"folder": str(dataset.folder.resolve()), "files": len(index), "counts": counts,
               "registered": counts.get("registered", 0), "unit": dataset.depth_unit,
               "reprojection_error_px": dataset.sfm.get("reprojection_error_px"), "points": fused.get("points", 0),
               "ply": ply, "seconds": seconds, "pictures": pictures, "sfm": dataset.sfm}
    with atomic_path(output_dir / INDEX) as tmp:
        tmp.write_text(json.dumps({**summary, "photos": index}, indent=1, default=str))
    _log_summary(summary, index, output_dir)
    return {"photos": {k: v for k, v in summary.items() if k != "sfm"} | {"index": str(output_dir / INDEX)}}


def _log_summary(summary: dict, index: list[dict], output_dir: Path) -> None:
    found = sum(p["status"] != "not an image" for p in index)
    error = summary["reprojection_error_px"]
    log.info("photos: %d found, %d registered%s; %s points written (%s)", found, summary["registered"],
             f", reprojection error {error:.2f} px" if error is not None else "", f"{summary['points']:,}",
             summary["unit"])
    for p in index:
        if p["status"] != "registered":
            log.info("  %s: %s, %s", p["name"], p["status"], p.get("reason"))
    log.info("time per stage: %s", ", ".join(f"{k} {v:.1f} s" for k, v in summary["seconds"].items() if v is not None))
    log.info("cloud: %s; pictures: %s; index: %s", summary["ply"], ", ".join(summary["pictures"].values()) or "none",
             output_dir / INDEX)
