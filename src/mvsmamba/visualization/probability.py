"""The probability volume at one pixel: probability over the depth hypotheses of each cascade stage."""
from __future__ import annotations

from matplotlib.figure import Figure

from mvsmamba.data.sample import STAGES
from mvsmamba.visualization.colormaps import to_numpy


def pixel_probabilities(outputs: dict, pixel: tuple[int, int], sample: int = 0) -> dict[str, dict]:
    """Per stage: ``depths`` (D_s,) mm and ``probabilities`` (D_s,) at ``pixel`` (row, col) of the full-resolution
    depth map, read at that stage's resolution, and the stage's ``depth`` there.

    outputs: the network's output dict (``stageN`` with ``hypo_depth`` and ``attn_weight`` (B, D_s, H_s, W_s)).
    """
    full_h, full_w = outputs["depth"].shape[-2:]
    row, col = pixel
    if not (0 <= row < full_h and 0 <= col < full_w):
        raise ValueError(f"pixel {pixel} is outside the {full_h}x{full_w} depth map")
    result = {}
    for stage in (s for s in STAGES if s in outputs):
        hypotheses, probability = outputs[stage]["hypo_depth"], outputs[stage]["attn_weight"]
        h, w = probability.shape[-2:]
        r, c = row * h // full_h, col * w // full_w
        result[stage] = {"depths": to_numpy(hypotheses[sample, :, r, c]),
                         "probabilities": to_numpy(probability[sample, :, r, c]),
                         "depth": float(to_numpy(outputs[stage]["depth"][sample, r, c]))}
    return result


def probability_volume_figure(outputs: dict, pixel: tuple[int, int], sample: int = 0,
                              depth_gt: float | None = None) -> Figure:
    """One panel per stage: probability (0..1) against hypothesis depth (mm) at ``pixel`` (row, col), the predicted
    depth dashed and, when given, the ground truth dotted."""
    curves = pixel_probabilities(outputs, pixel, sample)
    figure = Figure(figsize=(3.2 * len(curves), 2.8))
    axes = figure.subplots(1, len(curves), squeeze=False)[0]
    for axis, (stage, curve) in zip(axes, curves.items()):
        axis.plot(curve["depths"], curve["probabilities"], "o-", markersize=3)
        axis.axvline(curve["depth"], color="tab:orange", linestyle="--", label="prediction")
        if depth_gt is not None:
            axis.axvline(depth_gt, color="tab:green", linestyle=":", label="ground truth")
        axis.set_title(f"{stage} ({len(curve['depths'])} hypotheses)")
        axis.set_xlabel("depth (mm)")
        axis.set_ylim(0, 1.02)
    axes[0].set_ylabel("probability")
    axes[0].legend(fontsize="small")
    figure.suptitle(f"probability volume at pixel (row {pixel[0]}, col {pixel[1]})")
    figure.tight_layout()
    return figure
