"""High-resolution DTU training (data=dtu_raw): Rectified_raw images and raw depths centre-cropped to twice the
standard image, K doubled; written by the generator, read back consistently."""
import numpy as np
import pytest
import torch
from helpers.warping import warp_source

from mvsmamba.data import DTUTrainDataset, MVSDataError, read_image
from mvsmamba.synthetic import generate_dtu_like
from mvsmamba.data.dtu import centre_crop, dtu_paths
from mvsmamba.synthetic.dtu_like import raw_geometry

SIZE = (64, 64)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return generate_dtu_like(tmp_path_factory.mktemp("raw") / "dtu", scans=["scan1"], image_size=SIZE, n_views=8,
                                lights=1, raw_images=True)


def test_raw_samples_are_the_standard_region_at_twice_the_resolution(root):
    standard = DTUTrainDataset(root, ["scan1"], n_views=3, lights=(0,))
    raw = DTUTrainDataset(root, ["scan1"], n_views=3, lights=(0,), raw=True, raw_crop=(128, 128))
    s, r = standard[0], raw[0]
    assert r["imgs"].shape == (3, 3, 128, 128) and r["depth"]["stage4"].shape == (128, 128)
    # K doubles at every stage; extrinsics and the depth range do not change
    for stage in ("stage1", "stage4"):
        torch.testing.assert_close(r["proj_matrices"][stage][:, 1, :2], 2 * s["proj_matrices"][stage][:, 1, :2])
        torch.testing.assert_close(r["proj_matrices"][stage][:, 0], s["proj_matrices"][stage][:, 0])
    torch.testing.assert_close(r["depth_values"], s["depth_values"])
    # the standard depth is the raw crop's even pixels (the reader halves raw depth by nearest sampling)
    torch.testing.assert_close(r["depth"]["stage4"][::2, ::2], s["depth"]["stage4"])
    # its image, downsampled by two, is close to the standard image (same scene, twice the sampling)
    half = torch.nn.functional.avg_pool2d(r["imgs"][0:1], 2)[0]
    assert (half - s["imgs"][0]).abs().mean() < 0.08


def test_raw_cameras_warp_sources_onto_the_reference(root):
    sample = DTUTrainDataset(root, ["scan1"], n_views=3, lights=(0,), raw=True, raw_crop=(128, 128))[3]
    proj, imgs, depth = sample["proj_matrices"]["stage4"], sample["imgs"], sample["depth"]["stage4"]
    valid = sample["mask"]["stage4"] > 0

    def error(d):
        total = []
        for v in (1, 2):
            warped, inside = warp_source(imgs[v], proj[0], proj[v], d)
            keep = inside & valid
            total.append((warped - imgs[0]).abs().mean(0)[keep].mean())
        return float(torch.stack(total).mean())

    assert error(depth) < 0.5 * error(depth * 1.05)


def test_raw_crop_larger_than_the_raw_image_is_an_error(root):
    with pytest.raises(MVSDataError, match="smaller than the crop"):
        DTUTrainDataset(root, ["scan1"], n_views=3, lights=(0,), raw=True, raw_crop=(1024, 1280))
    path = dtu_paths(root, "scan1", 0, 0)["raw_image"]
    my, mx, raw_size = raw_geometry(SIZE)
    assert read_image(path).shape[:2] == raw_size == (2 * (SIZE[0] + 2 * my), 2 * (SIZE[1] + 2 * mx))
    assert centre_crop(np.zeros((6, 8)), 2, 4).shape == (2, 4)
