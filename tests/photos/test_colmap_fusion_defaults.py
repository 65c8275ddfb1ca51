"""The default photo fusion on photographs posed by COLMAP: 10 rendered photos of packaged photographs (never a
calibrated stereo pair) at 480x640, SfM by pycolmap, the shipped network at 5 views, `fusion=colmap`. The SfM model
is aligned to the truth by a similarity fitted to its camera centres, refined on SfM's own sparse points (trimmed
point-to-point ICP; never on the fused cloud), so the figures measure depth and fusion, not SfM's gauge.
Slow (about 2 minutes on 2 idle cores): `python -m pytest -m slow tests/photos/test_colmap_fusion_defaults.py`."""
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from helpers.photo_scene import similarity, write_photo_scene
from helpers.quiet import QUIET_EVAL
from mvsmamba.data.colmap import read_model
from mvsmamba.fusion.ply import read_ply
from mvsmamba.training.evaluate import evaluate

pytest.importorskip("pycolmap")
pytestmark = pytest.mark.slow



def surface_points(truth) -> np.ndarray:
    """The true surface the photos see, every 2nd pixel of every photo, in world coordinates (N, 3)."""
    points = []
    for E in truth.extrinsics:
        depth = truth.depth(truth.K, E, truth.size)[::2, ::2]
        v, u = np.nonzero(depth > 0)
        rays = np.linalg.solve(truth.K, np.stack([2 * u, 2 * v, np.ones_like(u)]).astype(float))
        points.append(((rays * depth[v, u]).T - E[:3, 3]) @ E[:3, :3])
    return np.concatenate(points)


def refined_alignment(sfm_centres, true_centres, sparse, surface, rounds: int = 20):
    """(s, R, t) from SfM to the truth: camera centres first, then SfM's sparse points onto the surface."""
    s, R, t = similarity(sfm_centres, true_centres)
    tree = cKDTree(surface)
    for _ in range(rounds):
        distance, nearest = tree.query(s * sparse @ R.T + t)
        keep = distance < np.quantile(distance, 0.8)
        s, R, t = similarity(sparse[keep], surface[nearest[keep]])
    return s, R, t


def test_the_default_photo_fusion_keeps_most_of_the_surface_and_its_points_lie_on_it(tmp_path, composer):
    folder = tmp_path / "photos"
    truth = write_photo_scene(folder, 10, (480, 640))
    overrides = ["data=photos", f"data.root={folder}", "ckpt_path=pretrained", "data.options.max_size=640",
                 "eval.n_views=5", "fusion=colmap", "cpu_threads=2", *QUIET_EVAL]
    evaluate(composer("eval", overrides, tmp_path))
    out = tmp_path / "out"
    index = json.loads((out / "index.json").read_text())
    E = {p["name"]: np.array(p["camera"]["world_to_camera"]) for p in index["photos"] if p["status"] == "registered"}
    sfm_centres = np.stack([-E[n][:3, :3].T @ E[n][:3, 3] for n in truth.names])
    model = read_model(next((folder / ".mvsmamba").glob("sfm_*/scene/sparse")))
    sparse = np.stack([point.xyz for point in model.points.values()])
    surface = surface_points(truth)
    s, R, t = refined_alignment(sfm_centres, truth.centres, sparse, surface)

    cloud = s * read_ply(next((out / "points").glob("*.ply"))).points.astype(np.float64) @ R.T + t
    cameras = cKDTree(truth.centres)
    within = cKDTree(surface).query(cloud)[0] < 0.01 * cameras.query(cloud)[0]
    covered = cKDTree(cloud).query(surface)[0] < 0.01 * cameras.query(surface)[0]
    print(f"coverage {100 * covered.mean():.1f} %, within 1 % {100 * within.mean():.1f} %, points {len(cloud)}")
    # measured with the shipped network: 81.6 % and 99.8 % (docs/confidence.md)
    assert covered.mean() >= 0.80 and within.mean() >= 0.98
