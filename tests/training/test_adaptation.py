"""Adapting to a scene without labels (mvsmamba.training.adaptation): the photometric loss is zero exactly where the
depth makes the warp exact, adaptation lowers it, and it never touches the caller's network."""
import functools

import pytest
import torch

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation import MambaAggregation
from mvsmamba.training.adaptation import adapt, self_supervised_loss, soft_depth

PLANE_DEPTH, FOCAL, BASELINE = 500.0, 80.0, 25.0  # disparity f b / z = 4 px per view


def textured_plane(views=3, size=32, seed=0):
    """A fronto-parallel textured plane at PLANE_DEPTH seen by cameras translated BASELINE along x per view: view v
    is the reference shifted by a whole 4 v pixels, so the warp through the true depth is exact. Returns imgs
    (1, V, 3, H, W), proj_matrices per stage (1, V, 2, 4, 4) and depth_values (1, 2)."""
    shift = round(FOCAL * BASELINE / PLANE_DEPTH)
    texture = torch.rand(3, size, size + shift * (views - 1), generator=torch.Generator().manual_seed(seed))
    imgs = torch.stack([texture[:, :, shift * v: shift * v + size] for v in range(views)])[None]
    proj = {}
    for stage, scale in zip(("stage1", "stage2", "stage3", "stage4"), (1 / 8, 1 / 4, 1 / 2, 1)):
        m = torch.zeros(1, views, 2, 4, 4)
        m[:, :, 0] = torch.eye(4)
        m[0, :, 0, 0, 3] = -BASELINE * torch.arange(views, dtype=torch.float32)
        m[:, :, 1, :3, :3] = torch.tensor([[FOCAL, 0, size / 2], [0, FOCAL, size / 2], [0, 0, 1]])
        m[:, :, 1, :2] *= scale
        m[:, :, 1, 3, 3] = 1
        proj[stage] = m
    return {"imgs": imgs, "proj_matrices": proj, "depth_values": torch.tensor([[300.0, 900.0]])}


def plane_loss(scene, depth):
    loss, parts = self_supervised_loss(scene["imgs"], scene["proj_matrices"]["stage4"],
                                       torch.full((1, 32, 32), depth))
    return float(loss), parts


def test_the_loss_is_zero_for_the_true_depth_and_grows_with_a_wrong_one():
    scene = textured_plane()
    exact, parts = plane_loss(scene, PLANE_DEPTH)
    assert exact < 1e-4
    assert parts["valid"] > 0.5  # pixels that some source sees (the rest project outside every source)
    near, far = plane_loss(scene, 1.1 * PLANE_DEPTH)[0], plane_loss(scene, 1.4 * PLANE_DEPTH)[0]
    assert 0.02 < near < far
    assert plane_loss(scene, 0.8 * PLANE_DEPTH)[0] > 0.02


def test_the_loss_leaves_out_pixels_no_source_sees():
    """A depth that throws every pixel outside the sources is seen nowhere: no photometric error to count."""
    scene = textured_plane()
    _, parts = plane_loss(scene, 1.0)  # disparity 2,000 px
    assert parts["valid"] == 0.0 and parts["photometric"] == 0.0


def test_the_loss_has_a_gradient_in_the_depth_pointing_to_the_true_one():
    scene = textured_plane()
    depth = torch.full((1, 32, 32), 1.05 * PLANE_DEPTH, requires_grad=True)
    loss, _ = self_supervised_loss(scene["imgs"], scene["proj_matrices"]["stage4"], depth)
    loss.backward()
    assert depth.grad.sum() > 0  # lowering the depth lowers the loss


@pytest.fixture(scope="module")
def tiny_network():
    """A small untrained network whose BatchNorm statistics are those of the tiny scene (one pass in training mode,
    cumulative averages), as a trained network's are of its data: with the initial ones (mean 0, variance 1) the
    eval-mode network is unnormalised, and any step, however small, raises the loss."""
    torch.manual_seed(0)
    net = MVSMambaNet(aggregation=functools.partial(MambaAggregation, dm_scales=(0,), sdm_scales=(1,)))
    for module in net.modules():
        if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
            module.momentum = None
    sample = tiny_scene()[0]
    with torch.no_grad():
        net.train()(sample["imgs"], sample["proj_matrices"], sample["depth_values"])
    return net.eval()


def tiny_scene():
    """Two samples of a 64x64 textured plane (the network's smallest input), the second upside down (the cameras
    are translated along x only, so the flipped images are as consistent)."""
    scene = textured_plane(views=3, size=64, seed=1)
    return [scene, {**scene, "imgs": scene["imgs"].flip(-2)}]


def state(net):
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


def test_adaptation_lowers_the_photometric_loss_and_leaves_the_callers_network_alone(tiny_network):
    before = state(tiny_network)
    adapted, report = adapt(tiny_network, tiny_scene()[:1], steps=3, lr=1e-4, log_every=2)
    assert adapted is not tiny_network
    assert report["steps"] == 3 and report["lr"] == 1e-4
    assert report["loss_after"] < report["loss_before"]
    for key, value in tiny_network.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert any(not torch.equal(v, before[k]) for k, v in adapted.state_dict().items())
    # BatchNorm's running statistics are the trained ones: adaptation tunes weights, not the normalisation
    assert all(torch.equal(v, before[k]) for k, v in adapted.state_dict().items() if "running" in k)
    assert not adapted.training


def test_adaptation_is_deterministic_given_the_seed(tiny_network):
    first, _ = adapt(tiny_network, tiny_scene()[:1], steps=1, seed=3)
    second, _ = adapt(tiny_network, tiny_scene()[:1], steps=1, seed=3)
    for key, value in first.state_dict().items():
        assert torch.equal(value, second.state_dict()[key]), key


def test_zero_steps_change_nothing(tiny_network):
    before = state(tiny_network)
    same, report = adapt(tiny_network, tiny_scene(), steps=0)
    assert same is tiny_network and report["steps"] == 0 and "loss_after" not in report
    assert all(torch.equal(v, before[k]) for k, v in tiny_network.state_dict().items())


def test_the_soft_depth_is_the_inverse_depth_mean_of_the_hypotheses():
    hypotheses = torch.tensor([400.0, 500.0, 800.0]).view(1, 3, 1, 1)
    weights = torch.tensor([0.25, 0.5, 0.25]).view(1, 3, 1, 1)
    expected = 1 / (0.25 / 400 + 0.5 / 500 + 0.25 / 800)
    assert float(soft_depth({"hypo_depth": hypotheses, "attn_weight": weights})) == pytest.approx(expected)


def test_eval_adapt_tunes_the_modules_network_in_memory_from_images_and_cameras_only(tiny_network):
    """What evaluate() runs for eval.adapt.steps > 0: the batches' depth labels (NaN here) are never read."""
    import copy
    from types import SimpleNamespace

    from mvsmamba.training.adaptation import adapt_for_evaluation

    labelled = [{**sample, "depth": {"stage4": torch.full((1, 64, 64), float("nan"))}} for sample in tiny_scene()]
    datamodule = SimpleNamespace(setup=lambda stage: None, test_dataloader=lambda: labelled)
    model = SimpleNamespace(net=copy.deepcopy(tiny_network))
    before = state(model.net)
    report = adapt_for_evaluation(model, datamodule, {"steps": 1, "lr": 1e-3})
    assert report["steps"] == 1 and report["samples"] == 2
    assert torch.isfinite(torch.tensor([report["loss_before"], report["loss_after"]])).all()
    assert any(not torch.equal(v, before[k]) for k, v in model.net.state_dict().items())
