"""A Trainer key declared at Lightning's own default is no part of the experiment: a run recorded before the
trainer configs declared it is the same experiment (same fingerprint, resumed by ckpt_path=last, pooled by the
report) as a run recorded after; a key set to another value is another experiment."""
import copy
import hashlib
import inspect
import json

import lightning as L
import pytest
import torch
from omegaconf import OmegaConf

from mvsmamba.checkpoints.records import RECORD_KEY
from mvsmamba.checkpoints.resume import find_resume_checkpoint
from mvsmamba.runs.identity import (TRAINER_DEFAULTS, differences, experiment_config, fingerprint,
                                    in_experiment)


def lightning_defaults() -> dict:
    return {name: p.default for name, p in inspect.signature(L.Trainer.__init__).parameters.items()}


def old_fingerprint(experiment: dict) -> str:
    """The fingerprint as it was computed before any key was left out: SHA-256 of the plain JSON."""
    text = json.dumps(experiment, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def before_declaration(experiment: dict) -> dict:
    """The experiment a record written before the declarations holds: none of the declared-at-default keys, but
    the ones the configs always had (check_val_every_n_epoch among them)."""
    old = copy.deepcopy(experiment)
    for key in set(TRAINER_DEFAULTS) - {"check_val_every_n_epoch"}:
        old["trainer"].pop(key, None)
    return old


def test_the_table_is_lightnings_defaults_and_covers_every_key_declared_at_its_default(compose_config):
    defaults = lightning_defaults()
    assert TRAINER_DEFAULTS == {key: defaults[key] for key in TRAINER_DEFAULTS}
    trainer = OmegaConf.to_container(compose_config("train", ["trainer=default"]).trainer, resolve=False)
    # every key of the experiment at Lightning's default (a new declaration must join the table)
    at_default = {k for k, v in trainer.items()
                  if k in defaults and v == defaults[k] and in_experiment(f"trainer.{k}")}
    assert at_default <= set(TRAINER_DEFAULTS), at_default - set(TRAINER_DEFAULTS)


def test_a_record_from_before_the_declarations_is_the_same_experiment(compose_config):
    experiment = experiment_config(compose_config("train", ["debug=tiny"]))
    old = before_declaration(experiment)
    assert set(experiment["trainer"]) - set(old["trainer"])  # the keys declared since are really there
    assert fingerprint(old) == fingerprint(experiment)
    assert differences(experiment, old) == {}
    changed = experiment_config(compose_config("train", ["debug=tiny", "trainer.max_steps=7"]))
    assert fingerprint(changed) != fingerprint(experiment)
    assert differences(changed, experiment) == {"trainer.max_steps": (7, None)}


def test_ckpt_path_last_resumes_a_run_recorded_before_the_declarations(compose_config, tmp_path):
    experiment = experiment_config(compose_config("train", ["debug=tiny"]))
    old = before_declaration(experiment)
    folder = tmp_path / "logs" / "train" / "runs" / "2026-12-01_10-00-00" / "checkpoints"
    folder.mkdir(parents=True)
    torch.save({RECORD_KEY: {"run": {"experiment": old, "fingerprint": old_fingerprint(old),
                                     "output_dir": str(folder.parent)}}}, folder / "last.ckpt")
    assert old_fingerprint(old) != fingerprint(experiment)  # the stored string alone would not match
    run = {"fingerprint": fingerprint(experiment), "experiment": experiment, "output_dir": str(tmp_path / "new")}
    assert find_resume_checkpoint(tmp_path / "logs", "train", run) == folder / "last.ckpt"
    other = {**run, "fingerprint": fingerprint({**experiment, "seed": 5})}
    with pytest.raises(Exception, match="none of the 1 last.ckpt"):
        find_resume_checkpoint(tmp_path / "logs", "train", other)
