"""The SHA-256 of a file, as the records of shipped and built files (checkpoints, the CPU kernel) keep it."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path


def file_sha256(path: str | os.PathLike, chunk_bytes: int = 1 << 20) -> str:
    """The SHA-256 (hex) of a file's bytes, read in chunks of ``chunk_bytes``."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as stream:
        while block := stream.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()
