"""Dynamic consistency fusion (D2HC-RMVSNet's dynamic check, with MVSMamba's DTU and Tanks-and-Temples settings).

Levels i in [first_level, end_level): a source agrees at level i if dist < i * dist_base px and
|diff| < growth(i) * diff_base, growth = log10(max(i, 1.05)) on DTU and i on Tanks; diff is the depth difference
in scene units, or relative to the reference depth (``relative_diff``, MVSFormer++'s ETH3D default). A pixel is
kept if at some level i at least i sources agree, or if at the last level at least ``end_level`` sources agree; the
sources agreeing at the last level are averaged with the reference depth.
"""

from __future__ import annotations

import math

import torch

from mvsmamba.fusion.consistency import ConsistencyFusion, Reprojection

__all__ = ["DynamicFusion", "TANKS_SETTINGS", "DIFF_GROWTH", "dtu_dynamic_fusion", "tanks_dynamic_fusion"]

DIFF_GROWTH = {
    "log10": lambda i: math.log10(max(i, 1.05)),
    "linear": float,
}

# scene: (first level s, confidence threshold, dist_base px, diff_base in scene units), MVSMamba's release.
TANKS_SETTINGS = {
    "Family": (3, 0.15, 1 / 4, 1 / 5000),
    "Francis": (5, 0.05, 1.0, 1 / 4000),
    "Horse": (4, 0.05, 1 / 4, 1 / 2500),
    "Lighthouse": (2, 0.01, 1 / 4, 1 / 5000),
    "M60": (2, 0.15, 1 / 4, 1 / 3200),
    "Panther": (1, 0.10, 1.0, 1 / 3000),
    "Playground": (4, 0.05, 1 / 4, 1 / 4500),
    "Train": (3, 0.10, 1.0, 1 / 3200),
    "Auditorium": (2, 0.01, 1 / 1.5, 1 / 350),
    "Ballroom": (3, 0.01, 1 / 1.5, 1 / 1200),
    "Courtroom": (2, 0.05, 1 / 1.5, 1 / 1200),
    "Museum": (3, 0.05, 1.0, 1 / 1200),
    "Palace": (2, 0.05, 1.0, 1 / 1200),
    "Temple": (2, 0.05, 1.0, 1 / 1200),
}
TANKS_ADVANCED = ("Auditorium", "Ballroom", "Courtroom", "Museum", "Palace", "Temple")
# fusion_view: the level range ends there (11 views fused on the intermediate set, 16 on the advanced one)
TANKS_FUSION_VIEWS = {"intermediate": 11, "advanced": 16}


class DynamicFusion(ConsistencyFusion):
    """Dynamic consistency fusion; defaults are MVSMamba's DTU setting (conf > 0.55, levels 1..10, dist < i/4 px,
    |diff| < 0.5 log10(max(i, 1.05)) mm, reference depth kept where conf > 0.75)."""

    method = "dynamic"

    def __init__(self, confidence_threshold: float = 0.55, first_level: int = 1, end_level: int = 11,
                 dist_base: float = 0.25, diff_base: float = 0.5, diff_growth: str = "log10",
                 keep_reference_above: float | None = 0.75, confidence: str = "final", source_chunk: int = 4,
                 scene: str | None = None, relative_diff: bool = False):
        super().__init__(confidence_threshold, keep_reference_above, confidence, source_chunk)
        if diff_growth not in DIFF_GROWTH:
            raise ValueError(f"diff_growth must be one of {sorted(DIFF_GROWTH)}, got {diff_growth!r}")
        if not 1 <= first_level < end_level:
            raise ValueError(f"need 1 <= first_level < end_level, got {first_level} and {end_level}")
        self.first_level, self.end_level = int(first_level), int(end_level)
        self.dist_base, self.diff_base = float(dist_base), float(diff_base)
        self.diff_growth = diff_growth
        self.relative_diff = bool(relative_diff)
        self.scene = scene
        levels = range(self.first_level, self.end_level)
        self.n_levels = len(levels)
        self.dist_limits = [i * self.dist_base for i in levels]
        self.diff_limits = [DIFF_GROWTH[diff_growth](i) * self.diff_base for i in levels]
        if sorted(self.dist_limits) != self.dist_limits or sorted(self.diff_limits) != self.diff_limits:
            raise ValueError(f"thresholds must not shrink with the level, got {self.dist_limits}, {self.diff_limits}")

    def agreement_level(self, rep: Reprojection, depth_ref: torch.Tensor) -> torch.Tensor:
        # both limits grow with the level: the first level passing both is the later of the two first levels
        dist_limits = torch.tensor(self.dist_limits, dtype=rep.dist.dtype, device=rep.dist.device)
        diff_limits = torch.tensor(self.diff_limits, dtype=rep.dist.dtype, device=rep.dist.device)
        diff = rep.depth_diff / depth_ref.clamp_min(torch.finfo(depth_ref.dtype).tiny) if self.relative_diff \
            else rep.depth_diff
        return torch.maximum(torch.bucketize(rep.dist, dist_limits, right=True),
                             torch.bucketize(diff, diff_limits, right=True))

    def keep(self, counts: torch.Tensor) -> torch.Tensor:
        levels = torch.arange(self.first_level, self.end_level, device=counts.device)
        return (counts >= levels[:, None, None]).any(0) | (counts[-1] >= self.end_level)

    def fewest_sources(self) -> tuple[str, int]:
        return "first_level", self.first_level  # level i keeps a pixel with i sources agreeing

    def settings(self) -> dict:
        return {**super().settings(), "first_level": self.first_level, "end_level": self.end_level,
                "dist_base": self.dist_base, "diff_base": self.diff_base, "diff_growth": self.diff_growth,
                "relative_diff": self.relative_diff, "scene": self.scene}


def dtu_dynamic_fusion(**overrides) -> DynamicFusion:
    """MVSMamba's DTU dynamic fusion (see :class:`DynamicFusion`), thresholds overridable."""
    return DynamicFusion(**overrides)


def tanks_dynamic_fusion(scene: str, fusion_views: int | None = None, **overrides) -> DynamicFusion:
    """MVSMamba's per-scene Tanks-and-Temples dynamic fusion: confidence = product of the four stage confidences,
    levels [s, fusion_views) with linear growth, no reference-depth override. ``fusion_views`` defaults to 11
    (intermediate) or 16 (advanced)."""
    if scene not in TANKS_SETTINGS:
        raise ValueError(f"unknown Tanks-and-Temples scene {scene!r}; known: {', '.join(TANKS_SETTINGS)}")
    first, conf, dist_base, diff_base = TANKS_SETTINGS[scene]
    group = "advanced" if scene in TANKS_ADVANCED else "intermediate"
    params = {"confidence_threshold": conf, "first_level": first,
              "end_level": fusion_views or TANKS_FUSION_VIEWS[group], "dist_base": dist_base,
              "diff_base": diff_base, "diff_growth": "linear", "keep_reference_above": None,
              "confidence": "stage_product", "scene": scene}
    return DynamicFusion(**{**params, **overrides})
