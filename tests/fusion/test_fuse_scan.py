"""fuse_scan on a synthetic scan folder: output files, sidecar, confidence kinds, points on the surface."""
import hydra
import numpy as np
import pytest
import torch

from mvsmamba.data.io import read_cam_file, read_pfm, write_pfm
from mvsmamba.fusion import (
    DynamicFusion,
    StandardFusion,
    fuse_scan,
    load_view,
    read_ply,
    read_sidecar,
)
from mvsmamba.fusion.dynamic import tanks_dynamic_fusion
from mvsmamba.tools.fuse import build_fusion, fusion_options, main
from mvsmamba.training.point_clouds import resolve_fusion_threshold

from .conftest import N_VIEWS


def surface_distance(points, scan_dir):
    """Distance (N,) along each view's ray between the points and the exact depth maps, min over views where
    the point is seen: 0 for points on the surface."""
    best = np.full(len(points), np.inf)
    for v in range(N_VIEWS):
        cam = read_cam_file(scan_dir / "cams" / f"{v:08d}_cam.txt")
        depth = read_pfm(scan_dir / "depth_gt" / f"{v:08d}.pfm")
        local = points @ cam.extrinsic[:3, :3].T + cam.extrinsic[:3, 3]
        pix = local @ cam.intrinsic.T
        x, y = np.rint(pix[:, 0] / pix[:, 2]).astype(int), np.rint(pix[:, 1] / pix[:, 2]).astype(int)
        inside = (x >= 0) & (x < depth.shape[1]) & (y >= 0) & (y < depth.shape[0])
        at_pixel = (np.abs(pix[:, 0] / pix[:, 2] - x) < 1e-3) & (np.abs(pix[:, 1] / pix[:, 2] - y) < 1e-3)
        ok = inside & at_pixel
        gt = np.where(ok, depth[np.where(ok, y, 0), np.where(ok, x, 0)], 0)
        best = np.where(ok & (gt > 0), np.minimum(best, np.abs(local[:, 2] - gt)), best)
    return best


def test_exact_depths_fuse_onto_the_surface_with_a_sidecar(scan_copy, tmp_path):
    scan = scan_copy()
    record = fuse_scan(scan, DynamicFusion(), tmp_path / "out" / "scan1.ply")
    cloud = read_ply(tmp_path / "out" / "scan1.ply")
    assert record["points"] == len(cloud) > 0.5 * N_VIEWS * 64 * 96
    assert sum(record["points_per_view"].values()) == len(cloud)
    # every point is the back-projection of a pixel centre of its reference view, at the exact depth
    distance = surface_distance(cloud.points, scan)
    assert np.isfinite(distance).mean() > 0.99 and np.nanmax(distance[np.isfinite(distance)]) < 1e-3
    assert cloud.colors.std() > 10  # textured colours, not a constant
    side = read_sidecar(tmp_path / "out" / "scan1.ply")
    assert side["fusion"] == DynamicFusion().settings() and side["points"] == len(cloud)


def test_views_and_confidence_threshold(scan_copy, tmp_path):
    scan = scan_copy(confidence=0.5)
    assert fuse_scan(scan, DynamicFusion(), tmp_path / "none.ply")["points"] == 0  # 0.5 < 0.55
    one = fuse_scan(scan, DynamicFusion(confidence_threshold=0.4), tmp_path / "one.ply", views=[2])
    assert list(one["points_per_view"]) == [2] and one["points"] > 0


def test_inconsistent_view_is_rejected(scan_copy, tmp_path):
    # view 0's depth is 3 % too far: it agrees with no source (but at a few grazing pixels), so it loses its
    # points to the standard filter, while the other views lose only the support of view 0
    scan = scan_copy(lambda d, v: d * 1.03 if v == 0 else d)
    record = fuse_scan(scan, StandardFusion(min_sources=2), tmp_path / "std.ply")
    others = min(record["points_per_view"][v] for v in range(1, N_VIEWS))
    assert others > 3000 and record["points_per_view"][0] < 0.03 * others


def test_stage_product_confidence(scan_copy):
    scan = scan_copy(confidence=0.5)
    final = load_view(scan, 0, "final")
    product = load_view(scan, 0, "stage_product")
    assert torch.allclose(final.confidence, torch.tensor(0.5)) and torch.allclose(product.confidence,
                                                                                   torch.tensor(0.0625))
    # Tanks' per-scene fusion reads the product: Lighthouse keeps pixels above 0.01
    assert fuse_scan(scan, tanks_dynamic_fusion("Lighthouse", diff_base=0.05), scan / "t.ply")["points"] > 0


def test_missing_output_names_the_file(scan_copy, tmp_path):
    scan = scan_copy()
    (scan / "depth_est" / "00000003.pfm").unlink()
    with pytest.raises(FileNotFoundError, match="00000003.pfm"):
        fuse_scan(scan, DynamicFusion(), tmp_path / "x.ply")


def test_a_small_view_cache_gives_the_same_cloud(scan_copy, tmp_path):
    scan = scan_copy(confidence=0.7)
    whole = fuse_scan(scan, DynamicFusion(), tmp_path / "a.ply")
    small = fuse_scan(scan, DynamicFusion(), tmp_path / "b.ply", cached_views=2)
    assert whole["points_per_view"] == small["points_per_view"]
    assert np.array_equal(read_ply(tmp_path / "a.ply").points, read_ply(tmp_path / "b.ply").points)


def test_the_cli_offers_every_fusion_option_and_builds_it_as_eval_does(compose_config):
    options = fusion_options()
    assert "dynamic_dtu" in options and "eth3d" in options and "dynamic_tanks" in options and "standard" in options
    for name in options:
        cfg = compose_config("eval", [f"fusion={name}"])
        resolve_fusion_threshold(cfg, None, None)  # a threshold "checkpoint": no record gives the reference
        node = cfg.fusion
        scene = "Horse" if node.get("scene") == "auto" else None  # eval.py gives each scan's folder name
        expected = hydra.utils.instantiate(node, **({"scene": scene} if scene else {}))
        built = build_fusion(name, scene)
        assert built.settings() == expected.settings(), name
    with pytest.raises(ValueError, match="no per-scene settings"):
        build_fusion("standard", scene="Horse")


def test_cli(scan_copy, tmp_path, capsys):
    scan = scan_copy(confidence=0.7)
    record = main(["--scan-dir", str(scan), "--output", str(tmp_path / "cli.ply"), "--fusion", "tanks",
                   "--scene", "Family", "--device", "cpu"])
    assert record["fusion"]["scene"] == "Family" and "points from 6 views" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--scan-dir", str(scan), "--output", str(tmp_path / "x.ply"), "--fusion", "tanks"])


def test_confidence_at_a_lower_resolution_is_resized(scan_copy):
    scan = scan_copy()
    write_pfm(scan / "confidence" / "00000001.pfm", np.full((16, 24), 0.25, dtype=np.float32))
    view = load_view(scan, 1)
    assert view.confidence.shape == view.depth.shape and torch.allclose(view.confidence, torch.tensor(0.25))
    assert view.image.dtype == torch.uint8 and view.image.shape == (*view.depth.shape, 3)
