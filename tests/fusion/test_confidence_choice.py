"""Which confidence the fusions read: the paper's protocols keep the last stage's, the photo data sets read the
network's ranking confidence, and with it the shipped network's depth of a photographed plane survives fusion."""
import pytest
import torch

from mvsmamba.synthetic.photo_plane import batch_of, photo_plane, sources_of
from mvsmamba.tools.fuse import build_fusion

#: the paper's protocols and the data sets that keep them (the equality with the authors' network holds there)
PAPER_FUSIONS = ("dtu", "dtu_test", "dtu_test_highres", "dynamic_dtu", "standard", "synthetic", "eth3d")


@pytest.mark.parametrize("name", PAPER_FUSIONS)
def test_the_papers_protocols_read_the_papers_confidence(name):
    assert build_fusion(name).confidence == "final"
    assert build_fusion("tanks", scene="Family").confidence == "stage_product"


@pytest.mark.parametrize("name", ["colmap", "synthetic_transfer"])
def test_photo_data_sets_read_the_ranking_confidence(name):
    fusion = build_fusion(name)
    assert fusion.confidence == "ranking" and 0 < fusion.confidence_threshold < 0.9


def test_the_fuse_tool_takes_every_setting_and_names_an_unknown_one():
    fusion = build_fusion("colmap", overrides=["confidence_threshold=0.3", "min_sources=2", "confidence=final",
                                               "max_dist=0.5", "max_relative_diff=0.005"])
    assert (fusion.confidence_threshold, fusion.min_sources, fusion.confidence) == (0.3, 2, "final")
    assert (fusion.max_dist, fusion.max_relative_diff) == (0.5, 0.005)
    dynamic = build_fusion("dynamic_dtu", overrides=["keep_reference_above=null", "end_level=6"])
    assert dynamic.keep_reference_above is None and dynamic.end_level == 6
    with pytest.raises(ValueError, match="fusion=colmap has no setting min_source; its settings: confidence, "):
        build_fusion("colmap", overrides=["min_source=2"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        build_fusion("colmap", overrides=["+foo=1"])


@pytest.fixture(scope="module")
def photographed_plane():
    """The shipped network's depth of 9 views of a photograph on a tilted plane, each fused with its 8 others."""
    from mvsmamba.fusion import FusionView
    from mvsmamba.pretrained import load

    torch.set_num_threads(2)
    net = load(check=False)
    scene = photo_plane("skimage:astronaut.png", n_views=9, size=(256, 320))
    K = torch.tensor(scene["K"], dtype=torch.float32)
    views = {}
    for ref in range(9):
        batch = batch_of(scene, [ref] + sources_of(scene, ref, 4))
        with torch.no_grad():
            out = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        E = torch.tensor(scene["extrinsics"][ref], dtype=torch.float32)
        views[ref] = {kind: FusionView(out["depth"][0], out[key][0], K, E) for kind, key in
                      (("final", "photometric_confidence"), ("ranking", "ranking_confidence"))}
    pairs = [(ref, sources_of(scene, ref, 8)) for ref in range(9)]
    depths = {v: torch.from_numpy(scene["depths"][v]) for v in range(9)}
    return views, pairs, depths, net, scene


def shipped_photo_fusion(views: int = 5):
    """fusion=colmap as eval.py builds it for ``ckpt_path=pretrained`` at ``views``: the threshold its record holds."""
    from mvsmamba.checkpoints import RECORD_KEY, read_checkpoint
    from mvsmamba.pretrained import recorded_checkpoint
    from mvsmamba.training.point_clouds import checkpoint_threshold

    record = read_checkpoint(recorded_checkpoint(), allow_pickle=True)[RECORD_KEY]
    return build_fusion("colmap", checkpoint_threshold=checkpoint_threshold(record, views, "pretrained")["threshold"])


def fused(photographed_plane, fusion):
    from mvsmamba.tools.confidence import fusion_figures

    views, pairs, depths = photographed_plane[:3]
    return fusion_figures(fusion, {v: kinds[fusion.confidence] for v, kinds in views.items()}, pairs, depths)


@pytest.mark.slow  # 9 passes of the shipped network at 256x320 (about 30 s on 2 cores, minutes beside other jobs)
def test_the_photo_fusion_keeps_most_of_a_photographed_plane(photographed_plane):
    ours = fused(photographed_plane, shipped_photo_fusion())
    # measured: 82.6 % of the surface, 99.0 % of the points within 1 % of depth (its head, above 0.576 at 5 views)
    assert ours["coverage"] >= 80.0 and ours["within"] >= 98.0
    paper = fused(photographed_plane, build_fusion("standard"))  # the filter data=colmap had: conf > 0.9
    assert paper["coverage"] < 10.0


@pytest.mark.slow
def test_the_ranking_confidence_is_low_where_the_depth_cannot_be_right(photographed_plane):
    """No texture, or a depth range that misses the scene: no pixel passes the photo fusion's threshold (measured:
    0 of them, against 45 % of the textured view's)."""
    net, scene = photographed_plane[3:]
    threshold = shipped_photo_fusion().confidence_threshold
    views = [0] + sources_of(scene, 0, 4)  # as the fixture and eval.n_views: 5
    textured = batch_of(scene, views)
    blank = {**textured, "imgs": torch.full_like(textured["imgs"], 0.5)}
    near, far = (float(v) for v in textured["depth_values"][0])
    missed = {**textured, "depth_values": torch.tensor([[2.0 * far, 4.0 * far]])}  # the scene lies before it
    kept = {}
    for name, batch in (("textured", textured), ("blank", blank), ("missed", missed)):
        with torch.no_grad():
            out = net(batch["imgs"], batch["proj_matrices"], batch["depth_values"])
        kept[name] = float((out["ranking_confidence"] > threshold).float().mean())
    assert kept["textured"] > 0.3
    assert kept["blank"] < 0.01 and kept["missed"] < 0.01, kept
