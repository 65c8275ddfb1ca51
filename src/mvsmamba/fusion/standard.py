"""The MVSNet / CasMVSNet photometric + geometric filter: a source agrees if dist < 1 px and
|diff| / depth < 0.01; a pixel is kept with confidence > ``confidence_threshold`` and at least ``min_sources``
agreeing sources, whose re-projected depths are averaged with the reference depth."""

from __future__ import annotations

import torch

from mvsmamba.fusion.consistency import ConsistencyFusion, Reprojection

__all__ = ["StandardFusion"]


class StandardFusion(ConsistencyFusion):
    """Defaults are CasMVSNet's DTU setting (conf > 0.9, >= 5 of the sources, 1 px, 1 % relative depth)."""

    method = "standard"

    def __init__(self, confidence_threshold: float = 0.9, min_sources: int = 5, max_dist: float = 1.0,
                 max_relative_diff: float = 0.01, confidence: str = "final", source_chunk: int = 4):
        super().__init__(confidence_threshold, None, confidence, source_chunk)
        self.min_sources = int(min_sources)
        self.max_dist, self.max_relative_diff = float(max_dist), float(max_relative_diff)

    def agreement_level(self, rep: Reprojection, depth_ref: torch.Tensor) -> torch.Tensor:
        relative = rep.depth_diff / depth_ref.clamp_min(torch.finfo(depth_ref.dtype).tiny)
        agrees = (rep.dist < self.max_dist) & (relative < self.max_relative_diff)
        return (~agrees).long()  # one level: 0 = agrees, 1 = never

    def keep(self, counts: torch.Tensor) -> torch.Tensor:
        return counts[0] >= self.min_sources

    def fewest_sources(self) -> tuple[str, int]:
        return "min_sources", self.min_sources

    def settings(self) -> dict:
        return {**super().settings(), "min_sources": self.min_sources, "max_dist": self.max_dist,
                "max_relative_diff": self.max_relative_diff}
