"""What the entry points run: build everything from the composed config, train or evaluate, report the metrics.

Every run writes ``run_info.json`` (:func:`mvsmamba.runs.run_record`: the experiment, its fingerprint, the job, the
environment) and ``results.json``; every checkpoint it saves carries the network and the run
(:mod:`mvsmamba.checkpoints.records`). ``train.py ckpt_path=last`` resumes the checkpoint of this experiment only
(:mod:`mvsmamba.checkpoints.resume`); ``eval.py ckpt_path=<file>`` rebuilds the network the file records.
"""
from __future__ import annotations

import contextlib
import errno
import json
import logging
from pathlib import Path
from typing import Any, Callable

import hydra
import lightning as L
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf, open_dict, read_write
from rich.console import Console
from rich.table import Table

from mvsmamba.checkpoints import CheckpointError, find_resume_checkpoint
from mvsmamba.checkpoints.records import (RECORD_KEY, apply_recorded_options, apply_to_config, describe_network,
                                          make_record, network_config, network_of, override_key, recorded_data)
from mvsmamba.data import MVSDataError
from mvsmamba.runs import launch_mode, run_record
from mvsmamba.training import extras
from mvsmamba.training.callbacks import DepthMetricsCallback, EfficiencyCallback
from mvsmamba.training.callbacks import preemption
from mvsmamba.utils import host_memory

log = logging.getLogger(__name__)

#: errors caused by what the user gave (paths, files, sizes, values): reported as one line, without a traceback
INPUT_ERRORS = (MVSDataError, CheckpointError)

#: exit status of a run stopped by SIGTERM/SIGUSR1 (or Ctrl-C) after saving its checkpoint: 128 + the signal
PREEMPTED_EXIT_STATUS = 143
INTERRUPTED_EXIT_STATUS = 130

#: what to do about an OSError, by errno
_OS_ERROR_HINTS = {
    errno.EACCES: "choose a folder you can write (e.g. paths.log_dir=... or eval.output_dir=...)",
    errno.EPERM: "choose a folder you can write (e.g. paths.log_dir=... or eval.output_dir=...)",
    errno.EROFS: "the file system is read-only; choose another folder (e.g. paths.log_dir=...)",
    errno.ENOSPC: "free some space there, or write elsewhere (paths.log_dir=..., eval.output_dir=...)",
    errno.EDQUOT: "your disk quota is used up; free some space or write elsewhere (paths.log_dir=...)",
}


def describe_os_error(error: OSError) -> str:
    """'No space left on device: <path> (free some space there, ...)' for an OSError with a file name."""
    if error.filename is None:
        return str(error)
    hint = _OS_ERROR_HINTS.get(error.errno)
    return f"{error.strerror or error}: {error.filename}" + (f" ({hint})" if hint else "")


def _missing_value_message(cfg: DictConfig, key: str) -> str:
    entry = "eval.py" if cfg.get("task_name") == "eval" else "train.py"
    if key == "data.root":
        choice = HydraConfig.get().runtime.choices.get("data") if HydraConfig.initialized() else None
        layout = "its data set's folder"
        try:
            layout = getattr(hydra.utils.get_class(cfg.data.dataset["_target_"]), "LAYOUT", layout)
        except Exception:  # noqa: BLE001 - a hint only
            pass
        return (f"data.root is not set: it must be {layout}; e.g. python src/{entry} data={choice or '...'} "
                f"data.root=/path/to/it")
    if key == "ckpt_path":
        return ("ckpt_path is not set: the checkpoint to evaluate, e.g. "
                "ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt (it rebuilds its own network), or "
                "ckpt_path=null (an untrained network)")
    return f"{key} is not set (??? in the config): give it on the command line, e.g. python src/{entry} {key}=..."


def check_mandatory(cfg: DictConfig) -> None:
    """Every mandatory value (``???``) is set, else one line naming the first key and what to put there."""
    missing = sorted(k for k in OmegaConf.missing_keys(cfg) if not k.startswith("hydra"))
    if missing:
        raise MVSDataError(_missing_value_message(cfg, missing[0]))


def _users_error(error: BaseException) -> BaseException | None:
    """The user's error behind ``error`` (Hydra wraps what a constructor raises in an InstantiationException), or
    None when it is a bug."""
    while isinstance(error, InstantiationException) and error.__cause__ is not None:
        error = error.__cause__
    return error if isinstance(error, (*INPUT_ERRORS, OSError)) else None


def _in_sweep() -> bool:
    return launch_mode() == "MULTIRUN"


def record_failure(cfg: DictConfig, error: str) -> None:
    """A failed sweep job's ``results.json`` (``failed``, ``error``), so the report shows its row as failed."""
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    record = {"task": cfg.get("task_name"), "overrides": overrides, "choices": _choices(), "seed": cfg.get("seed"),
              "failed": True, "error": error}
    try:
        path = Path(cfg.paths.output_dir) / "results.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=2, default=str))
    except OSError as problem:  # the summary at the sweep's end still lists the job (it has no results.json)
        log.error("could not record the failure: %s", describe_os_error(problem))


def run(task: Callable[[DictConfig], Any], cfg: DictConfig) -> Any:
    """Run an entry point's task; bad input ends the process with a one-line message and exit status 1, a stop
    signal (checkpoint saved by :class:`~mvsmamba.training.callbacks.PreemptionCheckpoint`) with 143 (130 for
    Ctrl-C). In a sweep, a job that fails records why in its ``results.json`` and returns None, so the sweep goes
    on to its other jobs (:class:`~mvsmamba.training.hydra_callbacks.SweepSummary` lists the failures at the end)."""
    if not _in_sweep():
        return _run(task, cfg)
    try:
        return _run(task, cfg)
    except SystemExit as stop:
        if stop.code in (None, 0, PREEMPTED_EXIT_STATUS, INTERRUPTED_EXIT_STATUS):
            raise
        message = str(stop.code).removeprefix("error: ")
    except Exception as error:  # noqa: BLE001 - a bug in one job must not stop the sweep's other jobs
        log.exception("job failed")
        message = f"{type(error).__name__}: {error}"
    log.error("job failed: %s", message)
    record_failure(cfg, message)
    return None


def _run(task: Callable[[DictConfig], Any], cfg: DictConfig) -> Any:
    from mvsmamba.utils.threads import configure_threads

    try:
        check_mandatory(cfg)
        extras.apply(cfg)
        try:
            configure_threads(cfg, HydraConfig.get().launcher if _in_sweep() else None)
        except ValueError as error:
            raise MVSDataError(str(error)) from None
        host_memory.configure(cfg)
        return task(cfg)
    except (*INPUT_ERRORS, OSError, InstantiationException) as error:
        cause = _users_error(error)
        if cause is None:
            raise
        raise SystemExit(f"error: {describe_os_error(cause) if isinstance(cause, OSError) else cause}") from None
    except SIGTERMException:
        interrupted = preemption.stop_signal() == "SIGINT"
        log.warning("run stopped by %s; resume it with ckpt_path=last", "Ctrl-C" if interrupted else "a signal")
        raise SystemExit(INTERRUPTED_EXIT_STATUS if interrupted else PREEMPTED_EXIT_STATUS) from None


def _instantiate_dict(cfg: DictConfig | None) -> list[Any]:
    """Instantiate every entry of a group like callbacks/logger that holds named ``_target_`` nodes."""
    if not cfg:
        return []
    return [hydra.utils.instantiate(node) for node in cfg.values() if node is not None and "_target_" in node]


def _choices() -> dict[str, str]:
    if not HydraConfig.initialized():
        return {}
    return {k: v for k, v in HydraConfig.get().runtime.choices.items() if not k.startswith("hydra")}


def build(cfg: DictConfig, run: dict | None = None) -> tuple[L.LightningDataModule, L.LightningModule, L.Trainer]:
    """Data module, LightningModule and Trainer from a config composed from conf/train.yaml or conf/eval.yaml; the
    module records the network and ``run`` (default: this run's record) in every checkpoint it saves."""
    L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    model = hydra.utils.instantiate(cfg.model)
    model.record = make_record(cfg, run if run is not None else run_record(cfg), _choices())
    callbacks = _instantiate_dict(cfg.get("callbacks"))
    loggers = _instantiate_dict(cfg.get("logger"))
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    return datamodule, model, trainer


def _callback_results(trainer: L.Trainer, kind: type, attribute: str = "results") -> dict:
    return dict(next((getattr(c, attribute) for c in trainer.callbacks if isinstance(c, kind)), {}))


def _depth_metrics(trainer: L.Trainer) -> dict[str, dict[str, float]]:
    return _callback_results(trainer, DepthMetricsCallback)


def _scene_results(trainer: L.Trainer) -> dict[str, dict[str, float]]:
    return _callback_results(trainer, DepthMetricsCallback, "scenes")


#: columns of a metrics table that count things (printed without decimals)
COUNT_COLUMNS = ("views", "pixels")


def print_metrics(results: dict[str, dict[str, float]], title: str, row: str = "split") -> None:
    """A table of depth metrics per split, or per ``row`` (MAE/RMSE mm, precision %)."""
    if not results:
        return
    names = list(next(iter(results.values())))
    table = Table(title=title)
    table.add_column(row)
    for name in names:
        table.add_column(name.replace("_", " "), justify="right")
    for split, values in results.items():
        table.add_row(split, *(f"{values.get(n, float('nan')):{'.0f' if n in COUNT_COLUMNS else '.3f'}}"
                               for n in names))
    console = Console()
    if not console.is_terminal:  # a log file has no width: print every digit and scene name, never "12.3…"
        wanted = console.measure(table, options=console.options.update_width(1000)).maximum
        console = Console(width=max(console.width, wanted))
    console.print(table)


def print_scene_metrics(scenes: dict[str, dict[str, float]]) -> None:
    """The per-scene table, when there are several scenes (one scene's figures are the split's)."""
    if len(scenes) > 1:
        print_metrics(scenes, "depth metrics per scene", row="scene")


def write_results(cfg: DictConfig, results: dict, n_params: int, efficiency: dict | None = None,
                  **extra: Any) -> Path:
    """``results.json`` in the run's output folder: the overrides that define the run, its size and its metrics
    (what :mod:`mvsmamba.tools.report` reads back from a multirun)."""
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    import torch

    record = {"task": cfg.get("task_name"), "overrides": overrides, "choices": _choices(),
              "seed": cfg.get("seed"), "params": n_params, "metrics": results, "efficiency": efficiency or {},
              "cpu_threads": torch.get_num_threads(), **extra}
    path = Path(cfg.paths.output_dir) / "results.json"
    _write_json(path, record)
    return path


def _write_json(path: Path, record: dict) -> None:
    """Atomically (the report never reads half a file), and a full disk's error names ``path``."""
    from mvsmamba.utils.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=2, default=str))


def _start_run(cfg: DictConfig) -> dict:
    """Create the output folder and write ``run_info.json``; returns the run's record."""
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    record = run_record(cfg)
    _write_json(output_dir / "run_info.json", record)
    return record


def resolve_checkpoint(cfg: DictConfig, run: dict | None = None) -> str | None:
    """``ckpt_path=last``: the newest ``last.ckpt`` written by a run of this experiment (see
    :mod:`mvsmamba.checkpoints.resume`); other values pass through."""
    path = cfg.get("ckpt_path")
    if path != "last":
        return path
    return str(find_resume_checkpoint(cfg.paths.log_dir, cfg.task_name, run or run_record(cfg)))


def shipped_checkpoint(path: Any) -> Any:
    """``pretrained`` names the checkpoint shipped in the package (:mod:`mvsmamba.pretrained`), checked against its
    sidecar; other paths pass."""
    if str(path) != "pretrained":
        return path
    from mvsmamba.pretrained import recorded_checkpoint

    return str(recorded_checkpoint())


def starting_point(cfg: DictConfig, model: L.LightningModule, ckpt_path: str | None) -> None:
    """Check the checkpoint a run resumes (``ckpt_path``), or load the weights it starts from (``init_from``),
    against the run's own network, and record which in the module's record."""
    from mvsmamba.checkpoints import check_resumable, load_checkpoint_weights, read_checkpoint

    if ckpt_path is not None:  # checked here (digest included); Lightning reads the file again to resume it
        theirs = check_resumable(ckpt_path, model.net, network_config(cfg))
        model.record["run"]["resumed_from"] = str(ckpt_path)
        log.info("resuming %s (written by %s)", ckpt_path, (theirs.get("run") or {}).get("output_dir", "an older run"))
    elif cfg.get("init_from"):
        init_from = shipped_checkpoint(cfg.init_from)
        checkpoint = read_checkpoint(init_from, allow_pickle=True)  # read (and its digest checked) once
        check_resumable(init_from, model.net, network_config(cfg), needs_training_state=False, checkpoint=checkpoint)
        load_checkpoint_weights(model, checkpoint, origin=str(init_from))
        model.record["run"]["initialised_from"] = str(init_from)
        log.info("starting from the weights of %s (fresh optimizer and schedule)", init_from)


def _check_views(n_views: Any) -> None:
    if isinstance(n_views, bool) or not isinstance(n_views, int) or n_views < 2:
        raise MVSDataError(f"test_views must list view counts >= 2 (a reference and a source), got {n_views!r}")


def train(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Fit (validating every epoch), then evaluate the final weights on the test scans when cfg.test."""
    run = _start_run(cfg)
    ckpt_path = resolve_checkpoint(cfg, run)
    datamodule, model, trainer = build(cfg, run)
    n_params = sum(p.numel() for p in model.net.parameters())
    log.info("network: %s parameters", f"{n_params:,}")
    starting_point(cfg, model, ckpt_path)
    trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    # the fit's wall time, summed over the runs this one resumes (the efficiency callback keeps the clock)
    clock = next((c for c in trainer.callbacks if isinstance(c, EfficiencyCallback)), None)
    per_view_count, scenes = {}, {}
    if cfg.get("test") and cfg.get("test_views"):  # the views table: one trained model, several test-view counts
        for n_views in cfg.test_views:
            _check_views(n_views)
            datamodule.eval_n_views = int(n_views)
            datamodule.datasets.pop("test", None)
            trainer.test(model, datamodule=datamodule, verbose=False)
            per_view_count[f"test@{int(n_views)}"] = dict(_depth_metrics(trainer)["test"])
            scenes[f"test@{int(n_views)}"] = _scene_results(trainer)
    elif cfg.get("test"):
        trainer.test(model, datamodule=datamodule, verbose=False)
        scenes["test"] = _scene_results(trainer)
    results = dict(_depth_metrics(trainer))
    if per_view_count:
        results.pop("test", None)
        results.update(per_view_count)
    if trainer.is_global_zero:  # under DDP every rank gets here; one prints and writes
        print_metrics(results, f"depth metrics ({n_params:,} parameters)")
        write_results(cfg, results, n_params, _callback_results(trainer, EfficiencyCallback),
                      scenes={split: values for split, values in scenes.items() if values},
                      sparsification=_callback_results(trainer, DepthMetricsCallback, "sparsification"),
                      skipped_steps=model.skipped_steps,
                      # training samples left out: by the file check before the first step, and while training
                      bad_samples=datamodule.file_check.get("left_out", {}).get("train", 0) + model.bad_samples,
                      data_check=datamodule.file_check or None,
                      input=(model.record or {}).get("input"),
                      run={"git_commit": run.get("git_commit"), "git_dirty": run.get("git_dirty"),
                           "devices": run.get("devices"), "epochs": trainer.current_epoch,
                           "steps": trainer.global_step,
                           "fit_time_s": round(clock.fit_seconds(), 1) if clock is not None else None,
                           "resumed_from": str(ckpt_path) if ckpt_path else None,
                           "test_views": [int(v) for v in cfg.get("test_views") or []] or None,
                           "eval_n_views": datamodule.eval_n_views})
    return results


def optimized_value(results: dict[str, dict[str, float]] | None, name: str | None) -> float | None:
    """The metric a hyper-parameter search optimises (``optimized_metric``, e.g. ``val/mae``) from a run's
    results; None without a name or for a failed run. A name the run did not measure is an error listing those
    it did."""
    if not name or results is None:
        return None
    split, _, metric = str(name).partition("/")
    if metric not in results.get(split, {}):
        measured = ", ".join(f"{s}/{m}" for s, values in results.items() for m in values) or "none"
        raise MVSDataError(f"optimized_metric={name} was not measured by this run (measured: {measured})")
    return float(results[split][metric])


# ------------------------------------------------------------------------------------------------- evaluation

def _test_dataset(datamodule) -> Any:
    datamodule.prepare_data()  # a generated set is generated before anything reads it
    datamodule.setup("test")
    dataset = datamodule.datasets["test"]
    return getattr(dataset, "dataset", dataset)


def _fusion_for(cfg: DictConfig, scan: str) -> Any:
    """The configured fusion; a per-scene config (``scene: auto``, Tanks) takes the scan's folder name."""
    node = cfg.fusion
    if node.get("scene") == "auto":
        return hydra.utils.instantiate(node, scene=Path(scan).name)
    return hydra.utils.instantiate(node)


def _empty_fusion_hint(fusion: Any, pair_file: Path) -> str:
    """What to change when a fusion kept no point: the setting of the fewest agreeing sources (``fusion.min_sources``)
    where no view has that many sources (a handful of photos), else the confidence threshold."""
    from mvsmamba.data.io import read_pair_file
    from mvsmamba.fusion.consistency import ConsistencyFusion

    rule = fusion.fewest_sources() if isinstance(fusion, ConsistencyFusion) else None
    most = max((len(sources) for _, sources in read_pair_file(pair_file)), default=0) if pair_file.is_file() else None
    if rule is not None and most is not None and most < rule[1]:
        setting, needed = rule
        return (f"no view has more than {most} sources, fewer than fusion.{setting}={needed}: pass "
                f"fusion.{setting}={most} (or fewer)")
    return "lower fusion.confidence_threshold, or check the predictions"


def fuse_predictions(cfg: DictConfig, predictions: Path, points: Path, scans: list[str]) -> dict[str, dict]:
    """Fuse every scan's prediction folder into ``points/{scan}.ply`` (+ ``.json`` sidecar with the settings). A
    scan whose fusion keeps no point leaves no PLY: its record says so (``points`` 0, ``ply`` None)."""
    import torch
    from rich.progress import track

    from mvsmamba.fusion import fuse_scan

    device = "cuda" if torch.cuda.is_available() else "cpu"
    records = {}
    for scan in track(scans, description="fusing scans", disable=len(scans) < 2):
        fusion = _fusion_for(cfg, scan)
        ply = points / f"{scan}.ply"
        record = fuse_scan(predictions / scan, fusion, ply, device=device)
        if record["points"] == 0:
            for path in (ply, ply.with_suffix(".json")):  # an empty cloud must not look like a result
                path.unlink(missing_ok=True)
            record = {**record, "ply": None}
            log.warning("fusion of %s kept no point: %s removed everything (%s); no PLY written", scan,
                        fusion.settings(), _empty_fusion_hint(fusion, predictions / scan / "pair.txt"))
        else:
            log.info("%s: %s points (%s fusion)", scan, f"{record['points']:,}", fusion.method)
        records[scan] = record
    return records


def point_cloud_metrics(cfg: DictConfig, points: Path, scans: list[str]) -> dict[str, dict]:
    """DTU accuracy/completeness (mm) when ``eval.dtu_gt_dir`` is set, Tanks-and-Temples P/R/F (%) when
    ``eval.tanks_gt_dir`` is; per scan and mean, each with the fusion settings that produced it."""
    results: dict[str, dict] = {}
    if not scans:
        return results
    if cfg.eval.get("dtu_gt_dir"):
        from mvsmamba.evaluation.dtu import evaluate_scans

        rows = evaluate_scans(points, cfg.eval.dtu_gt_dir, scans,
                              output=points / "dtu_eval.csv")
        results["dtu"] = {r["scan"]: {k: r[k] for k in ("acc", "comp", "overall", "points", "fusion")} for r in rows}
    if cfg.eval.get("tanks_gt_dir"):
        from mvsmamba.evaluation.tanks import evaluate_scene

        results["tanks"] = {scan: {k: v for k, v in evaluate_scene(points / f"{scan}.ply", cfg.eval.tanks_gt_dir,
                                                                  Path(scan).name).items()
                                   if k in ("precision", "recall", "fscore", "tau", "fusion")} for scan in scans}
    return results


def _default_choice(group: str) -> str | None:
    """The option of ``group`` the entry point's own config file chooses (eval.yaml: ``data: synthetic``)."""
    hydra_cfg = HydraConfig.get()
    source = next((s for s in hydra_cfg.runtime.config_sources if s.provider == "main" and s.schema == "file"), None)
    path = Path(source.path) / f"{hydra_cfg.job.config_name}.yaml" if source is not None else None
    if path is None or not path.is_file():
        return None
    defaults = OmegaConf.load(path).get("defaults") or []
    return next((entry[group] for entry in defaults if OmegaConf.is_dict(entry) and group in entry), None)


def _compose(overrides: list[str]) -> DictConfig:
    """The entry point's config composed again with ``overrides`` (its hydra node included)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    name = HydraConfig.get().job.config_name
    if GlobalHydra.instance().is_initialized():
        return compose(config_name=name, overrides=overrides, return_hydra_config=True)
    source = next(s for s in HydraConfig.get().runtime.config_sources if s.provider == "main")
    with initialize_config_dir(config_dir=source.path, version_base="1.3"):  # a config composed outside an app
        return compose(config_name=name, overrides=overrides, return_hydra_config=True)


def choose_data(cfg: DictConfig, record: dict, origin: str) -> str:
    """Evaluate on the data ``origin`` was trained on (its data group, and the data options it ran with) unless
    this run chose one (``data=``, or a config that sets it: ``debug=tiny``, ``experiment=...``); the keys given
    on the command line (``data.root=...``) apply to the recorded data. Returns where the data comes from, for the
    log line and results.json."""
    choice, options = recorded_data(record)
    chosen = HydraConfig.get().runtime.choices.get("data") if HydraConfig.initialized() else None
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    keys = [key for key in map(override_key, overrides) if key]  # 'data', 'data.root', ...
    if choice is None or chosen is None or "data" in keys or chosen != _default_choice("data"):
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
        raise MVSDataError(_missing_value_message(cfg, missing[0]))
    return f"{choice} ({source})"


def _load_for_evaluation(cfg: DictConfig) -> tuple[str | None, dict | None, str | None]:
    """The checkpoint to evaluate (path, its contents when native, and where the data comes from: see
    :func:`choose_data`); a native checkpoint's recorded network replaces the configured one in ``cfg`` (explicit
    overrides that contradict it are an error), and its recorded data the default data."""
    from mvsmamba.checkpoints import read_checkpoint

    ckpt_path = cfg.get("ckpt_path")
    if ckpt_path == "last":
        raise CheckpointError("ckpt_path=last resumes a training run of the same experiment; eval.py takes the "
                              "checkpoint file to evaluate (e.g. logs/train/runs/<run>/checkpoints/last.ckpt)")
    if ckpt_path is None:
        return None, None, None
    if cfg.get("ckpt_format", "native") != "native":
        return ckpt_path, None, choose_data(cfg, {}, str(ckpt_path))
    ckpt_path = shipped_checkpoint(ckpt_path)
    checkpoint = read_checkpoint(ckpt_path, allow_pickle=True)
    record = dict(checkpoint.get(RECORD_KEY) or {})
    network = network_of(checkpoint)
    if network is None:
        log.warning("%s records no network (an older checkpoint): building the configured one", ckpt_path)
        return ckpt_path, checkpoint, choose_data(cfg, record, str(ckpt_path))
    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    apply_to_config(cfg, network, overrides, str(ckpt_path), record.get("choices"))
    data = choose_data(cfg, record, str(ckpt_path))
    trained = record.get("input") or {}
    eval_views = cfg.data.get("eval_n_views") or cfg.data.get("n_views")
    log.info("built the network %s records: %s%s", ckpt_path, describe_network(network, record.get("choices")),
             f", trained on {trained['n_views']} views at {trained['height']}x{trained['width']}" if trained else "")
    if trained and eval_views and int(eval_views) != int(trained["n_views"]):
        log.warning("evaluating with %d views; %s was trained with %d", int(eval_views), ckpt_path,
                    int(trained["n_views"]))
    return ckpt_path, checkpoint, data


def _producer(cfg: DictConfig, model: L.LightningModule) -> dict[str, Any]:
    """What decides the maps an evaluation writes: the weights, the network, the test data and its options."""
    from mvsmamba.training.callbacks.predictions import weights_digest

    data = OmegaConf.to_container(cfg.data, resolve=True)
    # what only training reads (the data seed drives training draws: test samples are deterministic)
    for key in ("batch_size", "eval_batch_size", "num_workers", "train_scans", "val_scans", "train_options",
                "train_samples_per_epoch", "skip_bad_samples", "check_files", "seed"):
        data.pop(key, None)
    # where a photo folder's SfM model is cached and how many threads made it: not what the views show
    options = data.get("options") or {}
    options.pop("fallback_cache_dir", None)
    (options.get("sfm") or {}).pop("num_threads", None)
    return {"weights": weights_digest(model.net), "network": network_config(cfg), "data": data,
            "checkpoint_format": cfg.get("ckpt_format", "native")}


def _write_predictions(cfg: DictConfig, datamodule, model, trainer, predictions: Path,
                       thresholds) -> tuple[dict, list[str], dict]:
    """Test into ``predictions`` (views of the same producer reused); metrics over every view's record: the
    split's, the scans tested, and the metrics per scan."""
    from torch.utils.data import Subset

    from mvsmamba.metrics import metrics_from_views, scene_metrics
    from mvsmamba.training.callbacks.predictions import (PredictionWriter, claim_output_dir, is_written,
                                                         views_records, write_scan_pairs)

    overwrite = bool(cfg.eval.get("overwrite", False))
    producer = claim_output_dir(predictions, _producer(cfg, model), overwrite)
    png = bool(cfg.eval.get("png", True))
    trainer.callbacks.append(PredictionWriter(predictions, png=png, producer=producer, thresholds=thresholds))
    for callback in trainer.callbacks:  # the per-scene figures come from the views' records, reused ones included
        if isinstance(callback, DepthMetricsCallback):
            callback.per_scene = False
    dataset = _test_dataset(datamodule)
    keys = [dataset.sample_key(i) for i in range(len(dataset))]
    keep = [i for i, (scan, ref) in enumerate(keys)
            if overwrite or not is_written(predictions / scan, ref, producer, png)]
    if len(keep) < len(keys):
        log.info("%d of %d views already written under %s by this producer (eval.overwrite=true redoes them)",
                 len(keys) - len(keep), len(keys), predictions)
        datamodule.datasets["test"] = Subset(dataset, keep)
    if keep:
        trainer.test(model, datamodule=datamodule, verbose=False)
    results = dict(_depth_metrics(trainer))
    records, missing = views_records(predictions, keys, producer)
    if missing:  # trainer.limit_test_batches, or views that failed
        log.warning("%d of %d views of the test split are not written (e.g. %s/%08d): the metrics cover the other "
                    "%d", len(missing), len(keys), *missing[0], len(records))
    view_metrics = metrics_from_views(records, thresholds)
    if view_metrics:
        results["test"] = view_metrics  # over every view written for the split, reused or computed now
    absent = set(missing)
    scenes = scene_metrics(zip((scan for scan, ref in keys if (scan, ref) not in absent), records), thresholds)
    scans = list(dict.fromkeys(scan for scan, _ in keys))
    for scan in scans:
        write_scan_pairs(predictions / scan, dataset.scan_pairs(scan), producer)
    return results, scans, scenes


def evaluate(cfg: DictConfig) -> dict[str, dict[str, float]]:
    """Test a checkpoint on the data set's test scans: depth metrics where there is ground truth, depth and
    confidence maps (``eval.outputs``), fused point clouds (``eval.fuse``) and their DTU / Tanks scores.

    With outputs written, the views an earlier evaluation of the same producer (weights, network, data options)
    wrote into ``eval.output_dir`` are reused, and the depth metrics are computed from every view's record, so a
    resumed evaluation reports the same numbers as an uninterrupted one. A folder of another producer is an error
    (``eval.overwrite=true`` redoes every view there)."""
    from mvsmamba.checkpoints import load_checkpoint_weights
    from mvsmamba.utils.locks import FolderBusyError, acquire

    ckpt_path, checkpoint, data = _load_for_evaluation(cfg)
    run = _start_run(cfg)  # after the checkpoint chose the network and the data: run_info.json records those
    datamodule, model, trainer = build(cfg, run)
    if ckpt_path is not None:
        load_checkpoint_weights(model, checkpoint if checkpoint is not None else ckpt_path,
                                cfg.get("ckpt_format", "native"), origin=str(ckpt_path))
    else:
        log.warning("ckpt_path=null: evaluating an untrained network")
    output_dir = Path(cfg.eval.get("output_dir") or cfg.paths.output_dir)
    record: dict[str, Any] = {"checkpoint": ckpt_path, "ckpt_format": cfg.get("ckpt_format", "native"),
                              "data": data}
    if cfg.eval.get("adapt", {}).get("steps", 0) > 0:  # to the test scenes' own images, no labels (docs/pretrained.md)
        from mvsmamba.training.adaptation import adapt_for_evaluation
        record["adaptation"] = adapt_for_evaluation(model, datamodule, cfg.eval.adapt, cfg.get("seed", 0))
    thresholds = next((c.thresholds for c in trainer.callbacks if isinstance(c, DepthMetricsCallback)), (1, 2, 4))
    if not cfg.eval.get("outputs", True):
        trainer.test(model, datamodule=datamodule, verbose=False)
        results = dict(_depth_metrics(trainer))
        scenes = _scene_results(trainer)
        print_metrics(results, "depth metrics")
    else:
        predictions = output_dir / "predictions"
        try:
            lock = acquire(predictions, shared=False, wait=False)  # one evaluation writes a folder at a time
        except FolderBusyError as error:
            raise MVSDataError(f"{error}: another evaluation is writing there; wait for it or use another "
                               "eval.output_dir") from None
        with contextlib.closing(lock):
            results, scans, scenes = _write_predictions(cfg, datamodule, model, trainer, predictions, thresholds)
        print_metrics(results, "depth metrics")
        record["predictions"] = str(predictions)
        if cfg.eval.get("fuse", True):
            from mvsmamba.training.loggers import log_point_cloud

            fused = fuse_predictions(cfg, predictions, output_dir / "points", scans)
            for scan, r in fused.items():  # 3D objects for the loggers that show them (wandb, tensorboard)
                if r["ply"] is not None:
                    log_point_cloud(trainer.loggers, r["ply"], f"points/{scan}")
            record["fusion"] = {scan: {k: r[k] for k in ("ply", "points", "fusion")} for scan, r in fused.items()}
            record["point_clouds"] = point_cloud_metrics(cfg, output_dir / "points",
                                                         [s for s, r in fused.items() if r["points"]])
    from mvsmamba.photos.report import after_evaluation  # data=photos: index, pictures, summary (else nothing)
    record.update(after_evaluation(datamodule, trainer, output_dir, record))
    print_scene_metrics(scenes)
    n_params = sum(p.numel() for p in model.net.parameters())
    write_results(cfg, results, n_params, _callback_results(trainer, EfficiencyCallback),
                  scenes={"test": scenes} if scenes else {},
                  sparsification=_callback_results(trainer, DepthMetricsCallback, "sparsification"), **record)
    return results
