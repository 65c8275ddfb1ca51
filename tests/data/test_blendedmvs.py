"""The BlendedMVS reader on a written layout: contract, normalisation, mask, camera convention, errors."""

import shutil

import numpy as np
import pytest
import torch
from helpers.warping import warp_source

from mvsmamba.data.blendedmvs import BlendedMVSDataset
from mvsmamba.data.io import (
    Camera,
    MVSDataError,
    read_cam_file,
    read_pair_file,
    read_pfm,
    write_cam_file,
    write_pfm,
)
from mvsmamba.synthetic.blendedmvs_layout import scene_unit, write_blendedmvs_layout

SIZE = (128, 192)
SCANS = ["5a0271884e62597cdee0d0eb", "5a3ca9cb270f0e3f14d0eddb"]
N_VIEWS = 6
SEED = 2


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_blendedmvs_layout(tmp_path_factory.mktemp("bmvs"), SCANS, SIZE, N_VIEWS, SEED)


@pytest.fixture(scope="module")
def val_set(root):
    return BlendedMVSDataset(root, SCANS, split="val", n_views=4)


def _copy(root, tmp_path, scan=SCANS[0]):
    dst = tmp_path / "copy"
    shutil.copytree(root / scan, dst / scan)
    return dst


def test_layout(root):
    cam = read_cam_file(root / SCANS[0] / "cams" / "00000000_cam.txt")
    assert cam.depth_num == 128 and cam.depth_max > cam.depth_min > 0
    assert len(read_pair_file(root / SCANS[0] / "cams" / "pair.txt")) == N_VIEWS


def test_sample_contract(val_set):
    assert len(val_set) == len(SCANS) * N_VIEWS
    s = val_set[3]
    H, W = SIZE
    assert s["imgs"].shape == (4, 3, H, W) and s["imgs"].dtype == torch.float32
    assert 0 <= s["imgs"].min() and s["imgs"].max() <= 1 and s["imgs"].std() > 0.05
    assert s["depth_values"].shape == (2,)
    for stage, div in {"stage1": 8, "stage2": 4, "stage3": 2, "stage4": 1}.items():
        assert s["proj_matrices"][stage].shape == (4, 2, 4, 4)
        assert s["depth"][stage].shape == (H // div, W // div) == s["mask"][stage].shape
    assert s["src_views"].shape == (3,) and s["filename"].format("depth_est") == f"{s['scan']}/depth_est/{s['ref_view']:08d}"
    assert s["mask"]["stage4"].mean() > 0.9


def test_normalisation_to_100(root, val_set):
    """Independent check: in scene units, depth_min per view comes from the cam files; the scene factor is
    100 / min of them; depths, range and translations all scale by it (K untouched)."""
    for scan in SCANS:
        cams = [read_cam_file(root / scan / "cams" / f"{v:08d}_cam.txt") for v in range(N_VIEWS)]
        factor = 100.0 / min(c.depth_min for c in cams)
        assert not 0.5 < factor * scene_unit(scan, SEED) < 2  # the scene unit is far from the normalised one
        firsts = []
        for idx, (s_scan, ref, _) in enumerate(val_set.samples):
            if s_scan != scan:
                continue
            s = val_set[idx]
            cam = cams[ref]
            np.testing.assert_allclose(s["depth_values"].numpy(), [cam.depth_min * factor, cam.depth_max * factor],
                                       rtol=1e-6)
            firsts.append(float(s["depth_values"][0]))
            raw = read_pfm(root / scan / "rendered_depth_maps" / f"{ref:08d}.pfm")
            np.testing.assert_allclose(s["depth"]["stage4"].numpy(), raw * factor, rtol=1e-6)
            proj = s["proj_matrices"]["stage4"][0].double().numpy()
            np.testing.assert_allclose(proj[0, :3, 3], cam.extrinsic[:3, 3] * factor, rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(proj[0, :3, :3], cam.extrinsic[:3, :3], atol=1e-6)
            np.testing.assert_allclose(proj[1, :3, :3], cam.intrinsic, rtol=1e-6)
            assert s["depth_scale"] == pytest.approx(factor)
        assert min(firsts) == pytest.approx(100.0, rel=1e-6)


def test_mask_rule(root, tmp_path):
    """mask = depth inside the reference's [DEPTH_MIN, DEPTH_MAX]: narrow the range and compare."""
    dst = _copy(root, tmp_path)
    scan = SCANS[0]
    path = dst / scan / "cams" / "00000000_cam.txt"
    cam = read_cam_file(path)
    raw = read_pfm(dst / scan / "rendered_depth_maps" / "00000000.pfm")
    lo, hi = np.percentile(raw[raw > 0], [20, 80])
    write_cam_file(path, Camera(cam.extrinsic, cam.intrinsic, float(lo), (hi - lo) / 127, 128, float(hi)))
    ds = BlendedMVSDataset(dst, [scan], split="val", n_views=3)
    idx = next(i for i, (_, ref, _) in enumerate(ds.samples) if ref == 0)
    mask = ds[idx]["mask"]["stage4"].numpy() > 0
    np.testing.assert_array_equal(mask, (raw >= np.float32(lo)) & (raw <= np.float32(hi)))
    assert 0.4 < mask.mean() < 0.8




@pytest.mark.parametrize("robust", [False, True])
def test_camera_convention_photometricwarp_source(root, val_set, robust):
    ds = (BlendedMVSDataset(root, SCANS, split="train", n_views=4, robust_training=True, n_candidates=5,
                            depth_scale_range=(0.8, 1.25), color_jitter=False, seed=1) if robust else val_set)
    for idx in (0, 7):
        s = ds[idx]
        proj, depth, mask = s["proj_matrices"]["stage4"], s["depth"]["stage4"], s["mask"]["stage4"] > 0
        errors = {"true": [], "x1.05": [], "constant": []}
        wrong = {"true": depth, "x1.05": depth * 1.05, "constant": torch.full_like(depth, float(depth[mask].median()))}
        for j in range(1, s["imgs"].shape[0]):
            for name, d in wrong.items():
                warped, inside = warp_source(s["imgs"][j], proj[0], proj[j], d)
                sel = mask & inside
                errors[name].append(float((warped - s["imgs"][0]).abs().mean(0)[sel].mean()))
        err = {k: float(np.mean(v)) for k, v in errors.items()}
        assert err["true"] < 0.5 * err["x1.05"] and err["true"] < 0.5 * err["constant"], err


def test_robust_training_draws(root):
    ds = BlendedMVSDataset(root, SCANS, split="train", n_views=3, robust_training=True, n_candidates=5,
                           depth_scale_range=(0.8, 1.25), color_jitter=True, seed=4)
    draws = [ds[0] for _ in range(4)]
    assert len({tuple(d["src_views"].tolist()) for d in draws} | {round(d["depth_scale"], 6) for d in draws}) > 2
    pool = ds._ranked[(ds.samples[0][0], ds.samples[0][1])][:5]
    assert all(set(d["src_views"].tolist()) <= set(pool) for d in draws)
    again = BlendedMVSDataset(root, SCANS, split="train", n_views=3, robust_training=True, n_candidates=5,
                              depth_scale_range=(0.8, 1.25), color_jitter=True, seed=4)[0]
    torch.testing.assert_close(again["imgs"], draws[0]["imgs"])


def test_errors(root, tmp_path):
    scan = SCANS[0]
    with pytest.raises(MVSDataError, match="scene 'nope' not found"):
        BlendedMVSDataset(root, ["nope"], split="val")
    with pytest.raises(MVSDataError, match=r"lists 5 source views .* needs 10"):
        BlendedMVSDataset(root, [scan], split="val", n_views=11)

    dst = _copy(root, tmp_path)
    cam_path = dst / scan / "cams" / "00000001_cam.txt"
    lines = cam_path.read_text().splitlines()
    lines[2] = "1 0 zero 0"
    cam_path.write_text("\n".join(lines))
    with pytest.raises(MVSDataError, match=r"00000001_cam.txt: expected a number on line 3") as e:
        BlendedMVSDataset(dst, [scan], split="val", n_views=3)
    assert "\n" not in str(e.value)

    shutil.copy(root / scan / "cams" / "00000001_cam.txt", cam_path)
    cam = read_cam_file(cam_path)
    write_cam_file(cam_path, Camera(cam.extrinsic, cam.intrinsic, cam.depth_min, cam.depth_interval))
    with pytest.raises(MVSDataError, match="4-number depth line"):
        BlendedMVSDataset(dst, [scan], split="val", n_views=3)
    shutil.copy(root / scan / "cams" / "00000001_cam.txt", cam_path)

    depth_path = dst / scan / "rendered_depth_maps" / "00000000.pfm"
    bad = read_pfm(depth_path)
    bad[5, 7] = np.nan
    write_pfm(depth_path, bad)
    ds = BlendedMVSDataset(dst, [scan], split="val", n_views=3)
    idx = next(i for i, (_, ref, _) in enumerate(ds.samples) if ref == 0)
    with pytest.raises(MVSDataError, match=r"00000000.pfm: depth map holds NaN/inf \(first at row 5, column 7\)"):
        ds[idx]

    from mvsmamba.data.io import read_image, write_image
    for img_path in (dst / scan / "blended_images").glob("*.jpg"):
        write_image(img_path, read_image(img_path)[:100])
    with pytest.raises(MVSDataError, match="not a multiple of 64"):
        BlendedMVSDataset(dst, [scan], split="val", n_views=3)


def test_standard_lists():
    from pathlib import Path

    import mvsmamba.data
    from mvsmamba.data.datamodule import read_scan_list

    lists = Path(mvsmamba.data.__file__).parent / "lists" / "blendedmvs"
    train, val = read_scan_list(str(lists / "train.txt")), read_scan_list(str(lists / "val.txt"))
    assert len(train) == 105 and len(val) == 7 and not set(train) & set(val)
    assert all(len(s) == 24 for s in train + val)
