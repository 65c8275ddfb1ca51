"""The cascade's stages and the input size rule, one source for the network (``models``) and the data (``data``).

``stage1`` is the coarsest stage, 1/8 of the input size; each later stage doubles it, ``stage4`` is full size. The
input's height and width are multiples of 64: the coarsest stage is 1/8 and its cost regularizer halves it three
more times (8 x 2^3). ``tests/test_contracts.py`` holds these equal to what the network produces.
"""
from __future__ import annotations

#: the stages, coarse to fine: the keys of the cameras, depth maps, masks and outputs per stage
STAGES: tuple[str, ...] = ("stage1", "stage2", "stage3", "stage4")
#: each stage's size as a fraction of the input's (H_s = H * scale)
STAGE_SCALES: dict[str, float] = {"stage1": 1 / 8, "stage2": 1 / 4, "stage3": 1 / 2, "stage4": 1.0}
#: the input's height and width must be multiples of this
SIZE_MULTIPLE = 64


def stage_size(height: int, width: int, stage: str) -> tuple[int, int]:
    """(H_s, W_s) of ``stage`` for an input of ``height`` x ``width`` (multiples of :data:`SIZE_MULTIPLE`)."""
    scale = STAGE_SCALES[stage]
    return int(height * scale), int(width * scale)
