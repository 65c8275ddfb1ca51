"""The classical-stereo baseline (StereoSGBM): depth of a textured plane at a known depth from a rectified pair
(z = f * b / d), through rectification of a nearly parallel pair, refusal of a pair that is not rectified, and the
metrics restricted to SGBM's coverage."""
import cv2
import numpy as np
import pytest

from mvsmamba.data.io import MVSDataError
from mvsmamba.evaluation.stereo_baseline import coverage_metrics, sgbm_depth, stereo_depth

H, W, FOCAL = 128, 192, 160.0
K = np.array([[FOCAL, 0.0, (W - 1) / 2], [0.0, FOCAL, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _texture(seed=0):
    """(H, W, 3) float texture in [0, 1]: blurred noise at two scales (well matchable)."""
    rng = np.random.default_rng(seed)
    fine = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 1.0)
    coarse = cv2.resize(rng.random((H // 8, W // 8)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    gray = np.clip(0.5 * (fine - fine.min()) / np.ptp(fine) + 0.5 * coarse, 0, 1)
    return np.repeat(gray[..., None], 3, axis=2)


def _pose(R=np.eye(3), centre=(0.0, 0.0, 0.0)):
    E = np.eye(4)
    E[:3, :3] = R
    E[:3, 3] = -R @ np.asarray(centre, float)
    return E


def _plane_view(image, E_src, K_src, depth):
    """The source's image of the fronto-parallel plane z = ``depth`` (reference frame) textured with ``image``:
    the plane's homography K_s (R + t n^T / z) K^-1 (the reference at the origin)."""
    R, t = E_src[:3, :3], E_src[:3, 3]
    homography = K_src @ (R + np.outer(t, [0.0, 0.0, 1.0]) / depth) @ np.linalg.inv(K)
    return cv2.warpPerspective(image.astype(np.float32), homography, (W, H), flags=cv2.INTER_LINEAR)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_sgbm_finds_a_plane_at_its_depth_on_a_rectified_pair(side):
    depth, baseline = 10.0, 1.0  # disparity f * b / z = 16 px
    ref = _texture()
    E_src = _pose(centre=(side * baseline, 0.0, 0.0))
    src = _plane_view(ref, E_src, K, depth)
    est, valid = sgbm_depth(ref, src, K, K, np.eye(4), E_src, (5.0, 40.0))
    inner = np.zeros_like(valid)
    inner[8:-8, 30:-30] = True  # the plane fills the view but the borders lack a match
    assert valid[inner].mean() > 0.9
    assert abs(np.median(est[valid & inner]) / depth - 1) < 0.02  # the plain reference z = f * b / d
    assert np.percentile(np.abs(est[valid & inner] / depth - 1), 90) < 0.05
    # a range whose near end's disparity (320 px) exceeds the image: half the width is searched (the left half of
    # the reference then has no match), the plane still found
    est, valid = sgbm_depth(ref, src, K, K, np.eye(4), E_src, (0.5, 40.0))
    right = inner.copy()
    right[:, :W // 2 + 4] = False
    mirrored = right[:, ::-1] if side < 0 else right
    assert valid[mirrored].mean() > 0.9 and abs(np.median(est[valid & mirrored]) / depth - 1) < 0.02
    _, valid = sgbm_depth(ref, src, K, K, np.eye(4), E_src, (0.1, 0.15))  # even the far end beyond it: nothing
    assert not valid.any()


def test_a_nearly_parallel_pair_is_rectified_and_its_depth_mapped_back_to_the_reference():
    depth = 12.0
    ref = _texture(1)
    angle = np.deg2rad(1.5)
    R = cv2.Rodrigues(np.array([0.3, -1.0, 0.5]) / np.linalg.norm([0.3, -1.0, 0.5]) * angle)[0]
    E_src = _pose(R, (1.2, 0.15, 0.05))
    K_src = K * np.array([[1.01], [1.01], [1.0]])
    est, valid = stereo_depth(ref, _plane_view(ref, E_src, K_src, depth), K, K_src, np.eye(4), E_src, (6.0, 48.0))
    assert valid.mean() > 0.6
    assert abs(np.median(est[valid]) / depth - 1) < 0.02
    assert np.percentile(np.abs(est[valid] / depth - 1), 90) < 0.06


def test_a_pair_that_is_not_rectified_is_refused_in_one_line():
    ref = _texture()
    for E_src, K_src in ((_pose(centre=(1.0, 0.2, 0.0)), K),  # a vertical offset
                         (_pose(cv2.Rodrigues(np.array([0.0, 0.02, 0.0]))[0], (1.0, 0.0, 0.0)), K),  # a rotation
                         (_pose(centre=(1.0, 0.0, 0.0)), K * np.array([[1.02], [1.02], [1.0]]))):  # another K
        with pytest.raises(MVSDataError, match="rectified pair") as error:
            sgbm_depth(ref, ref, K, K_src, np.eye(4), E_src, (5.0, 40.0))
        assert "\n" not in str(error.value)


def test_metrics_at_sgbm_coverage_are_those_of_the_covered_pixels():
    gt = np.full(6, 10.0)
    depth = np.array([10.05, 10.15, 11.0, 9.5, 20.0, 13.0])
    gt_mask = np.array([True, True, True, True, True, False])
    sgbm_valid = np.array([True, True, True, False, True, True])
    # covered and true: pixels 0, 1, 2, 4 with errors 0.5, 1.5, 10, 100 % of the depth
    figures = coverage_metrics(depth, gt, gt_mask & sgbm_valid)
    assert figures["pixels"] == 4
    assert figures["rel_mae"] == pytest.approx(28.0) and figures["mae"] == pytest.approx(2.8)  # 0.05 .15 1 10
    assert figures["median_rel"] == pytest.approx(5.75)
    assert figures["prec_1pct"] == pytest.approx(25.0) and figures["prec_2pct"] == pytest.approx(50.0)
    everywhere = coverage_metrics(depth, gt, gt_mask)  # without the restriction pixel 3 (5 %) counts too
    assert everywhere["pixels"] == 5 and everywhere["rel_mae"] == pytest.approx(23.4)


def test_the_most_confident_pixels_are_chosen_among_the_mask_only():
    from mvsmamba.evaluation.stereo_baseline import most_confident

    confidence = np.array([[0.9, 0.1, 0.8], [0.7, 0.95, 0.2]])
    mask = np.array([[True, True, True], [True, False, True]])
    assert most_confident(confidence, mask, 2).tolist() == [[True, False, True], [False, False, False]]
    assert most_confident(confidence, mask, 0).sum() == 0
    assert most_confident(confidence, mask, 99).tolist() == mask.tolist()  # never outside the mask
    ties = most_confident(np.full((2, 3), 0.5), mask, 2)
    assert ties.tolist() == [[True, True, False], [False, False, False]]  # ties: the earlier pixels

