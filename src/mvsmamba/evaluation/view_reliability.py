"""Which predicted views not to trust, and why, in one line each: for photographs without ground truth.

A view is unreliable when few of its pixels are plausible (the ranking confidence above half the fusion's
threshold), or when the images show a cause, from three measurements of the view that need no ground truth
(:data:`CAUSES`): little texture in the reference image, little overlap with its sources (the share of its pixels,
placed at their predicted depth, that the sources see), and depth piled at the ends of the depth range (the scene
lies outside the range the cameras gave). The causes stand on their own because the confidence can be fooled: on a
uniform grey scene the network's ranking confidence is as high as on the textured one (docs/confidence.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from mvsmamba.utils.cameras import sources_seeing

#: below this share of plausible pixels (0-1) a view is unreliable
MIN_PLAUSIBLE_SHARE = 0.10
#: a pixel is plausible above this fraction of the fusion threshold: the threshold itself keeps the few most
#: precise pixels (a good view at 3 views has 3-8 % above it), not the line between right and wrong depth
PLAUSIBLE_LEVEL = 0.5
#: the causes a line names: (figure, test on the figure, what the line says); figures are shares (0-1) or the
#: reference image's median gradient (grey levels 0-1 per pixel)
CAUSES = (
    ("texture", lambda value: value < 0.004, "little texture (median gradient {value:.4f} of the grey range)"),
    ("overlap", lambda value: value < 0.30, "its sources see only {percent:.0f} % of it"),
    ("at_range_ends", lambda value: value > 0.30,
     "{percent:.0f} % of its depth lies at the ends of the depth range: the scene may lie outside it"),
)


@dataclass
class Reliability:
    """A view's figures (:func:`view_figures`), whether it is reliable, and the causes its line names."""
    figures: dict[str, float]
    reliable: bool
    causes: list[str] = field(default_factory=list)

    def line(self, name: str) -> str:
        """'view IMG_5: unreliable: 4 % of its pixels are confident; little texture (...)'."""
        causes = "; ".join(self.causes) if self.causes else "no cause shows in the images"
        return (f"view {name}: unreliable: {100 * self.figures['plausible']:.0f} % of its pixels are plausible; "
                f"{causes}")


def median_gradient(image: torch.Tensor) -> float:
    """Median magnitude of the grey image's forward differences; ``image`` (H, W, 3) or (3, H, W) in [0, 1]."""
    grey = (image.permute(2, 0, 1) if image.shape[-1] == 3 else image).float().mean(0)
    dx, dy = grey[:, 1:] - grey[:, :-1], grey[1:, :] - grey[:-1, :]
    return float(torch.sqrt(dx[:-1] ** 2 + dy[:, :-1] ** 2).median())


def seen_by_sources(depth: torch.Tensor, intrinsic: torch.Tensor, extrinsic: torch.Tensor,
                    sources: list[tuple[torch.Tensor, torch.Tensor, tuple[int, int]]]) -> float:
    """The share (0-1) of the reference's pixels with depth that, placed at their depth, fall inside the image and
    in front of at least one source (:func:`mvsmamba.utils.cameras.sources_seeing`); ``depth`` (H, W),
    ``intrinsic`` (3, 3), ``extrinsic`` world -> camera (4, 4), ``sources`` [(K (3, 3), E (4, 4), (H, W))]."""
    valid = depth > 0
    if not sources or not bool(valid.any()):
        return 0.0
    return float((sources_seeing(depth, intrinsic, extrinsic, sources)[valid] > 0).double().mean())


def view_figures(image: torch.Tensor, depth: torch.Tensor, confidence: torch.Tensor, threshold: float,
                 depth_range: tuple[float, float], intrinsic: torch.Tensor, extrinsic: torch.Tensor,
                 sources: list[tuple[torch.Tensor, torch.Tensor, tuple[int, int]]]) -> dict[str, float]:
    """``confident``: share of pixels with confidence above ``threshold`` (what fusion keeps); ``plausible``: above
    :data:`PLAUSIBLE_LEVEL` x ``threshold``; ``texture``: :func:`median_gradient`;
    ``overlap``: :func:`seen_by_sources`; ``at_range_ends``: share of depths within 1 % of the range's width of
    either end. ``depth`` and ``confidence`` (H, W) at the image's size, ``depth_range`` (near, far)."""
    near, far = (float(v) for v in depth_range)
    margin = 0.01 * (far - near)
    valid = depth > 0
    ends = ((depth <= near + margin) | (depth >= far - margin)) & valid
    return {"confident": float((confidence > threshold).double().mean()),
            "plausible": float((confidence > PLAUSIBLE_LEVEL * threshold).double().mean()),
            "texture": median_gradient(image),
            "overlap": seen_by_sources(depth, intrinsic, extrinsic, sources),
            "at_range_ends": float(ends.double().sum() / valid.double().sum().clamp(min=1))}


def judge(figures: dict[str, float], min_plausible: float = MIN_PLAUSIBLE_SHARE) -> Reliability:
    """Unreliable below ``min_plausible`` plausible pixels or where a cause of :data:`CAUSES` holds; the causes
    named are those that hold."""
    causes = [text.format(value=figures[name], percent=100 * figures[name])
              for name, test, text in CAUSES if test(figures[name])]
    return Reliability(figures, figures["plausible"] >= min_plausible and not causes, causes)
