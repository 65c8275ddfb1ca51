"""The synthetic world: procedural scenes (the DTU-like default data set, :mod:`.dtu_like`; the domain-randomised
transfer scenes, :mod:`.transfer`) and their writers of every layout a reader of :mod:`mvsmamba.data` reads."""

from mvsmamba.synthetic.dtu_like import (
    DEFAULT_SCANS,
    DEPTH_RANGE,
    GENERATOR_VERSION,
    SyntheticDTU,
    generate_dtu_like,
    make_cameras,
    make_scene,
)

__all__ = [
    "DEFAULT_SCANS",
    "DEPTH_RANGE",
    "GENERATOR_VERSION",
    "SyntheticDTU",
    "generate_dtu_like",
    "make_cameras",
    "make_scene",
]
