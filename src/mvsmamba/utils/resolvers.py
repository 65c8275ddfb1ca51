"""OmegaConf resolvers the configs use; importing this module registers them."""
from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def package_path(relative: str) -> str:
    """Absolute path of a file shipped inside the package (e.g. the standard scan lists)."""
    path = PACKAGE_DIR / relative
    if not path.exists():
        raise FileNotFoundError(f"{relative} is not shipped with mvsmamba ({path})")
    return str(path)


if not OmegaConf.has_resolver("pkg_path"):
    OmegaConf.register_new_resolver("pkg_path", package_path)
