"""The transfer generator (data=synthetic_transfer): geometry through the BlendedMVS reader, view consistency,
what each setting draws from, determinism and caching, and its data set's one-sample batches."""
import hashlib
import json

import numpy as np
import pytest
import torch
from helpers.warping import warp_source

from mvsmamba.data.blendedmvs import BlendedMVSDataset
from mvsmamba.data.io import MVSDataError, read_cam_file, read_pfm
from mvsmamba.synthetic.transfer import (
    HELDOUT_PHOTOS,
    SETTINGS,
    TRAIN_PHOTOS,
    ShadowMap,
    SyntheticTransfer,
    _depth_span,
    generate_transfer,
    make_transfer_scene,
    photo_files,
    scene_names,
)

SIZES = ((128, 192), (192, 128))
SCENES = scene_names("train", 3) + scene_names("heldout", 1)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """View-consistent images: no highlights, no sensor effects."""
    return generate_transfer(tmp_path_factory.mktemp("plain"), SCENES, SIZES, specular=False, sensor=False, workers=2)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    return generate_transfer(tmp_path_factory.mktemp("full"), SCENES, SIZES, workers=2)


def _standard(values):
    return (values - values.mean()) / values.std().clamp(min=1e-6)


def _warp_errors(sample, gain_free=False):
    """Median over the valid pixels of |warped source - reference| (occluded pixels are outliers that a median
    ignores), per source view, through the true depth, the depth 5 % too far and a constant depth; ``gain_free``:
    of the two images standardised over those pixels (what a matching cost that ignores exposure compares)."""
    proj, depth, mask = sample["proj_matrices"]["stage4"], sample["depth"]["stage4"], sample["mask"]["stage4"] > 0
    depths = {"true": depth, "x1.05": depth * 1.05, "constant": torch.full_like(depth, float(depth[mask].median()))}
    errors = {name: [] for name in depths}
    for j in range(1, sample["imgs"].shape[0]):
        for name, d in depths.items():
            warped, inside = warp_source(sample["imgs"][j], proj[0], proj[j], d)
            selected = mask & inside
            a, b = warped[:, selected], sample["imgs"][0][:, selected]
            if gain_free:
                a, b = _standard(a), _standard(b)
            errors[name].append(float((a - b).abs().mean(0).median()))
    return {name: np.array(v) for name, v in errors.items()}


def test_geometry_reprojects_exactly(plain):
    """A reference pixel's 3D point, seen by a source view, has the source depth map's depth where it is visible."""
    scene = SCENES[0]
    cams = [read_cam_file(plain / scene / "cams" / f"{v:08d}_cam.txt") for v in range(8)]
    depths = [read_pfm(plain / scene / "rendered_depth_maps" / f"{v:08d}.pfm") for v in range(8)]
    H, W = depths[0].shape
    ys, xs = np.mgrid[0:H, 0:W]
    d = depths[0].astype(np.float64)
    valid = d > 0
    K0, E0 = cams[0].intrinsic, cams[0].extrinsic
    X_cam = np.linalg.solve(K0, np.stack([xs[valid], ys[valid], np.ones(valid.sum())])) * d[valid]
    X = np.linalg.solve(E0, np.vstack([X_cam, np.ones(valid.sum())]))
    agree = []
    for cam, depth in zip(cams[1:], depths[1:]):
        Xs = (cam.extrinsic @ X)[:3]
        p = cam.intrinsic @ Xs
        u, v = np.rint(p[0] / p[2]).astype(int), np.rint(p[1] / p[2]).astype(int)
        inside = (Xs[2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        seen = depth[v[inside], u[inside]]
        z = Xs[2][inside]
        # occluded points see something nearer; a visible point matches up to pixel rounding on slanted surfaces
        agree.append(np.mean(np.abs(seen - z) < 0.02 * z))
    assert np.median(agree) > 0.6, agree


def test_warping_through_true_depth_reproduces_the_reference(plain):
    dataset = BlendedMVSDataset(plain, SCENES, split="val", n_views=4, image_size="per_scene")
    wrong_scale = []
    for index in (0, 9, 17, 26):
        errors = _warp_errors(dataset[index])
        assert errors["true"].max() < 0.025, errors  # about 6 of 255 grey levels: JPEG's chroma, pixel rounding
        assert errors["true"].max() < 0.6 * errors["constant"].min(), errors
        wrong_scale.append(errors["x1.05"].mean() / errors["true"].mean())
    # 5 % off in depth is a fraction of a pixel at a stereo-like baseline, pixels at a wide one
    assert np.median(wrong_scale) > 1.5 and min(wrong_scale) > 1.0, wrong_scale


def test_with_highlights_and_sensor_effects_true_depth_still_explains_the_images(full, plain):
    dataset = BlendedMVSDataset(full, SCENES, split="val", n_views=4, image_size="per_scene")
    consistent = BlendedMVSDataset(plain, SCENES, split="val", n_views=4, image_size="per_scene")
    ratios = []
    for index in (0, 9, 17, 26):
        errors, clean = _warp_errors(dataset[index], gain_free=True), _warp_errors(consistent[index], gain_free=True)
        assert errors["true"].mean() < errors["constant"].mean(), errors
        assert errors["true"].mean() > clean["true"].mean()  # the effects are there
        ratios.append(errors["true"].mean() / errors["constant"].mean())
    # a constant depth is nearly right at a stereo-like baseline, far off at a wide one
    assert np.median(ratios) < 0.7, ratios
    # JPEG at the drawn quality, not lossless
    assert (full / SCENES[0] / "blended_images" / "00000000.jpg").stat().st_size < \
        (plain / SCENES[0] / "blended_images" / "00000000.jpg").stat().st_size


def test_reader_normalises_and_scenes_keep_their_own_sizes(full):
    dataset = BlendedMVSDataset(full, SCENES, split="train", n_views=5, robust_training=True, n_candidates=7,
                                depth_scale_range=(0.5, 2.0), image_size="per_scene")
    sizes = {tuple(dataset[8 * k]["imgs"].shape[-2:]) for k in range(len(SCENES))}
    assert sizes <= set(SIZES) and len(sizes) == 2  # both drawn for these scenes
    for scene in SCENES:
        assert dataset.factors[scene] * min(c.depth_min for c in dataset.cameras[scene].values()) == \
            pytest.approx(100.0)
    with pytest.raises(MVSDataError, match="differs from the expected"):
        BlendedMVSDataset(full, SCENES, split="val", n_views=5)


def test_settings_draw_from_disjoint_families():
    train, heldout = SETTINGS["train"], SETTINGS["heldout"]
    assert not set(train.photos) & set(heldout.photos)
    assert not set(train.procedural) - {"flat"} & set(heldout.procedural)
    assert train.layout != heldout.layout
    for low, high in heldout.baselines:  # in the gaps of the training ranges
        assert all(high <= a or low >= b for a, b in train.baselines)
    # never a calibrated stereo image (skimage's motorcycle pair is held out for judging transfer)
    assert not [p for p in TRAIN_PHOTOS + HELDOUT_PHOTOS if any(w in p for w in ("motorcycle", "stereo", "disp"))]
    assert all(path.is_file() for path in photo_files(TRAIN_PHOTOS + HELDOUT_PHOTOS))


def test_cameras_follow_the_setting():
    for name in scene_names("heldout", 6):
        world = make_transfer_scene(name, 0, SIZES, 8)
        centres = np.stack([c.centre for c in world.cameras])
        depth = world.shadow.depth  # exists: the light sees the scene
        assert np.isfinite(depth).mean() > 0.2
        spread = np.linalg.norm(centres[1:] - centres[0], axis=1).max()
        assert spread > 0
    ratios = []
    for name in scene_names("train", 12):
        world = make_transfer_scene(name, 0, SIZES, 8)
        K = world.cameras[0].K
        assert 0.7 * world.image_size[1] <= K[0, 0] <= 2.2 * world.image_size[1]
        ratios.append(len(world.scene.primitives))
    assert min(ratios) >= 8 and max(ratios) > 20  # many objects, their number varies


def test_deterministic_and_keyed_by_parameters(tmp_path, full):
    again = generate_transfer(tmp_path / "again", SCENES[:1], SIZES, workers=1)
    for sub in ("blended_images/00000003.jpg", "rendered_depth_maps/00000003.pfm", "cams/00000003_cam.txt",
                "cams/pair.txt"):
        assert (again / SCENES[0] / sub).read_bytes() == (full / SCENES[0] / sub).read_bytes()
    other_seed = generate_transfer(tmp_path / "seed1", SCENES[:1], SIZES, seed=1, workers=1)
    assert (other_seed / SCENES[0] / "cams/00000000_cam.txt").read_bytes() != \
        (full / SCENES[0] / "cams/00000000_cam.txt").read_bytes()
    generator = SyntheticTransfer(SIZES)
    assert generator.folder(tmp_path, SCENES) != SyntheticTransfer(SIZES, sensor=False).folder(tmp_path, SCENES)
    assert generator.folder(tmp_path, SCENES) != generator.folder(tmp_path, SCENES[:2])
    manifest = json.loads((full / "synthetic_transfer.json").read_text())
    assert manifest["photos"]["train"] == list(TRAIN_PHOTOS) and manifest["scenes"] == SCENES
    with pytest.raises(MVSDataError, match="other parameters"):
        generate_transfer(full, SCENES, SIZES, seed=3)


def test_a_complete_set_serves_any_of_its_scenes_and_nothing_else(tmp_path):
    generator = SyntheticTransfer(SIZES)
    whole = generator(tmp_path, SCENES[:2])
    assert generator.folder(tmp_path, SCENES[1:2]) == generator.folder(tmp_path, SCENES[:2]) == whole
    assert generator(tmp_path, SCENES[1:2]) == whole  # served as it is: its manifest keeps both scenes
    assert json.loads((whole / "synthetic_transfer.json").read_text())["scenes"] == SCENES[:2]
    assert generator.folder(tmp_path, SCENES[1:3]) != whole  # a scene it lacks: a folder of its own
    assert SyntheticTransfer(SIZES, seed=1).folder(tmp_path, SCENES[:1]) != whole  # other parameters
    assert SyntheticTransfer(SIZES, sensor=False).folder(tmp_path, SCENES[:1]) != whole
    # a set of cameras kept clear (whose manifest alone records camera_clearance) never serves a version-1
    # request, nor the other way round, whichever folder the search meets first
    cleared = tmp_path / f"transfer-{generator.n_views}v-seed{generator.seed}-00000000"
    cleared.mkdir()
    manifest = json.loads((whole / "synthetic_transfer.json").read_text())
    (cleared / "synthetic_transfer.json").write_text(json.dumps({**manifest, "camera_clearance": 0.5}))
    assert generator.folder(tmp_path, SCENES[1:2]) == whole
    assert SyntheticTransfer(SIZES, camera_clearance=0.5).folder(tmp_path, SCENES[1:2]) == cleared
    assert SyntheticTransfer(SIZES, camera_clearance=0.25).folder(tmp_path, SCENES[1:2]) not in (whole, cleared)
    (whole / "synthetic_transfer.json").unlink()  # no manifest: not complete, so not reused
    assert generator.folder(tmp_path, SCENES[1:2]) != whole


def test_bad_names_and_sizes_are_errors(tmp_path):
    with pytest.raises(MVSDataError, match="<setting>_<index>"):
        generate_transfer(tmp_path, ["scan1"], SIZES)
    with pytest.raises(ValueError, match="multiple of 64"):
        generate_transfer(tmp_path, SCENES, [(100, 192)])


def test_data_module_refuses_batches_of_mixed_sizes(compose_config):
    from hydra.utils import instantiate

    cfg = compose_config("train", ["data=synthetic_transfer", "data.batch_size=2",
                                   "data.train_scans=${scene_names:train,2}", "data.val_scans=${scene_names:heldout,1}",
                                   "data.test_scans=${scene_names:heldout,1,1}",
                                   "data.generator.image_sizes=[[128,128]]"])
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    with pytest.raises(MVSDataError, match="data.batch_size=1"):
        datamodule.setup("fit")


# ------------------------------------------------------------------ cameras clear of objects (camera_clearance)

#: the sizes of conf/data/synthetic_transfer.yaml, which the shipped checkpoint's data was generated with
RECIPE_SIZES = ((128, 192), (192, 128), (128, 256), (128, 128))
#: SHA-256 over heldout_0027's files (relative path, then bytes, in sorted order) as the generator wrote them before
#: camera_clearance existed (commit 8139649; equal to the files of the shipped network's test data)
HELDOUT_0027_DIGEST = "0f0d9638196c423eb8b1180da85b1dd864e2b744460880b47a70e41a14abecd3"


def _folder_digest(root, scene):
    digest = hashlib.sha256()
    for path in sorted((root / scene).rglob("*")):
        if path.is_file():
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _view_spans(world):
    """(nearest, farthest) depth of each view of ``world`` at its image size."""
    return [_depth_span(world.scene, cam, *world.image_size) for cam in world.cameras]


def test_without_clearance_the_scenes_are_those_of_the_shipped_data(tmp_path):
    root = generate_transfer(tmp_path, ["heldout_0027"], RECIPE_SIZES, workers=1)
    assert _folder_digest(root, "heldout_0027") == HELDOUT_0027_DIGEST
    manifest = json.loads((root / "synthetic_transfer.json").read_text())
    assert "camera_clearance" not in manifest  # version-1 manifests and folder names are unchanged
    assert SyntheticTransfer(SIZES, camera_clearance=0.5).folder(tmp_path, SCENES) != \
        SyntheticTransfer(SIZES).folder(tmp_path, SCENES)


def _check_clearance(names, clearance=0.5, sizes=((64, 96), (96, 64), (64, 128))):
    """Every source view of each scene: nearest surface at least ``clearance`` times the reference's, far/near at
    most the reference's / ``clearance``; returns the rigs seen and the largest far/near of any view."""
    rigs, worst = set(), 0.0
    for name in names:
        world = make_transfer_scene(name, 0, sizes, 8, camera_clearance=clearance)
        (near0, far0), *sources = spans = _view_spans(world)
        rigs.add(world.rig)
        for near, far in sources:
            assert near >= clearance * near0 and far / near <= far0 / near0 / clearance, name
        worst = max(worst, max(far / near for near, far in spans))
    return rigs, worst


def test_clearance_keeps_cameras_clear_of_objects(monkeypatch):
    """Without clearance heldout_0027's stereo rig stands a camera next to a surface (a view spanning about
    3,000x); with it every view's depth range is bounded by the reference's, deterministically."""
    monkeypatch.setattr(ShadowMap, "render", classmethod(lambda cls, *args: None))  # lighting: not needed here
    old = make_transfer_scene("heldout_0027", 0, RECIPE_SIZES, 8)
    assert max(far / near for near, far in _view_spans(old)) > 1000
    new = make_transfer_scene("heldout_0027", 0, RECIPE_SIZES, 8, camera_clearance=0.5)
    assert max(far / near for near, far in _view_spans(new)) < 60
    again = make_transfer_scene("heldout_0027", 0, RECIPE_SIZES, 8, camera_clearance=0.5)
    assert all(np.array_equal(a.extrinsic, b.extrinsic) for a, b in zip(new.cameras, again.cameras))
    # at the recipe's sizes without clearance: heldout_0021 (stereo) has a view at 65x, 0023 (free) 39x; 0012: orbit
    rigs, worst = _check_clearance(["heldout_0021", "heldout_0023", "heldout_0012"])
    assert rigs == {"stereo", "orbit", "free"} and worst < 60
    with pytest.raises(MVSDataError, match="camera_clearance"):
        make_transfer_scene("heldout_0027", 0, RECIPE_SIZES, 8, camera_clearance=1.5)


@pytest.mark.slow
def test_clearance_bounds_every_views_depth_range_over_40_scenes(monkeypatch):
    """The 24 held-out test scenes (all three rigs) and 16 training scenes (about 45 s)."""
    monkeypatch.setattr(ShadowMap, "render", classmethod(lambda cls, *args: None))
    rigs, worst = _check_clearance(scene_names("heldout", 24, 12) + scene_names("train", 16))
    assert rigs == {"stereo", "orbit", "free"} and worst < 60
