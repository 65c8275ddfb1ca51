"""Dynamic consistency fusion: the level rule, averaging, the DTU/Tanks settings and their Hydra configs."""
import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf

from mvsmamba.fusion import (
    DynamicFusion,
    FusionView,
    Reprojection,
    StandardFusion,
    tanks_dynamic_fusion,
)

CONF = Path(__file__).resolve().parents[2] / "conf" / "fusion"


def rep(dist_rows, diff_rows):
    """Reprojection of P pixels (1, P) from per-source rows: dist_rows[s][p], diff_rows[s][p]."""
    dist = torch.tensor(dist_rows, dtype=torch.float64)[:, None]
    diff = torch.tensor(diff_rows, dtype=torch.float64)[:, None]
    return Reprojection(dist, diff, torch.full_like(dist, 500.0))


def kept(fusion, reprojection):
    depth = torch.full(reprojection.dist.shape[1:], 500.0, dtype=torch.float64)
    return fusion.keep(fusion.level_counts(fusion.agreement_level(reprojection, depth)))[0].tolist()


def test_dtu_levels_keep_a_pixel_with_at_least_i_sources_at_level_i():
    inf = math.inf
    # pixels: A 1 source at level 1; B 2 sources at level 2; C only 1 source at level 2; D 3 sources at level 10
    # only; E 3 sources at level 3 (dist < 0.75 px, diff < 0.5 log10(3) = 0.239 mm)
    dist = [[0.1, 0.4, 0.4, 2.4, 0.7], [inf, 0.4, inf, 2.4, 0.7], [inf, inf, inf, 2.4, 0.7]]
    diff = [[0.005, 0.1, 0.1, 0.45, 0.2], [inf, 0.1, inf, 0.45, 0.2], [inf, inf, inf, 0.45, 0.2]]
    assert kept(DynamicFusion(), rep(dist, diff)) == [True, True, False, False, True]


def test_agreement_levels_and_counts():
    fusion = DynamicFusion()  # dist < 0.25 i, diff < 0.5 log10(max(i, 1.05)), i = 1..10
    levels = fusion.agreement_level(rep([[0.1, 0.25, 0.6, 0.1, math.inf]], [[0.0, 0.0, 0.0, 0.2, 0.0]]),
                                    torch.full((1, 5), 500.0))
    # 0.25 px is not < 0.25 (level 2); 0.6 px -> level 3; 0.2 mm needs 0.5 log10(i) > 0.2, i = 3; inf: never
    assert levels[0, 0].tolist() == [0, 1, 2, 2, 10]
    counts = fusion.level_counts(torch.tensor([[[0]], [[2]], [[10]]]))
    assert counts[:, 0, 0].tolist() == [1, 1, 2, 2, 2, 2, 2, 2, 2, 2]


def test_dtu_thresholds_are_the_papers():
    fusion = DynamicFusion()
    assert fusion.dist_limits == pytest.approx([0.25 * i for i in range(1, 11)])
    assert fusion.diff_limits == pytest.approx([0.5 * math.log10(max(i, 1.05)) for i in range(1, 11)])
    # a level-1 source must agree to 0.0106 mm: 0.02 mm is rejected although 0.1 px is fine
    assert kept(fusion, rep([[0.1]], [[0.02]])) == [False]


def test_all_sources_at_the_last_level_keep_a_pixel():
    fusion = DynamicFusion(first_level=3, end_level=5, dist_base=1.0, diff_base=1.0, diff_growth="linear")
    # 5 sources agreeing only at the last level (4): 5 >= end_level keeps it; 4 would keep it via count_4 >= 4
    assert kept(fusion, rep([[3.5]] * 5, [[3.5]] * 5)) == [True]
    assert kept(fusion, rep([[3.5]] * 3, [[3.5]] * 3)) == [False]


def views_on_a_plane(depths, confidence):
    """A reference (depth 500) and sources with constant depths ``depths``, all cameras at the same place."""
    K = torch.tensor([[80.0, 0, 15.5], [0, 80.0, 11.5], [0, 0, 1]], dtype=torch.float64)
    E = torch.eye(4, dtype=torch.float64)

    def view(d, conf):
        return FusionView(torch.full((24, 32), float(d), dtype=torch.float64),
                          torch.full((24, 32), conf, dtype=torch.float64), K, E)

    return view(500.0, confidence), [view(d, 0.5) for d in depths]


def test_averaging_uses_the_last_level_sources_and_keeps_confident_reference_depths():
    ref, sources = views_on_a_plane([500.05, 500.1, 520.0], confidence=0.6)
    fused, mask = DynamicFusion().filter_reference(ref, sources)
    # 500.05 and 500.1 agree at level 10 (|diff| < 0.5 mm), 520 does not: mean of 500, 500.05, 500.1
    assert torch.allclose(fused, torch.tensor(1500.15 / 3, dtype=torch.float64))
    assert mask.all()  # 2 sources at level 2 (|diff| < 0.5 log10(2) = 0.15 mm)
    ref_far, far_sources = views_on_a_plane([500.3, 500.4, 520.0], confidence=0.6)
    assert not DynamicFusion().filter_reference(ref_far, far_sources)[1].any()  # 2 sources need level <= 2
    ref.confidence[:] = 0.8
    fused, _ = DynamicFusion().filter_reference(ref, sources)
    assert torch.allclose(fused, torch.tensor(500.0, dtype=torch.float64))
    ref.confidence[:] = 0.5
    assert not DynamicFusion().filter_reference(ref, sources)[1].any()  # below conf 0.55


def test_source_chunks_give_the_same_result():
    ref, sources = views_on_a_plane([500.1, 500.2, 500.3, 499.8, 530.0], confidence=0.6)
    whole = DynamicFusion().filter_reference(ref, sources)
    chunked = DynamicFusion(source_chunk=2).filter_reference(ref, sources)
    assert torch.equal(whole[1], chunked[1]) and torch.allclose(whole[0], chunked[0])


def test_standard_filter_counts_relative_depth_agreement():
    fusion = StandardFusion(confidence_threshold=0.5, min_sources=2)
    depth = torch.full((1, 3), 500.0, dtype=torch.float64)
    # relative difference 0.9 % passes, 1.1 % fails; pixel 3 has a source at 1.5 px
    r = Reprojection(torch.tensor([[[0.5, 0.5, 1.5]], [[0.5, 0.5, 0.5]]], dtype=torch.float64),
                     torch.tensor([[[4.5, 5.5, 1.0]], [[1.0, 1.0, 1.0]]], dtype=torch.float64),
                     torch.zeros(2, 1, 3, dtype=torch.float64))
    assert fusion.keep(fusion.level_counts(fusion.agreement_level(r, depth)))[0].tolist() == [True, False, False]


def test_tanks_settings_table():
    horse = tanks_dynamic_fusion("Horse")
    assert (horse.first_level, horse.end_level, horse.confidence_threshold) == (4, 11, 0.05)
    assert horse.diff_limits[0] == pytest.approx(4 / 2500) and horse.dist_limits[0] == pytest.approx(1.0)
    assert horse.confidence == "stage_product" and horse.keep_reference_above is None
    museum = tanks_dynamic_fusion("Museum")
    assert (museum.end_level, museum.dist_base, museum.diff_base) == (16, 1.0, pytest.approx(1 / 1200))
    with pytest.raises(ValueError, match="Barn"):
        tanks_dynamic_fusion("Barn")


@pytest.mark.parametrize("name, overrides, expected", [
    ("dynamic_dtu", [], {"method": "dynamic", "confidence_threshold": 0.55, "end_level": 11}),
    ("dynamic_tanks", ["scene=Panther"], {"method": "dynamic", "first_level": 1, "confidence_threshold": 0.1,
                                          "scene": "Panther", "dist_base": 1.0}),
    ("standard", [], {"method": "standard", "confidence_threshold": 0.9, "min_sources": 5}),
])
def test_hydra_configs_build_the_fusions(name, overrides, expected):
    cfg = OmegaConf.merge(OmegaConf.load(CONF / f"{name}.yaml"), OmegaConf.from_dotlist(overrides))
    settings = instantiate(cfg).settings()
    assert {k: settings[k] for k in expected} == expected


def test_dynamic_is_the_dtu_setting():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="dynamic")
    GlobalHydra.instance().clear()
    assert instantiate(cfg).settings() == instantiate(OmegaConf.load(CONF / "dynamic_dtu.yaml")).settings()
