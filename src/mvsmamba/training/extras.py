"""What every run does before its task (``extras`` in conf/train.yaml and conf/eval.yaml, as in the
lightning-hydra-template): silence the warnings that are not the user's business (Lightning's advertisements
always), warn when a sweep has no tags, print the resolved config as a tree (and keep it as ``config_tree.log`` in
the run's folder)."""
from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.syntax import Syntax
from rich.tree import Tree

from mvsmamba.runs import launch_mode

log = logging.getLogger(__name__)

#: warnings of the libraries that say nothing about the user's run: (message regex, category, why)
KNOWN_WARNINGS: tuple[tuple[str, type[Warning], str], ...] = (
    (r".*isinstance\(treespec, LeafSpec\)", Warning, "Lightning's own use of a deprecated torch API"),
    (r".*smaller than the logging interval", Warning, "short debug epochs; the CSV logger still logs every epoch"),
    (r".*does not have many workers", Warning, "data.num_workers=0 is the CPU default on purpose"),
    (r".*torch.utils._pytree._register_pytree_node", Warning, "a library's use of a deprecated torch API"),
    (r".*The dirpath has changed from", Warning, "a resumed run saves its checkpoints in its own new folder"),
)

#: Lightning's info lines that are advertisements or internal steps, not information about the run: left out of
#: every run, extras.ignore_warnings=false (the debug configs) included
KNOWN_INFO_LINES: tuple[str, ...] = ("💡 Tip:", "Loading `train_dataloader` to estimate number of stepping batches")

_RANK_ZERO_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")


def _quiet_line(record: logging.LogRecord) -> bool:
    return not str(record.getMessage()).startswith(KNOWN_INFO_LINES)


def ignore_known_warnings() -> None:
    """Filter :data:`KNOWN_WARNINGS` and :data:`KNOWN_INFO_LINES` for the rest of the process."""
    for message, category, _why in KNOWN_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
    leave_out_known_info_lines()


def leave_out_known_info_lines() -> None:
    """Filter :data:`KNOWN_INFO_LINES` out of Lightning's messages for the rest of the process."""
    for name in _RANK_ZERO_LOGGERS:
        logger = logging.getLogger(name)
        if _quiet_line not in logger.filters:
            logger.addFilter(_quiet_line)


def config_tree(cfg: DictConfig) -> str:
    """The resolved config as an indented tree of its top-level groups, in the order train.yaml lists them."""
    tree = Tree("config", guide_style="dim")
    resolved = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    scalars = {k: v for k, v in resolved.items() if not isinstance(v, dict)}
    groups = {k: v for k, v in resolved.items() if isinstance(v, dict)}
    for name, value in ([("run", scalars)] if scalars else []) + list(groups.items()):  # top-level values first
        text = OmegaConf.to_yaml(OmegaConf.create(value)).rstrip()
        tree.add(name).add(Syntax(text, "yaml", theme="ansi_dark", background_color="default"))
    console = Console(width=120, force_terminal=False, color_system=None)
    with console.capture() as captured:
        console.print(tree)
    return captured.get()


def apply(cfg: DictConfig) -> None:
    """Apply ``cfg.extras``: ``ignore_warnings``, ``enforce_tags`` (a sweep without ``tags`` is warned about),
    ``print_config`` (the resolved config as a tree on the console and in ``<output_dir>/config_tree.log``)."""
    extras = cfg.get("extras") or {}
    leave_out_known_info_lines()  # advertisements, whatever ignore_warnings says
    if extras.get("ignore_warnings"):
        ignore_known_warnings()
    if extras.get("enforce_tags") and not cfg.get("tags"):
        if launch_mode() == "MULTIRUN":
            log.warning("this sweep has no tags: give some (tags=[lr,adam]) so its runs can be found in the loggers")
    if extras.get("print_config") and os.environ.get("LOCAL_RANK", "0") == "0":  # not again in DDP's children
        text = config_tree(cfg)
        print(text, end="", flush=True)
        folder = Path(cfg.paths.output_dir)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "config_tree.log").write_text(text)
