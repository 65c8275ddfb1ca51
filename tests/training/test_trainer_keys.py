"""README's "any key can be overridden" for the Trainer: every argument of Lightning's Trainer that a run may set is
declared in conf/trainer/default.yaml, so `trainer.<key>=...` works without Hydra's `+` and reaches the Trainer;
what is declared and not chosen on purpose is Lightning's own default."""
import inspect

import hydra
import lightning as L
import pytest

#: Trainer arguments left undeclared: given by tasks.build (from the logger and callbacks groups), or newer than
#: the oldest Lightning the package supports (2.4), whose Trainer would refuse them
NOT_DECLARED = {"logger", "callbacks", "enable_autolog_hparams", "model_registry"}
#: where conf/trainer/default.yaml departs from Lightning's defaults on purpose
CHOSEN = {"default_root_dir", "devices", "precision", "max_epochs", "num_sanity_val_steps", "log_every_n_steps",
          "deterministic", "enable_model_summary", "plugins"}
#: a value for each key users set, as typed on the command line, and what the built Trainer must show for it
OVERRIDES = {
    "max_steps": ("7", lambda t: t.max_steps == 7),
    "min_steps": ("2", lambda t: t.fit_loop.min_steps == 2),
    "min_epochs": ("1", lambda t: t.fit_loop.min_epochs == 1),
    "max_time": ("00:00:10:00", lambda t: any(type(c).__name__ == "Timer" for c in t.callbacks)),
    "limit_train_batches": ("3", lambda t: t.limit_train_batches == 3),
    "limit_val_batches": ("0.5", lambda t: t.limit_val_batches == 0.5),
    "limit_test_batches": ("2", lambda t: t.limit_test_batches == 2),
    "limit_predict_batches": ("2", lambda t: t.limit_predict_batches == 2),
    "val_check_interval": ("0.25", lambda t: t.val_check_interval == 0.25),
    "check_val_every_n_epoch": ("2", lambda t: t.check_val_every_n_epoch == 2),
    "accumulate_grad_batches": ("4", lambda t: t.accumulate_grad_batches == 4),
    "gradient_clip_val": ("1.5", lambda t: t.gradient_clip_val == 1.5),
    "gradient_clip_algorithm": ("value", lambda t: t.gradient_clip_algorithm == "value"),
    "log_every_n_steps": ("3", lambda t: t.log_every_n_steps == 3),
    "num_sanity_val_steps": ("1", lambda t: t.num_sanity_val_steps == 1),
    "precision": ("bf16-mixed", lambda t: t.precision == "bf16-mixed"),
    "benchmark": ("true", lambda t: __import__("torch").backends.cudnn.benchmark is True),
    "detect_anomaly": ("true", lambda t: t._detect_anomaly is True),
    "enable_progress_bar": ("false", lambda t: t.progress_bar_callback is None),
    "enable_model_summary": ("true", lambda t: any("ModelSummary" in type(c).__name__ for c in t.callbacks)),
    "enable_checkpointing": ("false", lambda t: t.checkpoint_callback is None),
    "reload_dataloaders_every_n_epochs": ("2", lambda t: t.reload_dataloaders_every_n_epochs == 2),
    "inference_mode": ("false", lambda t: t.predict_loop.inference_mode is False),
    "num_nodes": ("1", lambda t: t.num_nodes == 1),
    "use_distributed_sampler": ("false", lambda t: t._accelerator_connector.use_distributed_sampler is False),
}


def trainer_arguments() -> dict:
    """Lightning's Trainer arguments and their defaults."""
    return {name: p.default for name, p in inspect.signature(L.Trainer.__init__).parameters.items() if name != "self"}


def test_every_trainer_argument_a_run_may_set_is_declared_with_lightnings_default(compose_config):
    trainer = compose_config("train", ["trainer=default"]).trainer
    declared, arguments = set(trainer) - {"_target_"}, trainer_arguments()
    assert declared <= set(arguments), declared - set(arguments)  # every key reaches the Trainer
    assert set(arguments) - NOT_DECLARED <= declared, set(arguments) - NOT_DECLARED - declared
    assert {key: trainer[key] for key in declared - CHOSEN} == {key: arguments[key] for key in declared - CHOSEN}


def test_trainer_keys_are_overridden_without_a_plus_and_reach_the_trainer(compose_config):
    cfg = compose_config("train", [f"trainer.{key}={value}" for key, (value, _) in OVERRIDES.items()])
    built = hydra.utils.instantiate(cfg.trainer, callbacks=[], logger=False)
    wrong = [key for key, (_, shows) in OVERRIDES.items() if not shows(built)]
    assert not wrong, wrong


@pytest.mark.parametrize("trainer", ["cpu", "gpu", "ddp", "ddp_cpu", "default"])
def test_every_trainer_option_takes_the_keys(compose_config, trainer):
    cfg = compose_config("train", [f"trainer={trainer}", "trainer.max_steps=7", "trainer.limit_val_batches=2"])
    assert (cfg.trainer.max_steps, cfg.trainer.limit_val_batches) == (7, 2)
