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


def scene_names(setting: str, count: int, start: int = 0) -> list[str]:
    """Names of generated scenes: ``${scene_names:train,400}`` -> train_0000 ... train_0399 (``start`` first)."""
    return [f"{setting}_{i:04d}" for i in range(int(start), int(start) + int(count))]


if not OmegaConf.has_resolver("scene_names"):
    OmegaConf.register_new_resolver("scene_names", scene_names)
if not OmegaConf.has_resolver("pkg_path"):
    OmegaConf.register_new_resolver("pkg_path", package_path)
