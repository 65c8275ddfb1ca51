"""MVSMamba: multi-view stereo with Mamba feature aggregation (NeurIPS 2025), as an experiment platform."""

__version__ = "0.1.0"
