"""trainer=ddp_cpu: a tiny 2-process (gloo) training through src/train.py, whose metrics over a split are those of a
single process evaluating the same checkpoint (DepthMetrics sums its states over processes)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import hydra
import pytest
import torch

from mvsmamba.training.callbacks import DepthMetricsCallback
from mvsmamba.training.fit import build

ROOT = Path(__file__).resolve().parents[2]

# the shared tiny configuration with 4 test samples (scan2, 4 views) at batch 1: 2 per process, so the distributed
# sampler pads nothing
TINY = ["debug=tiny", "data.train_samples_per_epoch=2", "data.batch_size=1", "data.eval_batch_size=1",
        "data.generator.n_views=4", "data.generator.n_sources=3", "~callbacks.image_panels"]


def test_ddp_cpu_config_is_two_gloo_processes(compose_config):
    cfg = compose_config("train", ["trainer=ddp_cpu"])
    assert cfg.trainer.accelerator == "cpu" and cfg.trainer.devices == 2
    assert cfg.trainer.strategy.process_group_backend == "gloo"
    gpu = compose_config("train", ["trainer=ddp", "trainer.num_nodes=2"]).trainer
    assert gpu.accelerator == "gpu" and gpu.devices == -1 and gpu.num_nodes == 2 and gpu.sync_batchnorm is True
    assert gpu.strategy._target_.endswith("DDPStrategy")


def test_two_processes_aggregate_the_metrics_of_one(compose_config, tmp_path, monkeypatch, request):
    cfg = compose_config("train", TINY)
    hydra.utils.instantiate(cfg.data).prepare_data()  # generated once, before two processes could race for it
    run_dir = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, str(ROOT / "src" / "train.py"), "trainer=ddp_cpu", *TINY,
                             f"paths.root_dir={tmp_path}", f"hydra.run.dir={run_dir}"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    # quiet: Lightning's advice to sync epoch-level metrics (ours are synchronised) and one table, not one per rank
    assert "sync_dist" not in result.stderr and result.stdout.count("depth metrics (") == 1
    record = json.loads((run_dir / "results.json").read_text())
    distributed = record["metrics"]["test"]

    # the processes' thread count, for the same float summation order inside the kernels; given back afterwards (it
    # is process-wide, and later tests would train on one thread)
    threads, set_threads = torch.get_num_threads(), torch.set_num_threads
    set_threads(1)
    request.addfinalizer(lambda: set_threads(threads))
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)
    # the network the run ended with: its last.ckpt emits the confidence head fitted when the fit ended
    datamodule, model, trainer = build(compose_config("train", [*TINY, "+model.net.ranking_confidence=learned_head"]))
    # our own checkpoint: it holds the Hydra optimizer factories, which a weights-only load refuses
    trainer.test(model, datamodule=datamodule, ckpt_path=str(run_dir / "checkpoints" / "last.ckpt"), weights_only=False)
    callback = next(c for c in trainer.callbacks if isinstance(c, DepthMetricsCallback))
    single = callback.results["test"]
    # the per-scene figures are gathered from both processes: all 4 views of the one test scan
    assert record["scenes"]["test"]["scan2"]["views"] == callback.scenes["scan2"]["views"] == 4
    assert record["scenes"]["test"]["scan2"] == pytest.approx(callback.scenes["scan2"], rel=1e-6)
    assert set(distributed) == set(single) == {"mae", "rmse", "prec_1mm", "prec_2mm", "prec_4mm", "rel_mae",
                                               "prec_1pct", "prec_2pct"}
    for name in ("prec_1mm", "prec_2mm", "prec_4mm", "prec_1pct", "prec_2pct"):  # integer counts: exactly equal
        assert distributed[name] == single[name], name
    for name in ("mae", "rmse", "rel_mae"):  # float64 sums, added in another order across processes
        assert distributed[name] == pytest.approx(single[name], rel=1e-6), name
