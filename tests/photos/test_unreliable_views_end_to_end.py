"""Bad input through the shipped network, as a user's run meets it: a scene whose sources face away (no overlap),
one without texture, and one whose depth range lies behind the scene. The run finishes, `results.json` names every
view of those scenes as unreliable with its cause in one line, their ranking confidence is low, and fusion writes
next to nothing for them, while the same scene with good input keeps its views and its points."""
import json
import shutil

import numpy as np
import pytest

from helpers.quiet import QUIET_EVAL
from mvsmamba.data.io import Camera, read_image, write_cam_file, write_image
from mvsmamba.data.predictions import read_view, view_stems
from mvsmamba.evaluation.view_reliability import PLAUSIBLE_LEVEL
from mvsmamba.fusion.ply import read_ply
from mvsmamba.synthetic.colmap_layout import write_colmap_model
from mvsmamba.training.evaluate import evaluate

TURN_AROUND = np.diag([-1.0, 1.0, -1.0, 1.0])  # a camera turned 180 degrees about its own y axis


def write_scene(folder, info, ranges, extrinsics=None, flat=False):
    """A known-pose scene (images/, cams/) from ``write_colmap_model``'s rendering, with the given depth ranges,
    extrinsics (default: the true ones) and, if ``flat``, every image a uniform grey."""
    (folder / "cams").mkdir(parents=True)
    for vid, (name, cam) in enumerate(zip(info["names"], info["cameras"])):
        image = read_image(info["root"] / "images" / name)
        write_image(folder / "images" / name, np.full_like(image, 0.5) if flat else image)
        lo, hi = ranges[vid]
        E = cam.extrinsic if extrinsics is None else extrinsics[vid]
        write_cam_file(folder / "cams" / f"{name.rsplit('.', 1)[0]}_cam.txt",
                       Camera(E, cam.K, lo, (hi - lo) / 192, 192, hi))


@pytest.fixture(scope="module")
def bad_input_run(tmp_path_factory, composer):
    root = tmp_path_factory.mktemp("bad_input")
    rendering = root / "rendering"
    info = write_colmap_model(rendering, n_views=4, image_size=(128, 192), seed=2)
    info["root"] = rendering
    depths = info["depths"]
    true_ranges = [(0.8 * d[d > 0].min(), 1.2 * d[d > 0].max()) for d in depths]
    scenes = root / "scenes"
    write_scene(scenes / "good", info, true_ranges)
    write_scene(scenes / "flat", info, true_ranges, flat=True)
    # each view's sources are the others, turned to face away: nothing the reference sees is in their images
    write_scene(scenes / "apart", info, true_ranges,
                extrinsics=[TURN_AROUND @ c.extrinsic for c in info["cameras"]])
    write_scene(scenes / "behind", info, [(3 * hi, 6 * hi) for _, hi in true_ranges])
    shutil.rmtree(rendering)
    overrides = ["data=colmap", f"data.root={scenes}", "data.test_scans=[good,flat,apart,behind]",
                 "ckpt_path=pretrained", "eval.n_views=3", "fusion=colmap", "fusion.min_sources=1",
                 "cpu_threads=1", *QUIET_EVAL]
    cfg = composer("eval", overrides, root)
    evaluate(cfg)
    return root / "out", info


def ranking_confidence(out, scene: str) -> np.ndarray:
    """Every written view's ranking confidence, flattened."""
    folder = out / "predictions" / scene
    return np.concatenate([read_view(folder, view, "ranking")[1].ravel() for view in view_stems(folder)])


def test_the_run_finishes_and_names_each_bad_view_with_its_cause(bad_input_run):
    out, info = bad_input_run
    results = json.loads((out / "results.json").read_text())
    unreliable = results["unreliable_views"]
    causes = {"flat": "little texture", "apart": "its sources see only", "behind": "lies at the ends of the depth range"}
    for scene, cause in causes.items():
        named = {name: v["line"] for name, v in unreliable.items() if v["scan"] == scene}
        assert len(named) == len(info["names"]), (scene, sorted(unreliable))
        for line in named.values():
            assert "\n" not in line and line.split(": ")[1] == "unreliable" and cause in line, line
    assert not any(v["scan"] == "good" for v in unreliable.values())


def test_the_confidence_is_low_where_the_input_is_bad_and_fusion_writes_next_to_nothing(bad_input_run):
    out, _ = bad_input_run
    results = json.loads((out / "results.json").read_text())
    threshold = results["fusion_threshold"]["threshold"]
    assert (ranking_confidence(out, "good") > PLAUSIBLE_LEVEL * threshold).mean() > 0.3
    for scene in ("apart", "behind"):  # matching finds nothing: the confidence says so
        plausible = (ranking_confidence(out, scene) > PLAUSIBLE_LEVEL * threshold).mean()
        assert plausible < 0.05, (scene, plausible)
    for scene in ("flat", "apart", "behind"):  # a uniform grey image fools it only below the threshold
        confident = (ranking_confidence(out, scene) > threshold).mean()
        assert confident < 0.01, (scene, confident)
    points = {scene: results["fusion"][scene]["points"] for scene in ("good", "flat", "apart", "behind")}
    assert points["good"] > 2000 and len(read_ply(results["fusion"]["good"]["ply"])) == points["good"]
    for scene in ("flat", "apart", "behind"):
        assert points[scene] < 0.01 * points["good"], points
