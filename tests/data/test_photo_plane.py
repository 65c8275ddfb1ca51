"""The photographed plane: exact depth, ranges that hold it, the ring's neighbours as sources, batches the network
takes."""
import numpy as np
import pytest

from mvsmamba.synthetic.photo_plane import batch_of, photo_plane, plane_batches, sources_of


@pytest.fixture(scope="module")
def plane():
    return photo_plane("skimage:gravel.png", n_views=6, size=(32, 48), tilt_degrees=30.0, distance=100.0)


def test_every_pixels_depth_puts_it_on_the_plane(plane):
    tilt = np.deg2rad(30.0)
    normal, origin = np.array([0.0, np.sin(tilt), -np.cos(tilt)]), np.array([0.0, 0.0, 100.0])
    h, w = plane["depths"].shape[1:]
    v, u = np.mgrid[0:h, 0:w]
    rays = np.linalg.solve(plane["K"], np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
    for E, depth in zip(plane["extrinsics"], plane["depths"]):
        world = ((rays * depth.ravel()).T - E[:3, 3]) @ E[:3, :3]  # camera -> world
        assert np.abs((world - origin) @ normal).max() < 1e-3  # 1e-5 of the distance: float32 depth
    near, far = plane["ranges"].T
    assert (near < plane["depths"].min((1, 2))).all() and (far > plane["depths"].max((1, 2))).all()
    assert plane["images"].shape == (6, 3, 32, 48) and 0.0 <= plane["images"].min() <= plane["images"].max() <= 1.0


def test_sources_are_the_rings_nearest_cameras(plane):
    assert set(sources_of(plane, 0, 2)) == {1, 5}
    nearest = sources_of(plane, 3, 5)  # neighbours at equal distances come in either order
    assert set(nearest[:2]) == {2, 4} and set(nearest[2:4]) == {1, 5} and nearest[4] == 0


def test_batches_hold_the_inputs_and_the_references_true_depth(plane):
    batch = batch_of(plane, [2, 1, 3])
    assert batch["imgs"].shape == (1, 3, 3, 32, 48)
    assert batch["proj_matrices"]["stage1"].shape == (1, 3, 2, 4, 4)
    assert float(batch["proj_matrices"]["stage1"][0, 0, 1, 0, 0]) == pytest.approx(plane["K"][0, 0] / 8)
    assert np.array_equal(batch["depth"]["stage4"][0].numpy(), plane["depths"][2])
    assert bool((batch["mask"]["stage4"] == 1).all())
    names = [name for name, _ in plane_batches(["skimage:gravel.png"], 3, size=(32, 48), tilts=(20.0, 40.0), ring=4)]
    assert names == ["skimage:gravel.png@20"] * 4 + ["skimage:gravel.png@40"] * 4
