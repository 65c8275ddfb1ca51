"""The synthetic DTU-like generator: layout, caching, depth range, pairs, determinism."""

import json

import numpy as np
import pytest

from mvsmamba.data import (
    MVSDataError,
    read_cam_file,
    read_image,
    read_mask,
    read_pair_file,
    read_pfm,
)
from mvsmamba.synthetic import (
    DEPTH_RANGE,
    generate_dtu_like,
    make_cameras,
    make_scene,
)
from mvsmamba.synthetic.dtu_like import (
    GENERATOR_VERSION,
    _photographs,
    raw_geometry,
)

SMALL = {"scans": ("scan1", "scan2"), "image_size": (64, 128), "n_views": 8, "lights": 2, "seed": 0}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return generate_dtu_like(tmp_path_factory.mktemp("syn"), **SMALL)


def test_layout(small):
    H, W = SMALL["image_size"]
    raw_h, raw_w = raw_geometry((H, W))[2]
    for scan in SMALL["scans"]:
        for vid in range(SMALL["n_views"]):
            cam = read_cam_file(small / "Cameras" / "train" / f"{vid:08d}_cam.txt")
            assert (cam.depth_min, cam.depth_interval) == (425.0, 2.5)
            assert abs(cam.intrinsic[0, 0] * 4 / W - 2.26) < 0.05  # K for 1/4 of the image size
            for light in range(SMALL["lights"]):
                img = read_image(small / "Rectified" / f"{scan}_train" / f"rect_{vid + 1:03d}_{light}_r5000.png")
                assert img.shape == (H, W, 3)
            assert read_pfm(small / "Depths_raw" / scan / f"depth_map_{vid:04d}.pfm").shape == (raw_h, raw_w)
            assert read_mask(small / "Depths_raw" / scan / f"depth_visual_{vid:04d}.png").shape == (raw_h, raw_w)
    manifest = json.loads((small / "synthetic_dtu.json").read_text())
    assert manifest["version"] == GENERATOR_VERSION and manifest["n_views"] == SMALL["n_views"]
    assert not (small / "synthetic_dtu.partial").exists()


def test_raw_geometry_reproduces_dtu():
    assert raw_geometry((512, 640)) == (44, 80, (1200, 1600))
    my, mx, raw = raw_geometry((128, 192))
    assert raw == (2 * (128 + 2 * my), 2 * (192 + 2 * mx))


def test_depth_inside_dtu_range_and_mask(small):
    for scan in SMALL["scans"]:
        for vid in range(SMALL["n_views"]):
            depth = read_pfm(small / "Depths_raw" / scan / f"depth_map_{vid:04d}.pfm")
            mask = read_mask(small / "Depths_raw" / scan / f"depth_visual_{vid:04d}.png")
            assert mask.mean() > 0.95
            assert DEPTH_RANGE[0] <= depth[mask].min() and depth[mask].max() <= np.float32(DEPTH_RANGE[1])
            assert np.all(depth[~mask] == 0)


def test_pairs(small):
    pairs = read_pair_file(small / "Cameras" / "pair.txt")
    n = SMALL["n_views"]
    assert [ref for ref, _ in pairs] == list(range(n))
    for ref, sources in pairs:
        ids = [s for s, _ in sources]
        scores = [score for _, score in sources]
        assert len(ids) == min(10, n - 1) and ref not in ids and len(set(ids)) == len(ids)
        assert scores == sorted(scores, reverse=True) and scores[0] > 0


def test_cameras_look_at_scene_dtu_like():
    cams = make_cameras(49, (128, 192), seed=0)
    centres = np.stack([c.centre for c in cams])
    assert np.all((np.linalg.norm(centres, axis=1) > 500) & (np.linalg.norm(centres, axis=1) < 600))
    for c in cams:
        axis = c.extrinsic[2, :3]  # optical axis in world
        assert np.degrees(np.arccos(np.clip(axis @ (-c.centre / np.linalg.norm(c.centre)), -1, 1))) < 2
        assert abs(c.K[0, 0] / 192 - 2.26) < 0.02 and abs(c.K[0, 2] - 95.5) < 2 and abs(c.K[1, 2] - 63.5) < 2


def test_scenes_differ_per_scan_and_are_deterministic():
    cam = make_cameras(4, (64, 128), seed=0)[0]
    a1, _ = make_scene("scan1", 0, (64, 128)).render_depth(cam.K, cam.extrinsic, 64, 128)
    a2, _ = make_scene("scan1", 0, (64, 128)).render_depth(cam.K, cam.extrinsic, 64, 128)
    b, _ = make_scene("scan2", 0, (64, 128)).render_depth(cam.K, cam.extrinsic, 64, 128)
    np.testing.assert_array_equal(a1, a2)
    assert np.abs(a1 - b).mean() > 1.0


def test_textures_use_shipped_photographs():
    assert len(_photographs()) >= 1


def test_caching_and_regeneration(tmp_path):
    params = {"scans": ("scan1",), "image_size": (64, 64), "n_views": 4, "lights": 1, "seed": 0}
    root = tmp_path / "cache"
    generate_dtu_like(root, **params)
    image = root / "Rectified" / "scan1_train" / "rect_001_0_r5000.png"
    stamp, pixels = image.stat().st_mtime_ns, read_image(image)
    assert generate_dtu_like(root, **params) == root
    assert image.stat().st_mtime_ns == stamp  # a cache hit: nothing rewritten (no wall-clock bound on shared CI)
    # Other parameters regenerate, and only what the new manifest describes remains.
    generate_dtu_like(root, **{**params, "seed": 1, "lights": 2})
    assert json.loads((root / "synthetic_dtu.json").read_text())["seed"] == 1
    assert np.abs(read_image(image) - pixels).mean() > 0.01
    assert (root / "Rectified" / "scan1_train" / "rect_001_1_r5000.png").exists()
    generate_dtu_like(root, **{**params, "scans": ("scan2",)})
    assert not (root / "Rectified" / "scan1_train").exists()


def test_interrupted_generation_is_redone(tmp_path):
    params = {"scans": ("scan1",), "image_size": (64, 64), "n_views": 3, "lights": 1}
    root = generate_dtu_like(tmp_path / "r", **params)
    (root / "synthetic_dtu.json").unlink()  # as if killed before the manifest was written
    (root / "synthetic_dtu.partial").write_text("{}")
    generate_dtu_like(root, **params)
    assert (root / "synthetic_dtu.json").exists() and not (root / "synthetic_dtu.partial").exists()


def test_refuses_to_overwrite_foreign_data(tmp_path):
    (tmp_path / "real" / "Cameras").mkdir(parents=True)
    with pytest.raises(MVSDataError, match="refusing to overwrite"):
        generate_dtu_like(tmp_path / "real", scans=("scan1",), image_size=(64, 64), n_views=3, lights=1)
    assert (tmp_path / "real" / "Cameras").is_dir()
