"""A user's folder of photographs: what it holds (photos, unreadable files, other files), the photos as the user
sees them (EXIF orientation applied) and the digest that keys the SfM cache.

Only the folder's own files count (no sub-folders, no hidden files: the cache lives in ``.mvsmamba/``).
"""
from __future__ import annotations

import os
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from PIL import Image, ImageOps, UnidentifiedImageError

from mvsmamba.data.colmap import IMAGE_SUFFIXES, photo_stem
from mvsmamba.data.io import MVSDataError
from mvsmamba.utils.digest import file_sha256

__all__ = ["Photo", "list_photos", "oriented_copy", "writable_folder"]

#: EXIF tag of the orientation (1 = as stored; 2-8 = mirrored and/or rotated)
EXIF_ORIENTATION = 0x0112


@dataclass
class Photo:
    """One file of the folder and what became of it.

    status: "registered", "unregistered" (SfM could not place it), "unreadable" or "not an image"; reason: why,
    for the last three; size: (W, H) as the user sees it (EXIF orientation applied); rotated: whether EXIF asked
    for a rotation or mirror; sha256: the file's digest (the cache key)."""

    name: str
    status: str = "found"
    reason: str | None = None
    size: tuple[int, int] | None = None
    rotated: bool = False
    sha256: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def stem(self) -> str:
        return photo_stem(self.name)

    def as_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k != "extra" and v not in (None, False)}
        out["size"] = list(self.size) if self.size else None
        return {**out, "stem": self.stem, **self.extra}


def _inspect(path: Path) -> Photo:
    photo = Photo(path.name)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        photo.status, photo.reason = "not an image", f"suffix {path.suffix or '(none)'} is not one of " \
                                                     f"{', '.join(IMAGE_SUFFIXES)}"
        return photo
    try:
        with Image.open(path) as img:
            img.load()  # decodes the pixels: a truncated file fails here, not in SfM
            orientation = int(img.getexif().get(EXIF_ORIENTATION, 1) or 1)
            w, h = img.size
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as error:
        photo.status, photo.reason = "unreadable", f"cannot decode it ({str(error).splitlines()[0][:80]})"
        return photo
    photo.rotated = orientation != 1
    photo.size = (h, w) if orientation in (5, 6, 7, 8) else (w, h)  # 5-8 turn the picture by 90 degrees
    photo.sha256 = file_sha256(path)
    return photo


def list_photos(folder: str | Path) -> list[Photo]:
    """Every file of ``folder`` in name order, inspected (photos decoded once); raises MVSDataError for a missing
    folder. Names sort as the user sees them: ``IMG_5`` before ``IMG_10``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MVSDataError(f"{folder}: photo folder not found (data.root must be a folder of photographs)")
    files = [p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")]
    return [_inspect(p) for p in sorted(files, key=lambda p: _natural_key(p.name))]


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def oriented_copy(source: Path, target: Path, photo: Photo) -> None:
    """``source`` at ``target`` as the user sees it: rotated/mirrored per its EXIF orientation (then saved without
    the tag, JPEG quality 95), else copied byte for byte."""
    target.parent.mkdir(parents=True, exist_ok=True)
    if not photo.rotated:
        shutil.copyfile(source, target)
        return
    with Image.open(source) as img:
        upright = ImageOps.exif_transpose(img).convert("RGB")
    upright.save(target, quality=95) if target.suffix.lower() in (".jpg", ".jpeg") else upright.save(target)


def writable_folder(folder: Path) -> bool:
    """Whether files can be created in ``folder`` (made if missing)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK | os.X_OK)
