"""The DTU training reader on a generated set: contract, robust training, errors, and the camera convention."""

import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from helpers.warping import warp_source
from torch.utils.data import DataLoader

from mvsmamba.data import (
    DTUTrainDataset,
    MVSDataError,
    read_cam_file,
    read_pair_file,
    write_pair_file,
)
from mvsmamba.data.dtu import raw_to_image
from mvsmamba.synthetic import generate_dtu_like, make_scene

SIZE = (128, 192)
SCANS = ["scan1", "scan2"]
SEED = 3
STAGES = {"stage1": 8, "stage2": 4, "stage3": 2, "stage4": 1}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return generate_dtu_like(tmp_path_factory.mktemp("dtu"), scans=SCANS, image_size=SIZE, n_views=16, lights=2,
                             seed=SEED)


@pytest.fixture(scope="module")
def val_set(root):
    return DTUTrainDataset(root, SCANS, split="val", n_views=5, lights=(0, 1))


def test_sample_contract(root, val_set):
    assert len(val_set) == len(SCANS) * 16 * 2
    sample = val_set[5]
    H, W = SIZE
    imgs = sample["imgs"]
    assert imgs.shape == (5, 3, H, W) and imgs.dtype == torch.float32
    assert 0 <= imgs.min() and imgs.max() <= 1 and imgs.std() > 0.05
    torch.testing.assert_close(sample["depth_values"], torch.tensor([425.0, 933.8]))
    full = sample["proj_matrices"]["stage4"]
    for stage, div in STAGES.items():
        proj = sample["proj_matrices"][stage]
        assert proj.shape == (5, 2, 4, 4) and proj.dtype == torch.float32
        torch.testing.assert_close(proj[:, 0], full[:, 0])
        torch.testing.assert_close(proj[:, 1, :2, :3], full[:, 1, :2, :3] / div)
        torch.testing.assert_close(proj[:, 1, 2, :3], torch.tensor([0.0, 0.0, 1.0]).expand(5, 3))
        depth, mask = sample["depth"][stage], sample["mask"][stage]
        assert depth.shape == mask.shape == (H // div, W // div)
        assert depth.dtype == mask.dtype == torch.float32
        assert set(mask.unique().tolist()) <= {0.0, 1.0} and mask.mean() > 0.9
        valid = depth[mask > 0]
        assert valid.min() >= sample["depth_values"][0] and valid.max() <= sample["depth_values"][1]
    # Metadata: the reference is pair.txt's view, the sources its first four in pair order; K is 4x the file's.
    scan, light, ref = sample["scan"], sample["light"], sample["ref_view"]
    pairs = dict(read_pair_file(root / "Cameras" / "pair.txt"))
    assert (scan, light) == ("scan1", 1) and ref == 2
    assert sample["src_views"].dtype == torch.long and sample["src_views"].tolist() == [s for s, _ in pairs[ref][:4]]
    assert sample["filename"] == f"scan1/{{}}/{ref:08d}"
    cam = read_cam_file(root / "Cameras" / "train" / f"{ref:08d}_cam.txt")
    torch.testing.assert_close(full[0, 1, :2, :3].double(), torch.from_numpy(cam.intrinsic[:2] * 4), rtol=1e-6,
                               atol=1e-4)
    torch.testing.assert_close(full[0, 0].double(), torch.from_numpy(cam.extrinsic), rtol=1e-6, atol=1e-4)


def test_default_collate(val_set):
    batch = next(iter(DataLoader(val_set, batch_size=3)))
    assert batch["imgs"].shape == (3, 5, 3, *SIZE)
    assert batch["proj_matrices"]["stage1"].shape == (3, 5, 2, 4, 4)
    assert batch["depth_values"].shape == (3, 2)
    assert batch["depth"]["stage2"].shape == (3, SIZE[0] // 4, SIZE[1] // 4)
    assert batch["src_views"].shape == (3, 4)
    assert batch["scan"] == ["scan1"] * 3 and len(batch["filename"]) == 3
    assert batch["light"].tolist() == [0, 1, 0] and batch["ref_view"].shape == (3,)


def test_robust_training_changes_sources_and_scale(root, val_set):
    def draws(seed, idx=range(0, 64, 7)):
        ds = DTUTrainDataset(root, SCANS, split="train", n_views=5, lights=(0, 1), robust_training=True, seed=seed)
        return ds, [ds[i] for i in idx]

    ds, a = draws(11)
    pairs = dict(read_pair_file(root / "Cameras" / "pair.txt"))
    scales = []
    for i, s in zip(range(0, 64, 7), a):
        plain = val_set[i]
        scale = float(s["depth_values"][0] / 425.0)
        scales.append(scale)
        assert 0.8 <= scale <= 1.25
        torch.testing.assert_close(s["depth_values"], plain["depth_values"] * scale)
        torch.testing.assert_close(s["depth"]["stage4"], plain["depth"]["stage4"] * scale)
        torch.testing.assert_close(s["mask"]["stage4"], plain["mask"]["stage4"])
        torch.testing.assert_close(s["proj_matrices"]["stage4"][0, 0, :3, 3],
                                   plain["proj_matrices"]["stage4"][0, 0, :3, 3] * scale)
        top10 = {v for v, _ in pairs[s["ref_view"]][:10]}
        assert set(s["src_views"].tolist()) <= top10 and len(set(s["src_views"].tolist())) == 4
    assert np.std(scales) > 0.02
    assert any(s["src_views"].tolist() != val_set[i]["src_views"].tolist() for i, s in zip(range(0, 64, 7), a))
    # Same seed: the same draws; another seed or another visit of the same sample: other draws.
    _, b = draws(11)
    _, c = draws(12)
    for x, y in zip(a, b):
        assert x["src_views"].tolist() == y["src_views"].tolist()
        torch.testing.assert_close(x["depth_values"], y["depth_values"])
    assert any(float(x["depth_values"][0]) != float(z["depth_values"][0]) for x, z in zip(a, c))
    assert float(ds[0]["depth_values"][0]) != float(a[0]["depth_values"][0])


def test_robust_and_jitter_only_in_train(root, val_set):
    ds = DTUTrainDataset(root, SCANS, split="val", n_views=5, lights=(0, 1), robust_training=True, color_jitter=True)
    torch.testing.assert_close(ds[3]["imgs"], val_set[3]["imgs"])
    torch.testing.assert_close(ds[3]["depth_values"], val_set[3]["depth_values"])


def test_color_jitter_reproducible(root, val_set):
    def first(seed):
        return DTUTrainDataset(root, SCANS, split="train", n_views=3, lights=(0, 1), color_jitter=True,
                               seed=seed)[4]["imgs"]

    a, b = first(5), first(5)
    plain = val_set[4]["imgs"][:3]
    torch.testing.assert_close(a, b)
    assert a.shape == plain.shape and 0 <= a.min() and a.max() <= 1
    assert (a - plain).abs().mean() > 1e-3


# ------------------------------------------------------------------------------------------- errors


def test_missing_root_and_scan(root, tmp_path):
    with pytest.raises(FileNotFoundError, match="does_not_exist"):
        DTUTrainDataset(tmp_path / "does_not_exist", SCANS)
    with pytest.raises(FileNotFoundError, match="scan77"):
        DTUTrainDataset(root, ["scan1", "scan77"], lights=(0, 1))


def test_n_views_too_small_or_too_large(root):
    with pytest.raises(MVSDataError, match="n_views must be >= 2"):
        DTUTrainDataset(root, SCANS, n_views=1, lights=(0, 1))
    with pytest.raises(MVSDataError, match=r"pair.txt lists 10 source views for ref 0 but n_views=12 needs 11") as err:
        DTUTrainDataset(root, SCANS, n_views=12, lights=(0, 1))
    assert "\n" not in str(err.value)


def test_pair_with_too_few_sources(root, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(root / "Cameras", bad / "Cameras")
    for scan in SCANS:
        (bad / "Rectified" / f"{scan}_train").mkdir(parents=True)
        (bad / "Depths_raw" / scan).mkdir(parents=True)
    pairs = read_pair_file(bad / "Cameras" / "pair.txt")
    pairs[7] = (7, pairs[7][1][:3])
    write_pair_file(bad / "Cameras" / "pair.txt", pairs)
    with pytest.raises(MVSDataError, match="pair.txt lists 3 source views for ref 7 but n_views=5 needs 4"):
        DTUTrainDataset(bad, SCANS, n_views=5)
    (bad / "Cameras" / "pair.txt").write_text("16\n0\n")
    with pytest.raises(MVSDataError, match="pair.txt"):
        DTUTrainDataset(bad, SCANS, n_views=5)


def test_image_size_not_multiple_of_64(tmp_path):
    root = generate_dtu_like(tmp_path / "odd", scans=("scan1",), image_size=(96, 128), n_views=6, lights=1)
    with pytest.raises(MVSDataError, match="rect_001_0_r5000.png: image size 128x96 .* multiple of 64") as err:
        DTUTrainDataset(root, ["scan1"], n_views=3, lights=(0,))
    assert "\n" not in str(err.value)


# ------------------------------------------------------------------------ alignment and conventions


def test_raw_to_image_real_dtu_crop():
    """Real DTU: 1600x1200 raw depth -> nearest 800x600 -> centre crop 640x512 starting at (44, 80)."""
    ys, xs = np.mgrid[0:1200, 0:1600]
    raw = (ys * 10000 + xs).astype(np.float64)
    img = raw_to_image(raw, 512, 640)
    assert img.shape == (512, 640)
    y, x = np.mgrid[0:512, 0:640]
    np.testing.assert_array_equal(img, 2 * (y + 44) * 10000 + 2 * (x + 80))


def test_reader_depth_equals_direct_render_at_image_size(root, val_set):
    """The raw depth, downsampled and cropped by the reader, is the scene rendered with the image camera."""
    for idx in (0, 40):
        sample = val_set[idx]
        cam = read_cam_file(root / "Cameras" / "train" / f"{sample['ref_view']:08d}_cam.txt")
        K = cam.intrinsic.copy()
        K[:2] *= 4
        depth, valid = make_scene(sample["scan"], SEED, SIZE).render_depth(K, cam.extrinsic, *SIZE)
        mask = sample["mask"]["stage4"].numpy() > 0
        assert (mask == valid).mean() > 0.999
        both = mask & valid
        np.testing.assert_allclose(sample["depth"]["stage4"].numpy()[both], depth[both], rtol=1e-6)




def _photometric_errors(sample, stage="stage4"):
    div = STAGES[stage]
    imgs = sample["imgs"]
    if div > 1:
        imgs = F.interpolate(imgs, scale_factor=1 / div, mode="bilinear", align_corners=False, antialias=True)
    proj, depth, mask = sample["proj_matrices"][stage], sample["depth"][stage], sample["mask"][stage] > 0
    errors = {"true": [], "x1.05": [], "constant": []}
    wrong = {"true": depth, "x1.05": depth * 1.05, "constant": torch.full_like(depth, float(depth[mask].median()))}
    for j in range(1, imgs.shape[0]):
        for name, d in wrong.items():
            warped, inside = warp_source(imgs[j], proj[0], proj[j], d)
            sel = mask & inside
            errors[name].append(float((warped - imgs[0]).abs().mean(0)[sel].mean()))
    return {k: float(np.mean(v)) for k, v in errors.items()}


@pytest.mark.parametrize("robust", [False, True])
def test_camera_convention_photometricwarp_source(root, val_set, robust):
    """Warping every source into the reference through the GT depth with the sample's proj_matrices matches the
    reference image far better than through a 5 % wrong or a constant depth (robust: with the random scale)."""
    ds = (DTUTrainDataset(root, SCANS, split="train", n_views=5, lights=(0, 1), robust_training=True, seed=1)
          if robust else val_set)
    for idx in (0, 21, 50):
        err = _photometric_errors(ds[idx])
        assert err["true"] < 0.5 * err["x1.05"], err
        assert err["true"] < 0.5 * err["constant"], err


def test_camera_convention_at_coarse_stage(val_set):
    err = _photometric_errors(val_set[33], stage="stage3")
    assert err["true"] < 0.6 * err["x1.05"] and err["true"] < 0.5 * err["constant"], err
