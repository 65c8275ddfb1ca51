"""PCA feature pictures (one basis for all views) and the probability volume at a pixel."""
import hydra
import numpy as np
import pytest
import torch

from mvsmamba.visualization import (
    aggregated_features,
    feature_pca_figure,
    fit_pca,
    pca_rgb,
    pixel_probabilities,
    probability_volume_figure,
)


def features_varying_along_columns(views=2, channels=16, h=12, w=20, seed=0):
    rng = np.random.default_rng(seed)
    x = np.tile(np.linspace(-1.0, 1.0, w), (h, 1))
    loading = rng.uniform(0.5, 1.5, channels)
    features = loading[None, :, None, None] * x[None, None] + 0.05 * rng.standard_normal((views, channels, h, w))
    return features, x


def test_first_component_follows_the_axis_the_features_vary_along():
    features, x = features_varying_along_columns()
    basis = fit_pca(features)
    first = basis.project(features)[..., 0]
    assert abs(np.corrcoef(first.ravel(), np.broadcast_to(x, first.shape).ravel())[0, 1]) > 0.99
    red = pca_rgb(features)[..., 0].astype(float)
    assert np.corrcoef(red.ravel(), np.broadcast_to(x, red.shape).ravel())[0, 1] > 0.95  # sign fixed: positive
    assert np.allclose(basis.components @ basis.components.T, np.eye(3), atol=1e-8)


def test_shared_basis_gives_the_same_colour_to_the_same_feature_in_every_view():
    features, _ = features_varying_along_columns(views=1)
    source = features[:, :, :, ::-1] * 1.0  # the same features, mirrored: a source seeing the scene from elsewhere
    stacked = np.concatenate([features, source])
    colours = pca_rgb(stacked)
    assert colours.shape == (2, 12, 20, 3) and colours.dtype == np.uint8
    assert (colours[1] == colours[0][:, ::-1]).all()
    basis = fit_pca(stacked)
    assert (pca_rgb(stacked[1:], basis) == colours[1:]).all()  # projecting one view in the shared basis


@pytest.mark.parametrize("aggregation,where", [("dm_sdm", "dm s=0"), ("none", "fpn")])
def test_features_after_the_dm_module_come_from_a_hook(compose_config, aggregation, where):
    net = hydra.utils.instantiate(compose_config("train", [f"aggregation={aggregation}"]).model).net.eval()
    torch.manual_seed(0)
    imgs = torch.rand(1, 3, 3, 64, 64)
    features, source = aggregated_features(net, imgs)
    assert source == where and features.shape == (1, 3, 64, 8, 8)
    assert not any(m._forward_hooks for m in net.modules())  # hooks removed
    figure = feature_pca_figure(features[0], images=imgs[0])
    assert len(figure.axes) == 6


def fake_outputs():
    """Two stages: 4 hypotheses at 2x2 and 2 hypotheses at 4x4 of a 4x4 depth map."""
    outputs = {"depth": torch.zeros(1, 4, 4)}
    for stage, (d, s) in {"stage1": (4, 2), "stage2": (2, 4)}.items():
        hypotheses = torch.linspace(500, 800, d).view(1, d, 1, 1).expand(1, d, s, s).clone()
        probability = torch.softmax(torch.arange(d, dtype=torch.float32), 0).view(1, d, 1, 1).expand(1, d, s, s)
        outputs[stage] = {"hypo_depth": hypotheses, "attn_weight": probability, "depth": hypotheses[:, -1]}
    return outputs


def test_probability_volume_at_a_pixel_per_stage():
    curves = pixel_probabilities(fake_outputs(), (3, 1))
    assert list(curves) == ["stage1", "stage2"]
    assert len(curves["stage1"]["depths"]) == 4 and len(curves["stage2"]["depths"]) == 2
    assert np.isclose(curves["stage1"]["probabilities"].sum(), 1.0) and curves["stage1"]["depth"] == 800.0
    figure = probability_volume_figure(fake_outputs(), (3, 1), depth_gt=650.0)
    assert len(figure.axes) == 2
    with pytest.raises(ValueError, match="outside"):
        pixel_probabilities(fake_outputs(), (4, 0))
