"""``python src/train.py --help`` in well under two seconds: Hydra's own help lists the options of all its config
groups (Hydra's and ours, 123) by composing each, a second and more of start-up for a page the user reads in one
look. This one prints the same page from the config folder and one composition: the groups of ``conf/`` (outside
``hydra/``) with their options, and the config the overrides on the command line compose. Any other flag, or a
composition that fails, goes to Hydra as before (``--hydra-help`` for Hydra's own options)."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

HELP_FLAGS = ("--help", "-h")


def config_groups(conf_dir: Path) -> dict[str, list[str]]:
    """{group: its options}, nested groups as ``experiment/ablation``, Hydra's (``hydra/...``) left out."""
    groups = {}
    for folder in sorted(p for p in conf_dir.rglob("*") if p.is_dir()):
        name = folder.relative_to(conf_dir).as_posix()
        options = sorted(p.stem for p in folder.glob("*.yaml"))
        if options and name.split("/")[0] != "hydra":
            groups[name] = options
    return groups


def help_page(script: str, overrides: Sequence[str], conf_dir: Path) -> str:
    """The page Hydra's default help template prints: header, the groups, the composed config (unresolved)."""
    with initialize_config_dir(version_base="1.3", config_dir=str(conf_dir), job_name=script):
        cfg = compose(config_name=script, overrides=list(overrides))
    groups = "\n".join(f"{group}: {', '.join(options)}" for group, options in config_groups(conf_dir).items())
    return (f"{script} is powered by Hydra.\n\n== Configuration groups ==\nCompose your configuration from those "
            f"groups (group=option)\n\n{groups}\n\n\n== Config ==\nOverride anything in the config (foo.bar=value)"
            f"\n\n{OmegaConf.to_yaml(cfg)}\n\nPowered by Hydra (https://hydra.cc)\nUse --hydra-help to view Hydra "
            "specific help\n\n")


def print_help_if_asked(script: str, argv: Sequence[str], conf_dir: Path) -> bool:
    """Print :func:`help_page` of ``conf_dir/<script>.yaml`` and return True when ``argv`` (without the program)
    is overrides and ``--help`` only; otherwise (no --help, other flags, an override that does not compose) False:
    Hydra takes over."""
    flags = [a for a in argv if a.startswith("-")]
    if not flags or any(flag not in HELP_FLAGS for flag in flags):
        return False
    try:
        page = help_page(script, [a for a in argv if not a.startswith("-")], Path(conf_dir))
    except Exception:  # noqa: BLE001 - Hydra's own --help then says what is wrong with the overrides
        return False
    print(page)
    return True
