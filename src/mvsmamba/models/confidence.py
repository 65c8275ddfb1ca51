"""Per-pixel confidences computed from the cascade's outputs, training-free.

The paper's ``photometric_confidence`` is the last stage's largest hypothesis probability. The last stage searches
4 hypotheses in a narrow range around what the earlier stages chose, so it is sure of its pick whether or not the
coarse stages were right: on held-out scenes it barely ranks the errors (``docs/confidence.md``). The confidences
here look at every stage's distribution around the final depth.

Every function takes the network's output dict (per stage ``hypo_depth``/``attn_weight`` (B, D_s, H_s, W_s),
``depth`` (B, H_s, W_s), ``photometric_confidence`` (B, H, W); at the top ``depth`` (B, H, W)) and returns (B, H, W),
in [0, 1], higher = more trustworthy. :data:`CONFIDENCES` names them; :func:`ranking_confidence` is the one the
network emits (``ranking_confidence``).
"""
from __future__ import annotations

import math
from typing import Callable, Mapping

import torch
import torch.nn.functional as F

from mvsmamba.utils.stages import STAGES

#: the summed expected deviation (fraction of depth) at which :func:`ranking_confidence` is 0.5
DEVIATION_SCALE = 0.1
#: the view count and ranking-confidence threshold chosen for fusing photographs (docs/confidence.md): the reference
#: that the thresholds at other view counts are calibrated to (``mvsmamba-fusion-thresholds``)
RANKING_REFERENCE = (5, 0.5)


def _full_size(volume: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, C, h, w) -> (B, C, H, W), nearest: each full-size pixel reads the stage pixel it lies in."""
    return volume if tuple(volume.shape[-2:]) == size else F.interpolate(volume, size=size, mode="nearest")


def expected_deviation(outputs: Mapping, stage: str) -> torch.Tensor:
    """(B, H, W): sum_d p_d |h_d - depth| / depth under stage ``stage``'s distribution, ``depth`` the final one:
    how far off the final depth that stage expects the surface (fraction of depth). It is large where the stage is
    unsure (mass spread over the range) and where it was sure of another depth than the cascade ended at. One
    hypothesis at a time, so a full-size map at a time is all the memory it takes."""
    final = outputs["depth"].float()
    size = tuple(final.shape[-2:])
    hypotheses, probability = outputs[stage]["hypo_depth"].float(), outputs[stage]["attn_weight"].float()
    total = torch.zeros_like(final)
    for d in range(hypotheses.shape[1]):
        h, p = (_full_size(v[:, d:d + 1], size)[:, 0] for v in (hypotheses, probability))
        total = total + p * (h - final).abs()
    return total / final.clamp_min(torch.finfo(torch.float32).tiny)


def stage_deviation(outputs: Mapping) -> torch.Tensor:
    """(B, H, W): the sum over the four stages of :func:`expected_deviation` (fraction of depth)."""
    return sum(expected_deviation(outputs, s) for s in STAGES)


def deviation_confidence(outputs: Mapping, scale: float = DEVIATION_SCALE) -> torch.Tensor:
    """(B, H, W) in (0, 1]: 1 / (1 + :func:`stage_deviation` / ``scale``); 1 where every stage puts all its mass on
    the final depth, 0.5 where together they expect it ``scale`` (10 %) off."""
    return 1.0 / (1.0 + stage_deviation(outputs) / scale)


def last_stage_flatness(outputs: Mapping) -> torch.Tensor:
    """(B, H, W) in [0, 1]: the entropy of the last stage's distribution over log(D) (1: all its hypotheses equally
    likely). The last window spans a fraction of a percent of depth: where the cost cannot tell its hypotheses
    apart the surface lies inside it; a peak on one of them (often an end) says the cost still falls towards one
    side, where the surface may lie beyond the window, which no later stage widens."""
    return (1 - _entropy_confidence(outputs, STAGES[-1])).clamp(0.0, 1.0)


def ranking_confidence(outputs: Mapping) -> torch.Tensor:
    """(B, H, W) in [0, 1]: :func:`deviation_confidence` x :func:`last_stage_flatness`, the first ranking gross
    errors (a coarse stage unsure or sure of another depth), the second the last percent. The confidence the photo
    data sets' fusion and the sparsification metrics read (``docs/confidence.md`` has the measurements)."""
    return deviation_confidence(outputs) * last_stage_flatness(outputs)


#: the ranking confidences a network may emit (``MVSMambaNet(ranking_confidence=...)``), by name
RANKING_CONFIDENCES: dict[str, Callable[[Mapping], torch.Tensor]] = {"deviation_flatness": ranking_confidence}


def _entropy_confidence(outputs: Mapping, stage: str) -> torch.Tensor:
    """1 - entropy / log(D) of a stage's distribution, at full size (1: all mass on one hypothesis)."""
    probability = outputs[stage]["attn_weight"].float()
    entropy = -(probability * probability.clamp_min(1e-12).log()).sum(1, keepdim=True)
    size = tuple(outputs["depth"].shape[-2:])
    return 1 - _full_size(entropy, size)[:, 0] / math.log(probability.shape[1])


def _agreement(outputs: Mapping, stage: str) -> torch.Tensor:
    """1 / (1 + |d_stage - d_final| / (d_final x scale)): 1 where the stage's pick is the final depth."""
    final = outputs["depth"].float()
    depth = _full_size(outputs[stage]["depth"].float()[:, None], tuple(final.shape[-2:]))[:, 0]
    return 1 / (1 + (depth - final).abs() / (DEVIATION_SCALE * final.clamp_min(torch.finfo(torch.float32).tiny)))


def _inside(outputs: Mapping, stage: str) -> torch.Tensor:
    """1 - the probability on a stage's first and last hypotheses, at full size: mass on the ends of the window
    says the surface may lie beyond it, where no later stage looks."""
    probability = outputs[stage]["attn_weight"].float()
    ends = probability[:, :1] + probability[:, -1:]
    return 1 - _full_size(ends, tuple(outputs["depth"].shape[-2:]))[:, 0]


def _stage_max(outputs: Mapping, stage: str) -> torch.Tensor:
    return outputs[stage]["photometric_confidence"].float()


def _product(outputs: Mapping) -> torch.Tensor:
    return torch.stack([_stage_max(outputs, s) for s in STAGES]).prod(0)


def _minimum(outputs: Mapping) -> torch.Tensor:
    return torch.stack([_stage_max(outputs, s) for s in STAGES]).amin(0)


def _named_per_stage(prefix: str, function: Callable[[Mapping, str], torch.Tensor]) -> dict:
    return {f"{prefix}_{s}": (lambda outputs, s=s: function(outputs, s)) for s in STAGES}


#: name -> confidence (B, H, W) from the network's outputs, higher = more trustworthy; what
#: ``python -m mvsmamba.tools.confidence`` compares. ``final`` is the paper's.
CONFIDENCES: dict[str, Callable[[Mapping], torch.Tensor]] = {
    "final": lambda outputs: outputs["photometric_confidence"].float(),
    **_named_per_stage("max", _stage_max),
    "max_product": _product,
    "max_min": _minimum,
    **_named_per_stage("entropy", _entropy_confidence),
    **{f"flat_{s}": (lambda outputs, s=s: 1 - _entropy_confidence(outputs, s)) for s in STAGES[2:]},
    **{f"inside_{s}": (lambda outputs, s=s: _inside(outputs, s)) for s in STAGES[1:]},
    "inside_34": lambda outputs: _inside(outputs, "stage3") * _inside(outputs, "stage4"),
    "stage_deviation": deviation_confidence,
    "deviation_inside4": lambda outputs: deviation_confidence(outputs) * _inside(outputs, "stage4"),
    "deviation_inside34": lambda outputs: deviation_confidence(outputs) * _inside(outputs, "stage3")
    * _inside(outputs, "stage4"),
    "entropy_product": lambda outputs: torch.stack([_entropy_confidence(outputs, s).clamp_min(0)
                                                    for s in STAGES]).prod(0),
    **{f"agree_{s}": (lambda outputs, s=s: _agreement(outputs, s)) for s in STAGES[:3]},
    **{f"deviation_{s}": (lambda outputs, s=s: 1 / (1 + expected_deviation(outputs, s) / DEVIATION_SCALE))
       for s in STAGES},
    "deviation_max": lambda outputs: 1 / (1 + torch.stack([expected_deviation(outputs, s) for s in STAGES]).amax(0)
                                          / DEVIATION_SCALE),
    **RANKING_CONFIDENCES,
    # whatever the network emits as ranking_confidence: a learned head's (mvsmamba.models.confidence_head) included
    "emitted": lambda outputs: outputs["ranking_confidence"].float(),
}
