"""The embedded default data set: procedural scenes written in the DTU training layout."""

from mvsmamba.data.synthetic.generator import (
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
