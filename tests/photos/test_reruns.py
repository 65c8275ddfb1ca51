"""A rerun after a failed evaluation continues in the same output folder (issue: the producer record of a run that
wrote no view refused the rerun its own message advised)."""
import json

import numpy as np
import pytest

from mvsmamba.data.io import MVSDataError, write_pfm
from mvsmamba.data.predictions import PRODUCER_FILE, claim_output_dir, record_path, view_paths, write_view_stems


def test_a_producer_record_without_views_is_replaced_and_one_with_views_is_not(tmp_path):
    first, second = {"data": {"eval_n_views": 5}}, {"data": {"eval_n_views": 4}}
    claim_output_dir(tmp_path, first, overwrite=False)  # the failed run: a record, no view
    ident = claim_output_dir(tmp_path, second, overwrite=False)  # the rerun with eval.n_views=4
    assert json.loads((tmp_path / PRODUCER_FILE).read_text())["producer"] == second
    scan = tmp_path / "photos"
    record_path(scan, 0).parent.mkdir(parents=True)
    record_path(scan, 0).write_text(json.dumps({"producer": ident}))
    with pytest.raises(MVSDataError, match=r"another producer \(differs in: data\)"):
        claim_output_dir(tmp_path, first, overwrite=False)


def test_views_named_after_photos_keep_their_names_across_runs(tmp_path):
    write_view_stems(tmp_path, {3: "IMG_10"})
    write_view_stems(tmp_path, {0: "IMG_5"})  # a later batch adds, the earlier names stay
    assert view_paths(tmp_path, 3)["depth"] == tmp_path / "depth_est" / "IMG_10.pfm"
    assert view_paths(tmp_path, 0)["cam"] == tmp_path / "cams" / "IMG_5_cam.txt"
    assert view_paths(tmp_path, 7)["depth"].name == "00000007.pfm"  # not named: the MVSNet layout
    write_pfm(view_paths(tmp_path, 3)["depth"], np.ones((2, 2), np.float32))
    assert record_path(tmp_path, 3).name == "IMG_10.json"


def test_views_of_several_photo_sizes_fuse_together(tmp_path):
    """One camera per photo size: a 48x64 and a 32x48 view of one plane, both with their own K, fuse (padded, not
    stacked as they are, which fails) into points on the plane."""
    from mvsmamba.data.io import Camera, write_cam_file, write_image, write_pair_file
    from mvsmamba.fusion import fuse_scan
    from mvsmamba.fusion.ply import read_ply
    from mvsmamba.fusion.standard import StandardFusion

    sizes, stems = [(48, 64), (32, 48)], ["big", "small"]
    write_view_stems(tmp_path, dict(enumerate(stems)))
    for view, ((h, w), stem) in enumerate(zip(sizes, stems)):
        K = np.array([[w, 0, (w - 1) / 2], [0, w, (h - 1) / 2], [0, 0, 1.0]])
        E = np.eye(4)
        E[0, 3] = -0.05 * view  # a small baseline along x; the plane z = 2 in both
        paths = view_paths(tmp_path, view)
        write_pfm(paths["depth"], np.full((h, w), 2.0, np.float32))
        write_pfm(paths["confidence"], np.ones((h, w), np.float32))
        write_cam_file(paths["cam"], Camera(E, K, 1.0, 0.01, 192, 3.0))
        write_image(paths["image"], np.full((h, w, 3), 0.5, np.float32))
    write_pair_file(tmp_path / "pair.txt", [(0, [(1, 1.0)]), (1, [(0, 1.0)])])
    fusion = StandardFusion(confidence_threshold=0.5, min_sources=1, max_dist=1.0, max_relative_diff=0.01)
    record = fuse_scan(tmp_path, fusion, tmp_path / "cloud.ply")
    points = read_ply(tmp_path / "cloud.ply").points
    assert record["points"] > 0.5 * (48 * 64 + 32 * 48) * 0.5
    np.testing.assert_allclose(points[:, 2], 2.0, atol=1e-4)
