"""Reliability: same seed, same run; NaN/inf steps are skipped, counted, and end the run with the batch named."""
import numpy as np
import pytest
import torch

from mvsmamba.training.fit import build

#: the shared tiny configuration, 2 epochs of 3 steps
TINY = ["debug=tiny", "data.train_samples_per_epoch=6", "trainer.max_epochs=2", "trainer.limit_val_batches=2",
        "~logger.csv", "~callbacks.lr_monitor"]


def fit(compose_config, *extra):
    datamodule, model, trainer = build(compose_config("train", [*TINY, *extra]))
    trainer.fit(model, datamodule=datamodule)
    metrics = next(c for c in trainer.callbacks if hasattr(c, "results")).results["val"]
    return model, metrics


def test_same_seed_gives_identical_weights_and_metrics(compose_config):
    model_a, metrics_a = fit(compose_config, "seed=3", "data.train_options.robust_training=true")
    model_b, metrics_b = fit(compose_config, "seed=3", "data.train_options.robust_training=true")
    model_c, metrics_c = fit(compose_config, "seed=4", "data.train_options.robust_training=true")
    assert metrics_a == metrics_b
    for (name, a), b in zip(model_a.net.state_dict().items(), model_b.net.state_dict().values()):
        assert torch.equal(a, b), name
    assert any(not torch.equal(a, c) for a, c in zip(model_a.net.parameters(), model_c.net.parameters()))


def test_nonfinite_steps_are_skipped_then_stop_the_run_naming_the_batch(compose_config, monkeypatch):
    from mvsmamba.training import module as lit_module

    real = lit_module.MVSMambaModule._shared_step
    calls = {"n": 0}

    def poisoned(self, batch, split):
        loss, outputs = real(self, batch, split)
        if split == "train":
            calls["n"] += 1
            if calls["n"] in (2,) or calls["n"] >= 4:
                loss = loss * float("nan")
        return loss, outputs

    monkeypatch.setattr(lit_module.MVSMambaModule, "_shared_step", poisoned)
    with pytest.raises(FloatingPointError, match=r"3 training steps in a row had a non-finite loss; .*scan1 ref \d+ src"):
        fit(compose_config, "model.max_nonfinite_in_a_row=3", "trainer.max_epochs=3")


def test_nonfinite_gradient_skips_the_optimizer_step(compose_config, monkeypatch):
    from mvsmamba.training import module as lit_module

    def inf_grads(self):
        for p in self.parameters():
            if p.grad is not None:
                p.grad.fill_(float("inf"))

    monkeypatch.setattr(lit_module.MVSMambaModule, "on_after_backward", inf_grads, raising=False)
    datamodule, model, trainer = build(compose_config("train", [*TINY, "model.max_nonfinite_in_a_row=100"]))
    before = [p.detach().clone() for p in model.net.parameters()]
    trainer.fit(model, datamodule=datamodule)
    assert model.skipped_steps == 6  # 2 epochs x 3 steps, none applied
    assert all(torch.equal(a, b) for a, b in zip(before, model.net.parameters()))


def test_runs_record_their_origin_and_resume_from_the_last_checkpoint(compose_config, tmp_path):
    import json

    from mvsmamba.training.fit import train

    first = compose_config("train", [*TINY, "trainer.max_epochs=1", "test=false"])
    train(first)
    info = json.loads((tmp_path / "out" / "run_info.json").read_text())
    assert info["torch"] == torch.__version__ and "git_commit" in info and info["cpu_threads"] == torch.get_num_threads()
    last = tmp_path / "out" / "checkpoints" / "last.ckpt"
    assert last.exists()
    # a later run of the same task: its output folder is new, ckpt_path=last finds the first run's checkpoint
    (tmp_path / "logs" / "train" / "runs" / "first").mkdir(parents=True)
    (tmp_path / "out").rename(tmp_path / "logs" / "train" / "runs" / "first" / "out")
    from mvsmamba.training.fit import resolve_checkpoint

    second = compose_config("train", [*TINY, "trainer.max_epochs=1", "test=false", "ckpt_path=last"])
    assert resolve_checkpoint(second).endswith("runs/first/out/checkpoints/last.ckpt")
    empty = compose_config("train", [*TINY, "ckpt_path=last", "task_name=never_ran"])
    with pytest.raises(FileNotFoundError, match="no earlier run of 'never_ran'"):
        resolve_checkpoint(empty)


@pytest.mark.parametrize("near,far", [(425.0, 425.0), (500.0, 400.0), (0.0, 900.0), (-1.0, 900.0), (425.0, float("nan"))])
def test_a_depth_range_that_is_not_0_lt_min_lt_max_is_an_error_naming_the_sample(near, far):
    from mvsmamba.data.sample import build_proj_matrices
    from mvsmamba.models import MVSMambaNet

    K = np.array([[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]])
    extrinsics = np.stack([np.eye(4), np.eye(4)])
    extrinsics[1, 0, 3] = 20.0
    single = build_proj_matrices(extrinsics, np.stack([K, K]))
    proj = {stage: torch.stack([m, m]) for stage, m in single.items()}
    depth_values = torch.tensor([[425.0, 935.0], [near, far]])
    with pytest.raises(ValueError, match=r"depth range of sample 1 must satisfy 0 < min < max"):
        MVSMambaNet()(torch.rand(2, 2, 3, 64, 64), proj, depth_values)
