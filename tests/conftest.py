"""Shared fixtures: configs composed from conf/ the way the entry points compose them, and the entry points run as
a user runs them."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

import mvsmamba.utils.resolvers  # noqa: F401  (config resolvers)

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


def _compose(name: str, overrides: list[str], root: Path):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=name, overrides=overrides, return_hydra_config=True)
    HydraConfig().set_config(cfg)
    with open_dict(cfg):
        cfg.paths.root_dir = str(root)
        cfg.paths.data_dir = str(root / "data")
        cfg.paths.log_dir = str(root / "logs")
        cfg.paths.output_dir = str(root / "out")
    return cfg


@pytest.fixture(scope="session")
def composer():
    """composer(name, overrides, root) -> DictConfig with data, logs and output under ``root`` (for fixtures wider
    than one test)."""
    yield _compose
    GlobalHydra.instance().clear()


@pytest.fixture
def compose_config(tmp_path):
    """compose_config(name, overrides) -> DictConfig with paths under tmp_path, ready to instantiate."""

    def make(name: str = "train", overrides: list[str] | None = None):
        return _compose(name, overrides or [], tmp_path)

    yield make
    GlobalHydra.instance().clear()


@pytest.fixture(scope="session")
def entry_point():
    """entry_point(script, *overrides, cwd=..., env=...) runs ``src/<script>.py`` as a user does and returns the
    finished process (stdout and stderr as text)."""

    def run(script: str, *overrides: str, cwd: Path = ROOT, timeout: float = 600, env: dict | None = None):
        environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests")]),
                       **(env or {})}
        return subprocess.run([sys.executable, str(ROOT / "src" / f"{script}.py"), *overrides], cwd=cwd,
                              env=environment, capture_output=True, text=True, timeout=timeout)

    return run
