"""Fuse one scan folder of depth maps (the layout eval.py writes) into a coloured PLY with a JSON sidecar, with any
``fusion=`` config of conf/fusion/ and any of its settings changed: ``mvsmamba-fuse --scan-dir <predictions>/scan1
--fusion colmap --override confidence_threshold=0.3 --override min_sources=3 --output scan1.ply`` (or ``python -m
mvsmamba.tools.fuse``).

Every setting of a fusion config is an ``--override`` key, as ``fusion.<key>=`` is for eval.py: for the standard
filter ``confidence_threshold``, ``min_sources``, ``max_dist``, ``max_relative_diff``; for the dynamic ones
``confidence_threshold``, ``first_level``, ``end_level``, ``dist_base``, ``diff_base``, ``diff_growth``,
``relative_diff``, ``keep_reference_above``; for both ``confidence`` (which confidence maps the filter reads:
``final``, ``stage_product``, ``ranking``) and ``source_chunk``. An unknown key is an error that names it."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Sequence

#: the repository's config folder (the checkout this package is installed from)
CONF_DIR = Path(__file__).resolve().parents[3] / "conf"


def fusion_options(conf_dir: Path = CONF_DIR) -> list[str]:
    """The ``fusion=`` options: the names of conf/fusion/*.yaml."""
    return sorted(p.stem for p in (Path(conf_dir) / "fusion").glob("*.yaml"))


def build_fusion(name: str, scene: str | None = None, scan_dir: Path | None = None, conf_dir: Path = CONF_DIR,
                 overrides: Sequence[str] = (), checkpoint_threshold: float | None = None) -> Any:
    """The fusion ``fusion=<name>`` builds (by its ``_target_``), exactly as eval.py builds it, with ``overrides``
    (``KEY=VALUE`` of the config's settings; ValueError for an unknown key); a per-scene config takes ``scene``
    (``scene: auto``: the scan folder's name). A ``confidence_threshold: checkpoint`` becomes
    ``checkpoint_threshold`` (None: the reference, 0.5 at 5 views)."""
    # start-up time: the command's --help loads none of this
    from hydra.errors import ConfigCompositionException
    import hydra
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    for override in overrides:
        if "=" not in override or override.startswith(("+", "~", "fusion.")):
            raise ValueError(f"--override {override!r}: give KEY=VALUE with KEY a setting of fusion={name}")
    try:
        with initialize_config_dir(config_dir=str(Path(conf_dir).resolve()), version_base="1.3"):
            node = compose(config_name=f"fusion/{name}", overrides=[f"fusion.{o}" for o in overrides]).fusion
    except ConfigCompositionException as error:
        keys = sorted(k for k in _settings(name, conf_dir) if k != "_target_")
        unknown = [o.split("=", 1)[0] for o in overrides if o.split("=", 1)[0] not in keys]
        what = f"no setting {', '.join(unknown)}" if unknown else f"no such value ({str(error).splitlines()[0]})"
        raise ValueError(f"fusion={name} has {what}; its settings: {', '.join(keys)}") from None
    finally:
        GlobalHydra.instance().clear()
    from mvsmamba.training.point_clouds import FROM_CHECKPOINT  # start-up time: after the arguments

    if node.get("confidence_threshold") == FROM_CHECKPOINT:
        from mvsmamba.models.confidence import RANKING_REFERENCE  # start-up time: after the arguments

        node.confidence_threshold = RANKING_REFERENCE[1] if checkpoint_threshold is None else checkpoint_threshold
    if "scene" not in node:
        if scene is not None:
            raise ValueError(f"fusion={name} has no per-scene settings; --scene is for dynamic_tanks and tanks")
        return hydra.utils.instantiate(node)
    if scene is None and node.scene == "auto" and scan_dir is not None:
        scene = Path(scan_dir).name
    return hydra.utils.instantiate(node, scene=scene) if scene is not None else hydra.utils.instantiate(node)


def _settings(name: str, conf_dir: Path) -> dict:
    """The settings of ``fusion=<name>`` as composed, without overrides."""
    # start-up time: the command's --help loads none of this
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(Path(conf_dir).resolve()), version_base="1.3"):
            return OmegaConf.to_container(compose(config_name=f"fusion/{name}").fusion)
    finally:
        GlobalHydra.instance().clear()


def main(argv: Sequence[str] | None = None) -> dict:
    options = fusion_options()
    parser = argparse.ArgumentParser(prog="mvsmamba-fuse", description=__doc__,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--scan-dir", required=True, type=Path,
                        help="folder with depth_est/ confidence/ cams/ images/ pair.txt (eval.py's predictions/<scan>)")
    parser.add_argument("--output", required=True, type=Path, help="the PLY to write (its .json sidecar beside it)")
    parser.add_argument("--fusion", choices=options, default="dynamic_dtu", metavar="NAME",
                        help=f"a fusion= option: {', '.join(options)}")
    parser.add_argument("--scene", default=None,
                        help="Tanks-and-Temples scene for --fusion dynamic_tanks (tanks: the scan folder's name)")
    parser.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                        help="change a setting of the fusion config (repeatable), e.g. confidence_threshold=0.3, "
                             "min_sources=3, confidence=ranking; the settings are listed above")
    parser.add_argument("--checkpoint", default=None,
                        help="for a fusion whose confidence_threshold is 'checkpoint' (colmap, photos): the "
                             "checkpoint, or 'pretrained', whose record holds the threshold per view count; none: "
                             "the reference, 0.5 at 5 views")
    parser.add_argument("--views", type=int, default=None,
                        help="the views each map was predicted with; none: what the prediction folder's "
                             "producer.json records")
    parser.add_argument("--device", default="auto",
                        help="where the geometric checks run: cpu, cuda, or auto (cuda where there is one)")
    args = parser.parse_args(argv)
    if not options:
        parser.error(f"no fusion configs under {CONF_DIR / 'fusion'}: run from a checkout of the repository")
    import torch  # start-up time: --help runs without torch, OpenCV and Hydra
    from hydra.errors import InstantiationException

    from mvsmamba.fusion import fuse_scan

    threshold = None
    if args.checkpoint is not None:
        threshold = _checkpoint_threshold(args.checkpoint, args.views, args.scan_dir, parser)
    try:
        fusion = build_fusion(args.fusion, args.scene, args.scan_dir, overrides=args.override,
                              checkpoint_threshold=threshold)
    except (ValueError, InstantiationException) as error:
        parser.error(str(error.__cause__ or error))
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    record = fuse_scan(args.scan_dir, fusion, args.output, device=device)
    print(f"{record['ply']}: {record['points']} points from {record['reference_views']} views "
          f"({record['fusion']['method']} fusion, {record['seconds']} s)")
    return record


def _checkpoint_threshold(checkpoint: str, views: int | None, scan_dir: Path, parser) -> float:
    """The threshold ``checkpoint``'s record holds for ``views`` (None: the prediction folder's producer record),
    chosen as eval.py chooses it (:func:`mvsmamba.training.point_clouds.checkpoint_threshold`)."""
    # start-up time: the command's --help loads none of this
    import json

    from mvsmamba.checkpoints import RECORD_KEY, read_checkpoint
    from mvsmamba.data.predictions import PRODUCER_FILE
    from mvsmamba.pretrained import checkpoint_path
    from mvsmamba.training.point_clouds import checkpoint_threshold

    if views is None:
        producer_file = Path(scan_dir).parent / PRODUCER_FILE
        try:
            data = json.loads(producer_file.read_text())["producer"]["data"]
            views = int(data.get("eval_n_views") or data["n_views"])
        except (OSError, KeyError, TypeError, ValueError):
            parser.error(f"--views: {producer_file} records no view count; give --views N")
    path = checkpoint_path() if checkpoint == "pretrained" else Path(checkpoint)
    chosen = checkpoint_threshold(read_checkpoint(path, allow_pickle=True).get(RECORD_KEY), views, str(path))
    print(f"confidence threshold {chosen['threshold']:g} for {views} views, from {chosen['from']}")
    return chosen["threshold"]


def cli() -> int:
    """The console script ``mvsmamba-fuse``: :func:`main` on the command line, exit status 0 once the PLY is
    written."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
