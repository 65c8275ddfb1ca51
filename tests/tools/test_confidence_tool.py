"""mvsmamba-confidence's figures: the pooled ranking and, per scene, each scene's own, so that one extreme scene
cannot hide in the pool."""
import pytest
import torch

from mvsmamba.models import MVSMambaNet
from mvsmamba.synthetic.photo_plane import plane_batches
from mvsmamba.tools.confidence import measure


def two_planes():
    """Two 'scenes' (a photograph each on a plane), 3 references of 2 views at 64x64."""
    return list(plane_batches(["skimage:gravel.png", "skimage:coins.png"], 2, size=(64, 64), tilts=(30.0,), ring=3))


def test_each_scene_has_its_own_figures_and_they_are_its_pooled_ones():
    torch.manual_seed(0)
    net = MVSMambaNet().eval()
    batches = two_planes()
    names = ["deviation_flatness", "final"]
    pooled = measure(net, batches, names)
    for name in names:
        scenes = pooled[name]["scenes"]
        assert sorted(scenes) == ["skimage:coins.png@30", "skimage:gravel.png@30"]
        assert sum(figures["pixels"] for figures in scenes.values()) == pooled[name]["pixels"] == 6 * 64 * 64
        for scene, figures in scenes.items():
            alone = measure(net, [b for b in batches if b[0] == scene], [name])[name]
            assert figures["ause"] == pytest.approx(alone["ause"])
            assert figures["top50_over_all"] == pytest.approx(alone["top50_over_all"])
            assert figures["mean_error"] == pytest.approx(alone["curve"][0])
        # the pool's mean error is the pixel-weighted mean of the scenes'
        weighted = sum(f["mean_error"] * f["pixels"] for f in scenes.values()) / pooled[name]["pixels"]
        assert pooled[name]["curve"][0] == pytest.approx(weighted, rel=1e-4)
