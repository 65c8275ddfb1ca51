"""The full network learns: a few hundred steps on a tiny synthetic set cut the held-out depth error well below
the untrained network's, through the same config, data module, LightningModule and callbacks as `src/train.py`."""
from pathlib import Path

import pytest
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from mvsmamba.training.fit import build

TINY = [
    "data.generator.image_size=[128,128]", "data.train_scans=[scan1,scan2]", "data.val_scans=[scan7]",
    "data.test_scans=[scan8]", "data.n_views=3", "data.batch_size=2", "data.eval_batch_size=4",
    "data.eval_options.lights=[3]", "data.train_options.robust_training=false", "trainer.max_epochs=3", "data.train_samples_per_epoch=160",
    "trainer.log_every_n_steps=20", "model.scheduler.warmup_iters=20",
    "~callbacks.rich_progress_bar", "trainer.enable_progress_bar=false",
]


@pytest.mark.parametrize("aggregation", ["dm_sdm"])
def test_validation_error_falls_well_below_the_untrained_network(compose_config, aggregation):
    torch.manual_seed(0)
    cfg = compose_config("train", [f"aggregation={aggregation}", *TINY])
    datamodule, model, trainer = build(cfg)
    metrics = next(c for c in trainer.callbacks if hasattr(c, "results"))
    trainer.validate(model, datamodule=datamodule)
    untrained = metrics.results["val"]["mae"]
    untrained_prec = metrics.results["val"]["prec_4mm"]
    trainer.fit(model, datamodule=datamodule)
    # the checkpoint a user takes: the run keeps the epoch with the lowest val/mae. The last epoch alone is not a
    # stable figure at this size (lr 1e-3, batch 2): on one thread the epochs gave 43.4, 43.7, 68.2 mm, on two 37.2 mm
    # at the end, and a change of the scan kernel that moved its outputs by 8e-6 moved the last epoch from 40 to 68 mm
    best = next(c for c in trainer.callbacks if isinstance(c, ModelCheckpoint) and c.monitor == "val/mae")
    trainer.validate(model, datamodule=datamodule, ckpt_path=best.best_model_path, weights_only=False)
    trained = metrics.results["val"]["mae"]
    print(f"val MAE untrained {untrained:.1f} mm -> trained {trained:.1f} mm (best of {trainer.current_epoch} epochs)")
    assert trained == pytest.approx(float(best.best_model_score), rel=1e-5)
    assert trained < 0.6 * untrained
    assert metrics.results["val"]["prec_4mm"] > 1.5 * untrained_prec
    last = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    assert last.is_file() and torch.load(last, weights_only=True)["global_step"] == trainer.global_step

    # the test pipeline on the trained weights: depth maps -> fused point cloud -> DTU accuracy / completeness (mm)
    # against the synthetic scan's official-format ground truth, better than the untrained network's
    import json

    from mvsmamba.synthetic.dtu_eval_gt import write_dtu_eval_ground_truth
    from mvsmamba.training.evaluate import evaluate

    out = Path(cfg.paths.output_dir)
    gt = write_dtu_eval_ground_truth(out / "dtu_gt", ["scan8"], image_size=(128, 128), n_views=49)
    clouds = {}
    for name, ckpt in (("trained", best.best_model_path), ("untrained", "null")):
        evaluate(compose_config("eval", [
            f"aggregation={aggregation}", *TINY, f"ckpt_path={ckpt}", f"eval.output_dir={out / name}",
            f"eval.dtu_gt_dir={gt}", "trainer.limit_test_batches=4", "data.eval_batch_size=4",
            # a lenient filter, so that the untrained network's cloud is not empty
            "fusion=standard", "fusion.min_sources=2", "fusion.confidence_threshold=0.0"]))
        record = json.loads((out / "results.json").read_text())
        clouds[name] = record["point_clouds"]["dtu"]["scan8"]
        assert (out / name / "predictions" / "scan8" / "depth_est" / "00000000.png").is_file()
        assert (out / name / "points" / "scan8.ply").is_file() and record["fusion"]["scan8"]["points"] > 0
        assert "method=standard" in clouds[name]["fusion"]
    print(f"DTU protocol on the fused cloud: {clouds}")
    for key in ("acc", "comp", "overall"):
        assert 0 < clouds["trained"][key] < 20
    assert clouds["trained"]["overall"] < clouds["untrained"]["overall"]
