"""End to end on a synthetic scan: fuse (exact / shifted / noisy) depth maps, evaluate with the DTU protocol
against the synthetic DTU evaluation ground truth of the same scene and cameras."""
import numpy as np
import pytest

from mvsmamba.evaluation.dtu import evaluate_scan
from mvsmamba.fusion import DynamicFusion, fuse_scan
from mvsmamba.synthetic.dtu_eval_gt import write_dtu_eval_ground_truth

from .conftest import IMAGE_SIZE, N_VIEWS


@pytest.fixture(scope="module")
def ground_truth(tmp_path_factory):
    # stl points from 2x the image resolution (1.4 mm apart at 600 mm): the ~0.4 mm an exact cloud scores
    return write_dtu_eval_ground_truth(tmp_path_factory.mktemp("mvs_data"), ["scan1"], IMAGE_SIZE, N_VIEWS,
                                       render_scale=2, spacing_mm=0.2)


def score(scan_copy, ground_truth, tmp_path, depth_fn, name):
    # confidence 0.7: above the 0.55 threshold, below 0.75, so the fused depth is the consistent average
    record = fuse_scan(scan_copy(depth_fn, confidence=0.7), DynamicFusion(), tmp_path / f"{name}.ply")
    result = evaluate_scan(tmp_path / f"{name}.ply", ground_truth, "scan1")
    assert result["fusion"]["method"] == "dynamic"
    return record["points"], result


def test_exact_shifted_and_noisy_depths(scan_copy, ground_truth, tmp_path):
    n_exact, exact = score(scan_copy, ground_truth, tmp_path, lambda d, v: d, "exact")
    # on the surface up to the stl sampling; completeness is bounded by the 2.8 mm pixels of 64x96 depth maps
    assert exact["acc"] < 0.5 and exact["comp"] < 2.0
    _, shifted = score(scan_copy, ground_truth, tmp_path, lambda d, v: d + 1.0, "shifted")
    # 1 mm further along rays within ~30 deg of the surface normals: about 0.9 mm off the surface
    assert 0.85 < shifted["acc"] < 1.15 and shifted["acc"] > exact["acc"] + 0.45
    rng = np.random.default_rng(0)
    n_noisy, noisy = score(scan_copy, ground_truth, tmp_path, lambda d, v: d + rng.normal(0, 1.0, d.shape), "noisy")
    # 1 mm noise fails the 0.5 mm checks almost everywhere: few points, much worse completeness
    assert n_noisy < 0.3 * n_exact and noisy["comp"] > exact["comp"] + 1.0 and noisy["acc"] > exact["acc"]
