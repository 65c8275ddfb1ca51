"""COLMAP model parsers, the model -> MVS converter, view selection, the known-pose path and the user checks."""

import shutil

import cv2
import numpy as np
import pytest
import torch

from mvsmamba.data.colmap import (
    ColmapCamera,
    ColmapDataset,
    ColmapImage,
    colmap_scene,
    known_pose_scene,
    output_size,
    photo_stem,
    qvec_to_rotmat,
    read_model,
    rotmat_to_qvec,
    track_view_scores,
    write_model,
)
from mvsmamba.data.io import (
    Camera,
    MVSDataError,
    read_image,
    write_cam_file,
    write_image,
)
from mvsmamba.synthetic.colmap_layout import write_colmap_model

SIZE = (128, 192)
N_VIEWS = 6


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("colmap")
    return root, write_colmap_model(root, N_VIEWS, SIZE, seed=1)


def _same_model(a, b):
    assert a.cameras.keys() == b.cameras.keys() and a.images.keys() == b.images.keys()
    for k, c in a.cameras.items():
        d = b.cameras[k]
        assert (c.model, c.width, c.height) == (d.model, d.width, d.height)
        np.testing.assert_array_equal(c.params, d.params)
    for k, im in a.images.items():
        jm = b.images[k]
        assert (im.name, im.camera_id) == (jm.name, jm.camera_id)
        for x, y in ((im.qvec, jm.qvec), (im.tvec, jm.tvec), (im.xys, jm.xys), (im.point3D_ids, jm.point3D_ids)):
            np.testing.assert_array_equal(x, y)
    assert a.points.keys() == b.points.keys()
    for k, p in a.points.items():
        q = b.points[k]
        np.testing.assert_array_equal(p.xyz, q.xyz)
        np.testing.assert_array_equal(p.rgb, q.rgb)
        np.testing.assert_array_equal(p.image_ids, q.image_ids)
        np.testing.assert_array_equal(p.point2D_idxs, q.point2D_idxs)
        assert p.error == q.error


@pytest.mark.parametrize("binary", [False, True])
def test_round_trip(written, tmp_path, binary):
    _, info = written
    model = info["model"]
    model.images[1].name = "with space.jpg"  # names may hold spaces in both formats
    write_model(tmp_path, model, binary=binary)
    assert (tmp_path / ("cameras.bin" if binary else "cameras.txt")).is_file()
    _same_model(model, read_model(tmp_path))
    model.images[1].name = "view_000.jpg"


def test_quaternions():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(rotmat_to_qvec(qvec_to_rotmat(q)), q, atol=1e-12)
    # COLMAP's convention: q = (cos(a/2), sin(a/2) axis), R rotates by +a about the axis
    a = 0.3
    R = qvec_to_rotmat([np.cos(a / 2), 0, 0, np.sin(a / 2)])
    np.testing.assert_allclose(R[:2, :2], [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]], atol=1e-12)


@pytest.mark.parametrize("binary", [False, True])
def test_converter_matches_generator(tmp_path, binary):
    info = write_colmap_model(tmp_path, 4, SIZE, seed=2, binary=binary, points_per_view=80)
    sc = colmap_scene(tmp_path)
    assert sc.names == info["names"] and sc.size == SIZE
    for k, cam in enumerate(info["cameras"]):
        np.testing.assert_allclose(sc.K[k], cam.K, atol=1e-9)
        np.testing.assert_allclose(sc.extrinsics[k], cam.extrinsic, atol=1e-9)
    # depth range computed here from the points' coordinates and the generator's own camera
    model = info["model"]
    for k, cam in enumerate(info["cameras"]):
        X = np.array([p.xyz for p in model.points.values() if k + 1 in p.image_ids.tolist()])
        z = np.sort(X @ cam.extrinsic[2, :3] + cam.extrinsic[2, 3])
        expect = [z[int(len(z) * 0.01)] * 0.75, z[int(len(z) * 0.99)] * 1.25]
        np.testing.assert_allclose(sc.depth_ranges[k], expect, rtol=1e-9)
        # the generator's true depths lie inside
        d = info["depths"][k]
        assert expect[0] < d[d > 0].min() and d.max() < expect[1]


def test_resize_keeps_the_whole_photo_and_pads_to_the_network_size(tmp_path):
    # 256x192 at max_size=200 is 200x150: padded to 256x192, never floored to 192x128 (a quarter of it cropped)
    info = write_colmap_model(tmp_path, 3, (192, 256), seed=3, points_per_view=60)
    sc = colmap_scene(tmp_path, max_size=200)
    assert output_size(192, 256, 200) == sc.view_sizes[0] == (150, 200) and sc.size == (192, 256)
    sy, sx = 150 / 192, 200 / 256
    for k, cam in enumerate(info["cameras"]):
        K = cam.K
        expect = np.array([[K[0, 0] * sx, 0, (K[0, 2] + 0.5) * sx - 0.5],
                           [0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5], [0, 0, 1]])
        np.testing.assert_allclose(sc.K[k], expect, atol=1e-9)
    s = ColmapDataset(tmp_path, ["."], n_views=3, max_size=200)[0]
    assert s["imgs"].shape == (3, 3, 192, 256) and s["image_size"].tolist() == [150, 200]
    # the photo, resized, at the top-left; black padding at the right and bottom (so K is the photo's)
    photo = cv2.resize(read_image(tmp_path / "images" / info["names"][s["ref_view"]]), (200, 150),
                       interpolation=cv2.INTER_AREA)
    torch.testing.assert_close(s["imgs"][0, :, :150, :200], torch.from_numpy(photo).permute(2, 0, 1))
    assert s["imgs"][:, :, 150:].abs().max() == 0 and s["imgs"][:, :, :, 200:].abs().max() == 0
    torch.testing.assert_close(s["proj_matrices"]["stage4"][0, 1, :3, :3], torch.tensor(sc.K[0], dtype=torch.float32))
    assert s["depth_unit"] == "scene units" and output_size(479, 639, 640) == (479, 639)


def test_scale_turns_scene_units_into_the_users(written):
    root, _ = written
    plain, scaled = (ColmapDataset(root, ["."], n_views=3, **kw) for kw in ({}, {"scale": 2.5, "unit": "m"}))
    a, b = plain[0], scaled[0]
    torch.testing.assert_close(b["depth_values"], a["depth_values"] * 2.5)
    torch.testing.assert_close(b["proj_matrices"]["stage4"][:, 0, :3, 3], a["proj_matrices"]["stage4"][:, 0, :3, 3] * 2.5)
    assert b["depth_unit"] == "m"
    with pytest.raises(MVSDataError, match="scale must be a positive number"):
        ColmapDataset(root, ["."], n_views=3, scale=-1.0)


def test_photos_of_several_sizes_share_a_scene(written, tmp_path):
    dst = _copy(written[0], tmp_path)
    model = read_model(dst / "sparse")
    c = model.cameras[2]  # view_001 at half size, its own camera
    model.cameras[2] = ColmapCamera(c.id, "PINHOLE", 96, 64, c.params * 0.5)
    write_model(dst / "sparse", model)
    path = dst / "images" / "view_001.jpg"
    write_image(path, cv2.resize(read_image(path), (96, 64), interpolation=cv2.INTER_AREA))
    sc = colmap_scene(dst)
    assert sc.size == SIZE and sc.view_sizes[1] == (64, 96) and sc.view_sizes[0] == SIZE
    sample = ColmapDataset(dst, ["."], n_views=3)[1]
    assert sample["imgs"].shape[2:] == SIZE and sample["image_size"].tolist() == [64, 96]


def test_two_photos_with_one_stem_are_refused(written, tmp_path):
    dst = _copy(written[0], tmp_path)
    model = read_model(dst / "sparse")
    im = model.images[2]
    shutil.copy(dst / "images" / im.name, dst / "images" / "view_000.png")
    model.images[2] = ColmapImage(im.id, im.qvec, im.tvec, im.camera_id, "view_000.png", im.xys, im.point3D_ids)
    write_model(dst / "sparse", model)
    with pytest.raises(MVSDataError, match="'view_000.jpg' and 'view_000.png' would both be named 'view_000'"):
        colmap_scene(dst)
    assert photo_stem("IMG_5.JPG") == "IMG_5" and photo_stem("day1/IMG_5.jpg") == "day1_IMG_5"


def test_view_selection_prefers_close_overlap():
    xyz = np.random.default_rng(0).normal(scale=5.0, size=(50, 3))
    ref = np.array([0.0, 0.0, -100.0])
    close = np.array([100 * np.sin(np.radians(6)), 0.0, -100 * np.cos(np.radians(6))])
    opposite = np.array([0.0, 0.0, 100.0])
    far_angle = np.array([100.0, 0.0, 0.0])
    tracks = [np.array([0, 1, 2, 3])] * len(xyz)
    scores = track_view_scores(np.stack([ref, close, opposite, far_angle]), xyz, tracks)
    assert scores[0, 1] > 10 * max(scores[0, 2], scores[0, 3]) and scores[0, 1] > 20
    np.testing.assert_allclose(scores, scores.T)
    # a view sharing no points scores 0
    assert track_view_scores(np.stack([ref, close]), xyz, [np.array([0])] * len(xyz))[0, 1] == 0


def test_dataset_and_sparse_0(written, tmp_path):
    root, info = written
    dst = tmp_path / "scene"
    shutil.copytree(root / "images", dst / "images")
    shutil.copytree(root / "sparse", dst / "sparse" / "0")
    ds = ColmapDataset(tmp_path, ["scene"], n_views=4)
    assert len(ds) == N_VIEWS
    s = ds[2]
    assert s["imgs"].shape == (4, 3, *SIZE) and s["depth_values"].shape == (2,)
    assert s["proj_matrices"]["stage1"].shape == (4, 2, 4, 4) and "depth" not in s
    assert s["image_name"] == info["names"][s["ref_view"]]


def _copy(root, tmp_path):
    dst = tmp_path / "c"
    shutil.copytree(root / "images", dst / "images")
    shutil.copytree(root / "sparse", dst / "sparse")
    return dst


def test_distorted_camera_error(written, tmp_path):
    dst = _copy(written[0], tmp_path)
    model = read_model(dst / "sparse")
    c = model.cameras[2]
    model.cameras[2] = ColmapCamera(c.id, "SIMPLE_RADIAL", c.width, c.height, np.array([c.params[0], *c.params[2:], 0.05]))
    write_model(dst / "sparse", model)
    with pytest.raises(MVSDataError, match="image_undistorter") as e:
        colmap_scene(dst)
    assert "\n" not in str(e.value)
    # zero distortion is accepted as pinhole
    model.cameras[2] = ColmapCamera(c.id, "OPENCV", c.width, c.height, np.array([*c.params, 0, 0, 0, 0]))
    write_model(dst / "sparse", model)
    colmap_scene(dst)


def test_wrong_image_size_error(written, tmp_path):
    dst = _copy(written[0], tmp_path)
    path = dst / "images" / "view_001.jpg"
    write_image(path, read_image(path)[::2, ::2])
    with pytest.raises(MVSDataError, match=r"view_001.jpg: file is 96x64 but its camera 2 is 192x128") as e:
        colmap_scene(dst)
    assert "\n" not in str(e.value)


def test_missing_image_error(written, tmp_path):
    dst = _copy(written[0], tmp_path)
    (dst / "images" / "view_003.jpg").rename(dst / "images" / "renamed.jpg")
    with pytest.raises(MVSDataError, match=r"names 'view_003.jpg' but .* does not exist \(1 of 6") as e:
        colmap_scene(dst)
    assert "\n" not in str(e.value)


def test_known_pose_path(written, tmp_path):
    root, info = written
    dst = tmp_path / "kp"
    shutil.copytree(root / "images", dst / "images")
    for name, cam in zip(info["names"], info["cameras"]):
        write_cam_file(dst / "cams" / f"{name[:-4]}_cam.txt", Camera(cam.extrinsic, cam.K, 400.0, 3.0, 192, 950.0))
    sc = known_pose_scene(dst)
    np.testing.assert_allclose(sc.K[0], info["cameras"][0].K, atol=1e-9)
    np.testing.assert_allclose(sc.depth_ranges, [[400.0, 950.0]] * N_VIEWS)
    centres = np.stack([c.centre for c in info["cameras"]])
    for ref, srcs in sc.pairs:
        assert ref not in [s for s, _ in srcs] and srcs[0][1] > 0
        # the best source is among the 3 nearest camera centres
        dist = np.linalg.norm(centres - centres[ref], axis=1)
        assert srcs[0][0] in np.argsort(dist)[1:4]
    s = ColmapDataset(tmp_path, ["kp"], n_views=3)[0]
    assert s["imgs"].shape == (3, 3, *SIZE)
    torch.testing.assert_close(s["depth_values"], torch.tensor([400.0, 950.0]))

    cam = info["cameras"][1]
    write_cam_file(dst / "cams" / "view_001_cam.txt", Camera(cam.extrinsic, cam.K, 500.0, 3.0, 192, 400.0))
    with pytest.raises(MVSDataError, match=r"view_001_cam.txt: depth range \[500.0, 400.0\] must satisfy"):
        known_pose_scene(dst)
    K = cam.K.copy()
    K[:2] *= 4  # K for a 4x larger image
    write_cam_file(dst / "cams" / "view_001_cam.txt", Camera(cam.extrinsic, K, 400.0, 3.0, 192, 950.0))
    with pytest.raises(MVSDataError, match=r"principal point .* outside the 192x128 image"):
        known_pose_scene(dst)


def test_too_few_views_error_names_the_fix(written):
    root, _ = written
    with pytest.raises(MVSDataError, match=rf"{N_VIEWS} views, fewer than n_views=8; pass eval.n_views={N_VIEWS}") as e:
        ColmapDataset(root.parent, [root.name], n_views=8)
    assert "\n" not in str(e.value)
    assert len(ColmapDataset(root.parent, [root.name], n_views=N_VIEWS)) == N_VIEWS
