"""Which data an evaluation runs on: the data its checkpoint was trained on (the data group and the options it ran
with) unless this run chose some (``data=``, or a config that sets it: ``debug=tiny``, ``experiment=...``)."""
from __future__ import annotations

import logging
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from mvsmamba.checkpoints import CheckpointError
from mvsmamba.checkpoints.records import apply_recorded_options, override_key, recorded_data
from mvsmamba.data import MVSDataError
from mvsmamba.training.errors import missing_value_message
from mvsmamba.training.extras import config_tree

log = logging.getLogger(__name__)


def _in_config_dir(work):
    """``work()`` where Hydra can compose the entry point's config: inside the app, or (a config composed outside
    one, as the tests do) with the config folder it came from."""
    if GlobalHydra.instance().is_initialized():
        return work()
    source = next(s for s in HydraConfig.get().runtime.config_sources if s.provider == "main")
    with initialize_config_dir(config_dir=source.path, version_base="1.3"):
        return work()


def _compose(overrides: list[str]) -> DictConfig:
    """The entry point's config composed again with ``overrides`` (its hydra node included)."""
    name = HydraConfig.get().job.config_name
    return _in_config_dir(lambda: compose(config_name=name, overrides=overrides, return_hydra_config=True))


def _default_data() -> str | None:
    """The data option the entry point's config chooses without overrides (eval.yaml's defaults list, as Hydra
    reads it)."""
    name = HydraConfig.get().job.config_name
    defaults = _in_config_dir(lambda: GlobalHydra.instance().config_loader().compute_defaults_list(
        name, [], RunMode.RUN))
    return defaults.overrides.known_choices.get("data")


def choose_data(cfg: DictConfig, record: dict, origin: str) -> str:
    """Evaluate on the data ``origin`` was trained on unless this run chose the data; the keys given on the command
    line (``data.root=...``) apply to the recorded data. Returns where the data comes from, for the log line and
    results.json."""
    choice, options = recorded_data(record)
    chosen = HydraConfig.get().runtime.choices.get("data") if HydraConfig.initialized() else None
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    keys = [key for key in map(override_key, overrides) if key]  # 'data', 'data.root', ...
    if choice is None or chosen is None or "data" in keys or chosen != _default_data():
        source = (f"given; {origin} was trained on {choice}" if choice not in (None, chosen)
                  else "given, as the checkpoint records" if choice is not None else f"{origin} records no data")
        log.info("data: %s (%s)", chosen, source)
        return f"{chosen} ({source})"
    try:
        composed = _compose([*overrides, f"data={choice}"])
    except Exception as error:  # noqa: BLE001 - Hydra raises several kinds for a group option it cannot find
        raise CheckpointError(f"{origin} was trained on data={choice}, which this version cannot compose "
                              f"({str(error).splitlines()[0]}): choose the data with data=...") from None
    with open_dict(cfg):
        cfg.data, cfg.fusion = composed.data, composed.fusion
    kept = [k[len("data."):] for k in keys if k.startswith("data.")]
    changed = apply_recorded_options(cfg.data, options, kept)
    choices = HydraConfig.get().runtime.choices
    with read_write(choices):  # results.json, run_info.json and messages name the data evaluated
        choices.data, choices.fusion = choice, composed.hydra.runtime.choices.fusion
    source = "recorded in the checkpoint" + (f", with its {', '.join(changed)}" if changed else "")
    log.info("data: %s (%s; data=... to choose another)", choice, source)
    missing = sorted(OmegaConf.missing_keys(cfg.data))  # the recorded data may need a folder named: data.root
    if missing:
        raise MVSDataError(missing_value_message(cfg, missing[0]))
    if (cfg.get("extras") or {}).get("print_config"):  # the tree printed at the start showed the default data
        # resolved inside the whole config: their values may name others (paths.data_dir)
        part = {key: OmegaConf.to_container(cfg[key], resolve=True, throw_on_missing=False) for key in ("data", "fusion")}
        tree = config_tree(OmegaConf.create(part))
        print(f"data and fusion, as evaluated:\n{tree}", end="", flush=True)
        kept_tree = Path(cfg.paths.output_dir) / "config_tree.log"
        if kept_tree.is_file():  # the start kept the tree with the default data: keep the evaluated one
            run_config = OmegaConf.masked_copy(cfg, [key for key in cfg if key != "hydra"])
            kept_tree.write_text(config_tree(run_config))
    return f"{choice} ({source})"
