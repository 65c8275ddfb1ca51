"""Every aggregation config of the ablation tables: the paper's Params column, a working forward pass, scan coverage."""
from pathlib import Path

import hydra
import pytest
import torch
from helpers.network import make_inputs

from mvsmamba.models import MVSMambaNet
from mvsmamba.models.aggregation.scans import PEER_PAIR_SCANS, merge, scan, scan_indices

CONF = Path(__file__).resolve().parents[2] / "conf"

# The paper's Params column (M), one row per config in conf/aggregation/.
PAPER_PARAMS = {
    "dm_sdm": 1.31, "none": 0.98, "dm": 1.15, "sdm": 1.15, "dm_sdm_nomlp": 1.24, "dm_sdm_shared": 1.21,
    "dm_s01": 1.20, "dm_s012": 1.21, "dm_s0123": 1.22, "dm_sdm_s12": 1.31, "dm_sdm_s123": 1.31,
    "vmamba": 1.31, "evmamba": 1.31, "jamma": 1.31, "dcn": 1.65, "fmt": 1.27, "et": 1.09,
    # the concatenation ablation changes the scan only (Params not reported; same modules as the full model)
    "concat_source_static": 1.31, "concat_reference_static": 1.31, "concat_source_dynamic": 1.31,
}
CONFIGS = sorted(p.stem for p in (CONF / "aggregation").glob("*.yaml"))


# ET's line pairs come in 10-pixel bands at 1/8 resolution; the 8-row test feature would hold a single band, which
# ET skips by design, so the forward test asks for 1-pixel bands
TEST_OVERRIDES = {"et": ["aggregation.intercept_step=1"]}


def build(compose_config, name, overrides=()) -> MVSMambaNet:
    cfg = compose_config("train", [f"aggregation={name}", *overrides])
    return hydra.utils.instantiate(cfg.model.net)


def test_every_config_has_a_paper_row():
    assert set(CONFIGS) <= set(PAPER_PARAMS)


@pytest.mark.parametrize("name", CONFIGS)
def test_parameter_count_matches_the_paper_to_two_decimals(compose_config, name):
    net = build(compose_config, name)
    assert round(sum(p.numel() for p in net.parameters()) / 1e6, 2) == PAPER_PARAMS[name]


@pytest.mark.parametrize("name", CONFIGS)
def test_forward_and_backward(compose_config, name):
    net = build(compose_config, name, TEST_OVERRIDES.get(name, ())).train()
    imgs, proj, depth_values = make_inputs(views=3)
    out = net(imgs, proj, depth_values)
    assert out["depth"].shape == (1, 64, 128)
    sum(out[s]["attn_weight"].square().mean() for s in ("stage1", "stage2", "stage3", "stage4")).backward()
    assert all(p.grad is not None for p in net.parameters())


@pytest.mark.parametrize("name,visits", [("vmamba", 4), ("evmamba", 1), ("jamma", 1)])
def test_peer_scans_cover_every_pixel(name, visits):
    h, w = 4, 6
    indices = scan_indices(h, w, PEER_PAIR_SCANS[name])
    assert torch.equal(torch.bincount(indices.flatten(), minlength=2 * h * w), torch.full((2 * h * w,), visits))
    tokens = torch.randn(1, 2 * h * w, 3)
    torch.testing.assert_close(merge(scan(tokens, indices), indices, 2 * h * w), visits * tokens)
    # averaging gives each token back once, whatever the visits; with one visit it is the sum, bit for bit
    assert torch.equal(merge(scan(tokens, indices), indices, 2 * h * w, "mean"),
                       merge(scan(tokens, indices), indices, 2 * h * w) / visits)


def test_a_bad_overlap_merge_is_an_error():
    indices = scan_indices(2, 2, PEER_PAIR_SCANS["vmamba"])
    with pytest.raises(ValueError, match="overlap must be one of"):
        merge(scan(torch.randn(1, 8, 3), indices), indices, 8, "max")


@pytest.mark.parametrize("name", ["dm_sdm", "vmamba", "evmamba", "jamma"])
def test_the_dm_scan_keeps_the_reference_and_sources_at_one_scale(compose_config, name):
    """At initialisation, the reference refined by four sources stays within a few times its input's norm and the
    sources' (the cost volume correlates them). VMamba's scan visits each token in all four directions; summed
    (``aggregation.overlap=sum``), each pair multiplied the reference about 4x, over 400x in all."""
    torch.manual_seed(0)
    features = [torch.randn(1, 5, 64, 8, 12)]
    def growth(overlap):
        torch.manual_seed(0)
        cfg = compose_config("train", [f"aggregation={name}", f"aggregation.overlap={overlap}"] if overlap else
                             [f"aggregation={name}"])
        aggregation = hydra.utils.instantiate(cfg.model.net.aggregation)([64, 32, 16, 8], 64).eval()
        with torch.no_grad():
            out = aggregation.encoder(features)[0][0]
        return out.flatten(1).norm(dim=1) / features[0][0].flatten(1).norm(dim=1)  # (V,): reference first
    ratio = growth(None)
    assert ratio[0] < 6 and ratio[1:].max() < 2 and ratio[0] / ratio[1:].min() < 4
    if name == "vmamba":
        summed = growth("sum")
        assert summed[0] > 100 and summed[0] / summed[1:].min() > 30


def test_vmamba_reads_a_row_of_the_reference_then_the_same_row_of_the_source():
    h, w = 2, 3
    first = scan_indices(h, w, PEER_PAIR_SCANS["vmamba"])[0]
    assert first[:2 * w].tolist() == [0, 1, 2, h * w + 0, h * w + 1, h * w + 2]


def test_jamma_is_evmamba_with_its_last_two_directions_reversed():
    ev, jam = (scan_indices(4, 4, PEER_PAIR_SCANS[n]) for n in ("evmamba", "jamma"))
    assert torch.equal(ev[:2], jam[:2]) and torch.equal(ev[2:].flip(1), jam[2:])
