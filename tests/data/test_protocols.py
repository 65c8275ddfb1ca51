"""The paper's test protocols as the configs give them: DTU's sizes and depth range as the authors test, the camera
conventions on resize, Tanks' camera and pair files, ETH3D's size and fusion; and files that do not fit are named."""
import shutil

import cv2
import hydra
import numpy as np
import pytest
import torch

from mvsmamba.data import MVSDataError
from mvsmamba.data.colmap import ColmapDataset, known_pose_scene
from mvsmamba.data.dtu import DTUTrainDataset, dtu_paths
from mvsmamba.data.io import (
    Camera,
    read_image,
    read_mask,
    read_pfm,
    write_cam_file,
    write_image,
    write_pair_file,
    write_pfm,
)
from mvsmamba.data.mvs_eval import TanksDataset, prepare_view
from mvsmamba.data.sample import resized_intrinsics
from mvsmamba.synthetic import generate_dtu_like
from mvsmamba.synthetic.colmap_layout import write_colmap_model
from mvsmamba.synthetic.eval_layouts import write_eval_layout

#: a DTU test camera at full resolution (1200x1600), its file's depth line "425 2.5"
DTU_K = np.array([[2892.33, 0.0, 823.2], [0.0, 2883.18, 619.07], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def dtu_full_size(tmp_path_factory):
    """A DTU test scan of two 1200x1600 views (noise images), as the MVSNet evaluation layout holds it."""
    root = tmp_path_factory.mktemp("dtu_test")
    rng = np.random.default_rng(0)
    for vid in range(2):
        write_image(root / "scan1" / "images" / f"{vid:08d}.jpg", rng.random((1200, 1600, 3)))
        E = np.eye(4)
        E[0, 3] = 50.0 * vid
        write_cam_file(root / "scan1" / "cams" / f"{vid:08d}_cam.txt", Camera(E, DTU_K, 425.0, 2.5))
    write_pair_file(root / "scan1" / "pair.txt", [(0, [(1, 1.0)]), (1, [(0, 1.0)])])
    return root


@pytest.mark.parametrize("data, size", [("dtu_test", (832, 1152)), ("dtu_test_highres", (1152, 1600))])
def test_dtu_test_gives_the_papers_sizes_and_the_authors_depth_range(dtu_full_size, compose_config, data, size):
    cfg = compose_config("eval", [f"data={data}", f"data.root={dtu_full_size}", "data.test_scans=[scan1]",
                                  "data.n_views=2", "ckpt_path=null"])
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("test")
    sample = datamodule.datasets["test"][0]
    assert sample["imgs"].shape == (2, 3, *size)
    # K follows the resize as the authors' loader scales it: each row by its axis' ratio
    K = DTU_K.copy()
    K[0] *= size[1] / 1600
    K[1] *= size[0] / 1200
    torch.testing.assert_close(sample["proj_matrices"]["stage4"][0, 1, :3, :3], torch.tensor(K, dtype=torch.float32))
    # the last of np.arange(425, ..., 2.5 * 1.06) over 192 hypotheses, which the authors' network reads as the end
    torch.testing.assert_close(sample["depth_values"], torch.tensor([425.0, 425.0 + 2.5 * 1.06 * 191]))
    # bilinear resampling, OpenCV's default, as the authors' loader
    image = read_image(dtu_full_size / "scan1" / "images" / "00000000.jpg")
    expected = cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    torch.testing.assert_close(sample["imgs"][0], torch.from_numpy(expected).permute(2, 0, 1))


def test_the_two_camera_conventions_differ_by_half_a_pixel_times_one_minus_the_scale():
    authors = resized_intrinsics(DTU_K, (1200, 1600), (832, 1152), "authors")
    exact = resized_intrinsics(DTU_K, (1200, 1600), (832, 1152), "exact")
    np.testing.assert_allclose(authors[:2, :2], exact[:2, :2])
    assert authors[0, 2] - exact[0, 2] == pytest.approx(0.5 * (1 - 1152 / 1600))  # 0.14 px
    assert authors[1, 2] - exact[1, 2] == pytest.approx(0.5 * (1 - 832 / 1200))   # 0.153 px
    # exact: the centre of every output pixel maps to where its footprint's centre was (2x2 box averages)
    image = np.random.default_rng(1).random((8, 8)).astype(np.float32)
    half = cv2.resize(image, (4, 4), interpolation=cv2.INTER_AREA)
    K = np.array([[10.0, 0.0, 3.0], [0.0, 10.0, 2.0], [0.0, 0.0, 1.0]])
    K2 = resized_intrinsics(K, (8, 8), (4, 4), "exact")
    assert (K2[0, 2], K2[1, 2]) == (1.25, 0.75)  # (c + 0.5) / 2 - 0.5
    assert half[0, 0] == pytest.approx(image[:2, :2].mean())
    with pytest.raises(ValueError, match="convention must be one of"):
        resized_intrinsics(K, (8, 8), (4, 4), "colmap")


def test_eth3d_is_eleven_views_at_1600x2432_with_dynamic_fusion_at_confidence_one_half(compose_config):
    cfg = compose_config("eval", ["data=eth3d", "data.root=/x", "ckpt_path=null"])
    assert cfg.data.n_views == 11 and list(cfg.data.options.image_size) == [1600, 2432]
    fusion = hydra.utils.instantiate(cfg.fusion)
    assert fusion.method == "dynamic" and fusion.confidence_threshold == 0.5
    assert (fusion.first_level, fusion.end_level, fusion.dist_base) == (2, 11, 0.25)
    assert fusion.relative_diff and fusion.diff_base == pytest.approx(1 / 1300) and fusion.diff_growth == "linear"
    assert fusion.keep_reference_above is None
    image, K = prepare_view(np.zeros((4032, 6048, 3), np.uint8), DTU_K, None, None, "eth3d", image_size=(1600, 2432))
    assert image.shape == (1600, 2432, 3)
    np.testing.assert_allclose(K[0], DTU_K[0] * 2432 / 6048)
    np.testing.assert_allclose(K[1], DTU_K[1] * 1600 / 4032)


def test_tanks_reads_the_short_range_cameras_of_both_sets_and_new_pair_for_the_network(compose_config, tmp_path):
    cfg = compose_config("eval", ["data=tanks", "data.root=/x", "ckpt_path=null"])
    assert cfg.data.options.camera_set == "cams_1" and cfg.data.options.pair_file == "auto"
    assert cfg.data.n_views == 21 and list(cfg.data.options.crop_size) == [1024, 1920]
    root = write_eval_layout(tmp_path, ["advanced/Temple"], (64, 64), n_views=5, kind="tanks", camera_set="cams_1")
    scene = root / "advanced" / "Temple"
    pairs = [(ref, [(s, 1.0) for s in reversed(range(5)) if s != ref]) for ref in range(5)]
    write_pair_file(scene / "new_pair.txt", pairs)
    options = {k: v for k, v in cfg.data.options.items() if k != "crop_size"}
    dataset = TanksDataset(root, ["advanced/Temple"], n_views=3, crop_size=None, **options)
    assert dataset.cam_path("advanced/Temple", 0).parent.name == "cams_1"
    assert [srcs for _, _, srcs in dataset.samples] == [[s for s, _ in p[:2]] for _, p in pairs]
    assert dataset.scan_pairs("advanced/Temple") != pairs  # fusion checks pair.txt's sources
    plain = TanksDataset(root, ["advanced/Temple"], n_views=3, crop_size=None, camera_set="cams_1",
                         pair_file="pair.txt")
    assert [srcs for _, _, srcs in plain.samples] != [srcs for _, _, srcs in dataset.samples]


@pytest.fixture(scope="module")
def dtu_train(tmp_path_factory):
    return generate_dtu_like(tmp_path_factory.mktemp("dtu"), scans=["scan1"], image_size=(64, 64), n_views=6,
                             lights=1, n_sources=3)


@pytest.mark.parametrize("what", ["depth", "mask"])
def test_a_dtu_depth_map_or_mask_of_another_size_is_an_error_naming_it(dtu_train, tmp_path, what):
    root = tmp_path / "dtu"
    shutil.copytree(dtu_train, root)
    path = dtu_paths(root, "scan1", 2, 0)[what]
    if what == "depth":
        wider = np.pad(read_pfm(path), ((0, 0), (0, 40)))  # a valid file, 40 columns wider
        write_pfm(path, wider)
    else:
        wider = np.pad(read_mask(path, threshold=0).astype(np.uint8) * 255, ((0, 0), (0, 40)))
        write_image(path, wider)
    dataset = DTUTrainDataset(root, ["scan1"], split="val", n_views=3, lights=(0,))
    h, w = dataset.raw_size
    index = next(i for i in range(len(dataset)) if dataset.sample_key(i)[1] == 2)
    kind = "depth map" if what == "depth" else "mask"
    with pytest.raises(MVSDataError, match=rf"{path.name}: {kind} is {w + 40}x{h} \(WxH\), the data set's raw maps "
                                           rf"are {w}x{h}"):
        dataset[index]
    dataset[(index + 1) % len(dataset)]  # the others read as before


def test_known_poses_keep_their_view_ids_and_a_missing_image_is_named(tmp_path):
    info = write_colmap_model(tmp_path / "model", n_views=5, image_size=(64, 64), seed=2)
    scene = tmp_path / "kp"
    (scene / "images").mkdir(parents=True)
    for vid, cam in enumerate(info["cameras"]):  # MVSNet-style names: 00000000.jpg is view 0
        shutil.copy(tmp_path / "model" / "images" / info["names"][vid], scene / "images" / f"{vid:08d}.jpg")
        write_cam_file(scene / "cams" / f"{vid:08d}_cam.txt", Camera(cam.extrinsic, cam.K, 400.0, 3.0, 192, 950.0))
    (scene / "images" / "00000003.jpg").unlink()
    with pytest.raises(MVSDataError, match=r"00000003_cam.txt: its image .*kp/images/00000003\.\* is missing"):
        known_pose_scene(scene)
    (scene / "cams" / "00000003_cam.txt").unlink()  # view 3 left out on purpose: the others keep their ids
    write_pair_file(scene / "pair.txt", [(ref, [(s, 1.0) for s in (0, 1, 2, 4) if s != ref]) for ref in (0, 1, 2, 4)])
    dataset = ColmapDataset(tmp_path, ["kp"], n_views=3)
    assert [dataset.sample_key(i)[1] for i in range(len(dataset))] == [0, 1, 2, 4]
    sample = dataset[3]
    assert sample["ref_view"] == 4 and sample["src_views"].tolist() == [0, 1]
    assert dataset.scan_pairs("kp")[3][0] == 4
    write_pair_file(scene / "pair.txt", [(0, [(3, 1.0), (1, 1.0)])])
    with pytest.raises(MVSDataError, match=r"pair.txt: view 3 has no camera file and image .*the numbers of the "
                                           r"camera files, 0..4"):
        known_pose_scene(scene)
