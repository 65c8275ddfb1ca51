"""A synthetic scan folder in the MVSNet output layout, built from exact ground-truth depth maps."""
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from mvsmamba.data.io import read_pfm, write_pfm
from mvsmamba.synthetic.eval_layouts import write_eval_layout

IMAGE_SIZE = (64, 96)
N_VIEWS = 6


@pytest.fixture(autouse=True)
def one_torch_thread():
    """The tiny tensors here gain nothing from threads, and on a busy 2-core runner OpenMP's spinning threads
    make them 40x slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def write_outputs(scan_dir: Path, depth_fn=lambda d, v: d, confidence: float = 1.0) -> Path:
    """Fill depth_est/ and confidence/ (+ _stage1..3) from depth_gt/, with depth_fn(depth, view) applied."""
    for v in range(N_VIEWS):
        depth = read_pfm(scan_dir / "depth_gt" / f"{v:08d}.pfm")
        write_pfm(scan_dir / "depth_est" / f"{v:08d}.pfm",
                  np.where(depth > 0, depth_fn(depth, v), 0).astype(np.float32))
        for suffix in ("", "_stage1", "_stage2", "_stage3"):
            write_pfm(scan_dir / "confidence" / f"{v:08d}{suffix}.pfm", np.full_like(depth, confidence))
    return scan_dir


@pytest.fixture(scope="session")
def synthetic_layout(tmp_path_factory) -> Path:
    """Read-only: images, cams, pair.txt and depth_gt of synthetic scan1 (64x96, 6 views)."""
    root = tmp_path_factory.mktemp("fusion_layout")
    write_eval_layout(root, ["scan1"], IMAGE_SIZE, n_views=N_VIEWS)
    return root / "scan1"


@pytest.fixture
def scan_copy(synthetic_layout, tmp_path):
    """scan_copy(depth_fn, confidence) -> a writable scan folder with network outputs."""
    def make(depth_fn=lambda d, v: d, confidence: float = 1.0) -> Path:
        folder = tmp_path / f"scan{len(list(tmp_path.iterdir()))}"
        shutil.copytree(synthetic_layout, folder)
        return write_outputs(folder, depth_fn, confidence)

    return make
