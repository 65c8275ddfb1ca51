"""The real thing: JPEG photos of a rendered scene -> pycolmap SfM inside the test -> the pretrained network ->
fused cloud, compared with the rendered truth after a similarity alignment (SfM's scale is arbitrary)."""
import json

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from helpers.photo_scene import camera_in_truth, similarity, write_photo_scene
from helpers.quiet import QUIET_EVAL
from mvsmamba.data.io import read_cam_file, read_pfm
from mvsmamba.fusion.ply import read_ply
from mvsmamba.photos.folder import EXIF_ORIENTATION
from mvsmamba.training.evaluate import evaluate

pytest.importorskip("pycolmap")



@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The photos, the evaluation's output folder and the index it wrote (the pipeline runs once per module)."""
    from hydra.core.global_hydra import GlobalHydra

    from conftest import _compose

    root = tmp_path_factory.mktemp("photos")
    folder = root / "my photos"
    truth = write_photo_scene(folder, n_views=6, size=(192, 256))
    (folder / "notes.txt").write_text("not a photo")
    (folder / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    noise = np.random.default_rng(0).integers(0, 256, (192, 256, 3), dtype=np.uint8)
    Image.fromarray(noise).save(folder / "stranger.jpg", quality=92)  # nothing in common with the others
    # stored turned by 90 degrees, with the EXIF tag that turns it back, as phones do
    with Image.open(folder / truth.names[4]) as upright:
        turned = upright.transpose(Image.Transpose.ROTATE_90)
    exif = Image.Exif()
    exif[EXIF_ORIENTATION] = 6
    turned.save(folder / truth.names[4], quality=95, exif=exif)
    overrides = ["data=photos", f"data.root={folder}", "ckpt_path=pretrained", "data.options.max_size=256",
                 "eval.n_views=3", "data.options.sfm.num_threads=1", "cpu_threads=1", *QUIET_EVAL]
    evaluate(_compose("eval", overrides, root))
    out = root / "out"
    first = json.loads((out / "index.json").read_text())
    evaluate(_compose("eval", overrides, root))  # a rerun: SfM from the cache, the depth maps reused
    GlobalHydra.instance().clear()
    return truth, out, first, json.loads((out / "index.json").read_text())


def test_every_photo_is_registered_and_named_in_the_index(run):
    truth, out, index, _ = run
    photos = {p["name"]: p for p in index["photos"]}
    assert [p["status"] for p in photos.values()].count("registered") == len(truth.names) == index["registered"]
    assert photos["notes.txt"]["status"] == "not an image" and photos["broken.jpg"]["status"] == "unreadable"
    assert photos["stranger.jpg"]["status"] == "unregistered" and "SfM could not place it" in photos["stranger.jpg"]["reason"]
    assert photos[truth.names[4]]["rotated"] and photos[truth.names[4]]["size"] == [256, 192]  # as the user sees it
    for name in truth.names:
        files = photos[name]["files"]
        assert files["depth"] == f"predictions/my photos/depth_est/{name[:-4]}.pfm"
        assert (out / files["cam"]).is_file() and (out / files["confidence_png"]).is_file()
    assert index["reprojection_error_px"] < 1.0 and index["points"] > 1000
    assert (out / "pictures" / "cloud.png").is_file() and (out / "pictures" / "contact_sheet.png").is_file()


def test_a_rerun_reuses_the_sfm_model_and_the_depth_maps(run):
    _, _, first, again = run
    assert not first["sfm"]["reused"] and again["sfm"]["reused"] and "depth" not in again["seconds"]
    assert again["points"] == first["points"] and again["sfm"]["key"] == first["sfm"]["key"]


def _alignment(truth, index):
    registered = [p for p in index["photos"] if p["status"] == "registered"]
    E = {p["name"]: np.array(p["camera"]["world_to_camera"]) for p in registered}
    sfm_centres = np.stack([-E[n][:3, :3].T @ E[n][:3, 3] for n in truth.names])
    return similarity(sfm_centres, truth.centres), E


def test_depth_maps_cover_the_whole_photo_and_match_the_truth(run):
    truth, out, index, _ = run
    (s, R, t), E = _alignment(truth, index)
    errors = []
    for p in index["photos"]:
        if p["status"] != "registered":
            continue
        depth = read_pfm(out / p["files"]["depth"])
        cam = read_cam_file(out / p["files"]["cam"])
        w, h = p["camera"]["size"]
        # the undistorted photo, at most one pixel smaller than the photo: never cropped to a multiple of 64
        assert depth.shape == (h, w) and w >= 255 and h >= 191
        np.testing.assert_allclose(cam.intrinsic, p["camera"]["K"], atol=1e-4)
        true = truth.depth(cam.intrinsic, camera_in_truth(E[p["name"]], s, R, t), (h, w))
        valid = (true > 0) & (depth > 0)
        assert valid.mean() > 0.95
        errors.append(np.abs(s * depth[valid] - true[valid]) / true[valid])
    rel_mae = float(np.mean(np.concatenate(errors)))
    print(f"depth rel. MAE {rel_mae:.4f}")
    assert rel_mae < 0.12


def test_the_cloud_lies_on_the_surface_and_covers_it(run):
    truth, out, index, _ = run
    (s, R, t), _ = _alignment(truth, index)
    cloud = read_ply(out / "points" / "my photos.ply")
    points = s * cloud.points.astype(np.float64) @ R.T + t
    surface = []
    for E in truth.extrinsics:  # the true surface the photos see, every 2nd pixel
        depth = truth.depth(truth.K, E, truth.size)[::2, ::2]
        v, u = np.nonzero(depth > 0)
        rays = np.linalg.solve(truth.K, np.stack([2 * u, 2 * v, np.ones_like(u)]).astype(float))
        cam = (rays * depth[v, u]).T
        surface.append((cam - E[:3, 3]) @ E[:3, :3])
    surface = np.concatenate(surface)
    scale = 8.0  # the cameras' distance to the boxes
    accuracy = cKDTree(surface).query(points)[0] / scale
    coverage = cKDTree(points).query(surface, distance_upper_bound=0.02 * scale)[0] < np.inf
    print(f"accuracy median {np.median(accuracy):.4f}, 90% {np.quantile(accuracy, 0.9):.4f}, coverage "
          f"{coverage.mean():.3f}, points {len(points)}")
    assert np.median(accuracy) < 0.04 and coverage.mean() > 0.3
