"""Photo fusion takes the threshold the checkpoint's record holds for the evaluation's view count, and says where
the number came from; without one, the reference 0.5 and a line saying how to calibrate."""
import logging

from omegaconf import OmegaConf

from mvsmamba.training.point_clouds import resolve_fusion_threshold

RECORD = {"fusion": {"thresholds": {"2": 0.21, "3": 0.27, "5": 0.5}}}


def config(threshold="checkpoint", views=3):
    return OmegaConf.create({"fusion": {"confidence": "ranking", "confidence_threshold": threshold},
                             "data": {"n_views": 5, "eval_n_views": views}})


def test_the_record_gives_the_threshold_of_the_runs_view_count():
    cfg = config(views=3)
    chosen = resolve_fusion_threshold(cfg, RECORD, "net.ckpt")
    assert cfg.fusion.confidence_threshold == 0.27
    assert chosen == {"threshold": 0.27, "views": 3, "from": "net.ckpt (calibrated at 3 views)"}


def test_without_thresholds_in_the_record_the_reference_is_used_and_said(caplog):
    cfg = config(views=2)
    with caplog.at_level(logging.WARNING):
        chosen = resolve_fusion_threshold(cfg, {}, "old.ckpt")
    assert cfg.fusion.confidence_threshold == 0.5 and chosen["from"] == "the reference (5 views)"
    assert "old.ckpt records no fusion thresholds" in caplog.text and "mvsmamba-fusion-thresholds" in caplog.text


def test_a_fusion_that_names_its_number_keeps_it():
    cfg = config(threshold=0.9)
    assert resolve_fusion_threshold(cfg, RECORD, "net.ckpt") is None and cfg.fusion.confidence_threshold == 0.9
