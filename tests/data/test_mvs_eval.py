"""The evaluation-layout readers (dtu_test, tanks, eth3d) on small synthetic layouts: contract, image preparation,
depth ranges, the Tanks long-range warning, errors, and the camera convention."""

import shutil
import warnings

import cv2
import numpy as np
import pytest
import torch
from helpers.warping import warp_source

from mvsmamba.data import MVSDataError, read_cam_file, read_image, read_pfm
from mvsmamba.data.mvs_eval import (
    EVAL_DEFAULTS,
    DTUTestDataset,
    ETH3DDataset,
    TanksDataset,
    prepare_view,
    resized_size,
)
from mvsmamba.synthetic.eval_layouts import LONG_RANGE, write_eval_layout

N_VIEWS = 6
DTU_SIZE, DTU_MAX = (120, 200), (96, 192)      # -> scale 0.8 -> 96x160 -> floored to 64x128
TANKS_SIZE, TANKS_CROP = (128, 192), (64, 192)  # rows 32..96 kept, cy -= 32
ETH_SIZE = (128, 192)                           # kept as it is (image_size=None)


@pytest.fixture(scope="module")
def layouts(tmp_path_factory):
    base = tmp_path_factory.mktemp("eval")
    return {
        "dtu_test": write_eval_layout(base / "dtu", ["scan1"], DTU_SIZE, n_views=N_VIEWS, kind="dtu_test"),
        "tanks": write_eval_layout(base / "tanks", ["intermediate/Family"], TANKS_SIZE, n_views=N_VIEWS,
                                   kind="tanks", camera_set="cams_1"),
        "eth3d": write_eval_layout(base / "eth3d", ["office"], ETH_SIZE, n_views=N_VIEWS, kind="eth3d"),
    }


@pytest.fixture(scope="module")
def datasets(layouts):
    return {
        "dtu_test": DTUTestDataset(layouts["dtu_test"], ["scan1"], n_views=4, max_size=DTU_MAX),
        "tanks": TanksDataset(layouts["tanks"], ["intermediate/Family"], n_views=4, crop_size=TANKS_CROP,
                              camera_set="cams_1"),
        "eth3d": ETH3DDataset(layouts["eth3d"], ["office"], n_views=4, image_size=None),
    }


def test_resize_rule_real_numbers():
    # the authors' scale_mvs_input: DTU's 1200x1600 into their bounds
    assert resized_size(1200, 1600, (864, 1152)) == (832, 1152)    # s = 0.72: 864 -> 832, 1152
    assert resized_size(1200, 1600, (1200, 1600)) == (1152, 1600)  # no scaling, 1200 floored to 1152
    assert resized_size(1200, 1600, (832, 1152)) == (832, 1088)    # s = 832/1200; 1109.3 -> 1088
    assert resized_size(4032, 6048, (1600, 2432)) == (1600, 2368)   # s = 1600/4032; 2400 -> 2368
    assert resized_size(1080, 1920, (4000, 4000)) == (1024, 1920)   # never upscaled, only floored
    K = np.array([[1000.0, 0.0, 960.0], [0.0, 1000.0, 540.0], [0.0, 0.0, 1.0]])
    img, K_crop = prepare_view(np.zeros((1080, 1920, 3), np.float32), K, (1024, 1920), None, "x")
    assert img.shape == (1024, 1920, 3) and K_crop[1, 2] == 540.0 - 28 and K_crop[0, 2] == 960.0


def _sample_check(ds, scan, size):
    H, W = size
    assert len(ds) == N_VIEWS
    s = ds[1]
    assert s["imgs"].shape == (4, 3, H, W) and s["imgs"].dtype == torch.float32
    assert 0 <= s["imgs"].min() and s["imgs"].max() <= 1 and s["imgs"].std() > 0.05
    assert set(s["proj_matrices"]) == {"stage1", "stage2", "stage3", "stage4"}
    assert s["proj_matrices"]["stage1"].shape == (4, 2, 4, 4)
    assert "depth" not in s and "mask" not in s
    assert s["depth_values"].dtype == torch.float32 and s["depth_values"].shape == (2,)
    assert s["scan"] == scan and s["ref_view"] == ds.samples[1][1] and len(s["src_views"]) == 3
    assert s["filename"].format("depth_est") == f"{scan}/depth_est/{s['ref_view']:08d}"
    return s


def test_dtu_test_resize_and_range(layouts, datasets):
    s = _sample_check(datasets["dtu_test"], "scan1", (64, 128))
    cam = read_cam_file(layouts["dtu_test"] / "scan1" / "cams" / f"{s['ref_view']:08d}_cam.txt")
    K = cam.intrinsic.copy()
    K[0] *= 128 / 200
    K[1] *= 64 / 120
    torch.testing.assert_close(s["proj_matrices"]["stage4"][0, 1, :3, :3], torch.tensor(K, dtype=torch.float32))
    torch.testing.assert_close(s["proj_matrices"]["stage1"][0, 1, :2, :3],
                               torch.tensor(K[:2] / 8, dtype=torch.float32))
    torch.testing.assert_close(s["proj_matrices"]["stage4"][0, 0], torch.tensor(cam.extrinsic, dtype=torch.float32))
    # 2-number line "425 2.5": the last of the authors' np.arange(192) hypotheses, MIN + INTERVAL * 191
    torch.testing.assert_close(s["depth_values"], torch.tensor([425.0, 425.0 + 2.5 * 191]))
    scaled = DTUTestDataset(layouts["dtu_test"], ["scan1"], n_views=4, max_size=DTU_MAX, interval_scale=1.06,
                            num_depths=96)
    torch.testing.assert_close(scaled[1]["depth_values"], torch.tensor([425.0, 425.0 + 2.5 * 1.06 * 95]))
    spanned = DTUTestDataset(layouts["dtu_test"], ["scan1"], n_views=4, max_size=DTU_MAX, interval_scale=1.06,
                             depth_end="span")  # as training: 192 intervals
    torch.testing.assert_close(spanned[1]["depth_values"], torch.tensor([425.0, 425.0 + 2.5 * 1.06 * 192]))


def test_defaults_table():
    assert EVAL_DEFAULTS["dtu_test"] == {"n_views": 5, "max_size": (864, 1152), "image_size": None,
                                         "crop_size": None, "depth_end": "arange"}
    assert EVAL_DEFAULTS["tanks"]["crop_size"] == (1024, 1920) and EVAL_DEFAULTS["tanks"]["n_views"] == 21
    assert EVAL_DEFAULTS["eth3d"]["image_size"] == (1600, 2432) and EVAL_DEFAULTS["eth3d"]["n_views"] == 11


def test_tanks_crop_shifts_cy(layouts, datasets):
    s = _sample_check(datasets["tanks"], "intermediate/Family", TANKS_CROP)
    scene = layouts["tanks"] / "intermediate" / "Family"
    ref = s["ref_view"]
    K = read_cam_file(scene / "cams_1" / f"{ref:08d}_cam.txt").intrinsic.copy()
    K[1, 2] -= 32  # (128 - 64) // 2 rows off the top
    torch.testing.assert_close(s["proj_matrices"]["stage4"][0, 1, :3, :3], torch.tensor(K, dtype=torch.float32))
    full = torch.from_numpy(read_image(scene / "images" / f"{ref:08d}.jpg")).permute(2, 0, 1)
    torch.testing.assert_close(s["imgs"][0], full[:, 32:96])
    lo, hi = 425.0, 425.0 + 2.5 * 1.06 * 192  # 4-number line: MAX is the last number
    torch.testing.assert_close(s["depth_values"], torch.tensor([lo, hi]))


def test_tanks_long_range_warning(tmp_path, layouts):
    root = write_eval_layout(tmp_path, ["intermediate/Horse", "advanced/Temple"], (64, 64), n_views=3,
                             kind="tanks", camera_set="cams")
    with pytest.warns(UserWarning, match=r"intermediate/Horse/cams: .*long-range.*cams_1"):
        ds = TanksDataset(root, ["intermediate/Horse"], n_views=2, crop_size=None)
    torch.testing.assert_close(ds[0]["depth_values"], torch.tensor(LONG_RANGE, dtype=torch.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TanksDataset(root, ["Temple"], subset="advanced", n_views=2, crop_size=None)   # advanced: long range is fine
        TanksDataset(layouts["tanks"], ["Family"], subset="intermediate", n_views=2, crop_size=TANKS_CROP,
                     camera_set="cams_1")
        mixed = TanksDataset(root, ["advanced/Temple"], n_views=2, crop_size=None,
                             camera_set={"intermediate": "cams_1", "advanced": "cams"})
    assert mixed.cam_path("advanced/Temple", 0).parent.name == "cams"


def test_eth3d_no_upscale(layouts, datasets):
    s = _sample_check(datasets["eth3d"], "office", ETH_SIZE)
    K = read_cam_file(layouts["eth3d"] / "office" / "cams" / f"{s['ref_view']:08d}_cam.txt").intrinsic
    torch.testing.assert_close(s["proj_matrices"]["stage4"][0, 1, :3, :3], torch.tensor(K, dtype=torch.float32))


def _one_line(excinfo, *parts):
    message = str(excinfo.value)
    assert "\n" not in message
    for part in parts:
        assert part in message, message


def test_errors(tmp_path, layouts):
    src = layouts["dtu_test"]
    with pytest.raises(FileNotFoundError, match="root does not exist"):
        DTUTestDataset(tmp_path / "nowhere", ["scan1"])
    with pytest.raises(FileNotFoundError, match="scan9"):
        DTUTestDataset(src, ["scan9"], max_size=DTU_MAX)
    # default n_views of ETH3D is 11: 10 sources, the layout lists 5
    with pytest.raises(MVSDataError) as e:
        ETH3DDataset(layouts["eth3d"], ["office"])
    _one_line(e, "pair.txt", "line 3", "n_views=11 needs 10")
    # size rule: 120x200 without resizing
    with pytest.raises(MVSDataError) as e:
        DTUTestDataset(src, ["scan1"], n_views=4, max_size=None)
    _one_line(e, "00000000.jpg", "200x120", "multiple of 64")

    root = tmp_path / "copy"
    shutil.copytree(src, root)
    scene = root / "scan1"
    (scene / "images" / "00000002.jpg").unlink()
    with pytest.raises(MVSDataError) as e:
        DTUTestDataset(root, ["scan1"], n_views=4, max_size=DTU_MAX)
    _one_line(e, "pair.txt", "names view 2", "00000002.jpg")
    assert "line " in str(e.value)

    shutil.rmtree(root)
    shutil.copytree(src, root)
    cam = scene / "cams" / "00000003_cam.txt"
    lines = cam.read_text().splitlines()
    lines[2] = "1 0 zero 0"
    cam.write_text("\n".join(lines) + "\n")
    with pytest.raises(MVSDataError) as e:
        DTUTestDataset(root, ["scan1"], n_views=4, max_size=DTU_MAX)
    _one_line(e, "00000003_cam.txt", "line 3")




def _gt_depth(kind, layout, sample):
    """The written full-resolution depth_gt of the reference, prepared as the reader prepares the image."""
    depth = read_pfm(layout / sample["scan"] / "depth_gt" / f"{sample['ref_view']:08d}.pfm")
    if kind == "tanks":
        depth = depth[32:96]
    elif kind == "dtu_test":
        depth = cv2.resize(depth, (128, 64), interpolation=cv2.INTER_NEAREST)
    return torch.from_numpy(np.ascontiguousarray(depth))


@pytest.mark.parametrize("kind", ["dtu_test", "tanks", "eth3d"])
def test_camera_convention_photometricwarp_source(kind, layouts, datasets):
    """Warping the sources into the reference through depth_gt with the sample's stage4 proj_matrices matches the
    reference far better than through a 5 % wrong or a constant depth."""
    for idx in (0, 3):
        s = datasets[kind][idx]
        depth = _gt_depth(kind, layouts[kind], s)
        valid = depth > 0
        imgs, proj = s["imgs"], s["proj_matrices"]["stage4"]
        errors = {"true": [], "x1.05": [], "constant": []}
        trials = {"true": depth, "x1.05": depth * 1.05,
                  "constant": torch.full_like(depth, float(depth[valid].median()))}
        for j in range(1, imgs.shape[0]):
            for name, d in trials.items():
                warped, inside = warp_source(imgs[j], proj[0], proj[j], d)
                sel = valid & inside
                errors[name].append(float((warped - imgs[0]).abs().mean(0)[sel].mean()))
        err = {k: float(np.mean(v)) for k, v in errors.items()}
        assert err["true"] < 0.5 * err["x1.05"], (kind, err)
        assert err["true"] < 0.5 * err["constant"], (kind, err)


@pytest.mark.parametrize("kind", ["dtu_test", "tanks"])
def test_test_sets_without_ground_truth_run_through_hydra_and_the_network(compose_config, tmp_path, kind):
    from mvsmamba.training.fit import build

    scene = "scan1" if kind == "dtu_test" else "intermediate/Family"
    write_eval_layout(tmp_path / kind, [scene], (128, 192), n_views=6, kind=kind,
                      camera_set="cams" if kind == "dtu_test" else "cams_1")
    overrides = [f"data={kind}", f"data.root={tmp_path / kind}", f"data.test_scans=[{scene}]", "data.n_views=3",
                 "data.num_workers=0", "~callbacks.rich_progress_bar", "trainer.enable_progress_bar=false",
                 "trainer.limit_test_batches=2", "aggregation=none"]
    if kind == "dtu_test":
        overrides.append("data.options.max_size=[128,192]")
    else:
        overrides.append("data.options.crop_size=[64,192]")
    datamodule, model, trainer = build(compose_config("eval", overrides))
    trainer.test(model, datamodule=datamodule)
    efficiency = next(c for c in trainer.callbacks if hasattr(c, "results") and "time_per_sample_s" in c.results)
    assert efficiency.results["time_per_sample_s"] > 0


def test_two_number_depth_lines_read_as_interval_or_as_min_max():
    from mvsmamba.data import Camera
    from mvsmamba.data.mvs_eval import depth_range

    E, K = np.eye(4), np.eye(3)
    assert depth_range(Camera(E, K, 425.0, 2.5), 192, 1.06) == pytest.approx((425.0, 425.0 + 2.5 * 1.06 * 192))
    assert depth_range(Camera(E, K, 0.5, 12.0), 192) == (0.5, 12.0)  # a Tanks "min max" line
    assert depth_range(Camera(E, K, 425.0, 2.5, 192, 935.0), 192) == (425.0, 935.0)
