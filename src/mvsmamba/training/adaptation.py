"""Adapting a network to one scene without ground truth: photometric self-supervision on the scene's own images.

:func:`adapt` fine-tunes a *copy* of the network on the scene's samples. Each source image is warped into the
reference through the predicted depth; the per-pixel error 0.85 (1 - SSIM) / 2 + 0.15 L1 is taken at its minimum
over the sources (a pixel occluded in one source is usually seen in another), pixels that project outside every
source are left out, and an edge-aware smoothness term on the mean-normalised depth (weight ``smoothness``) keeps
textureless regions from wandering. No depth label is read.

The network's depth is the winning hypothesis (an argmax: no gradient), so the loss is taken on the soft depth, the
probability-weighted mean of the hypotheses in inverse depth (the hypotheses are uniform in 1/depth): pushing its
mass to the photometrically right hypothesis moves the argmax with it. Each stage's soft depth is compared at its
own resolution (the images resized to it), the stages' losses averaged.
"""
from __future__ import annotations

import copy
import logging
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

import torch
import torch.nn.functional as F

from mvsmamba.models.cost_volume import _pixel_grid, projection
from mvsmamba.utils.stages import STAGES

log = logging.getLogger(__name__)

#: weights of the photometric error: SSIM dissimilarity against absolute difference
SSIM_WEIGHT = 0.85
#: the stages whose soft depths the loss averages by default: the coarse stages decide which depth the fine ones
#: refine, and on a held-out scene the last stage alone gained far less (docs/pretrained.md)
ALL_STAGES = STAGES


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Structural similarity of (B, C, H, W) images in [0, 1] over 3x3 windows (reflection at the border) ->
    (B, C, H, W); 1 where the windows are equal."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    return ((2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (sigma_x + sigma_y + c2))


def warp_into_reference(source: torch.Tensor, source_proj: torch.Tensor, reference_proj: torch.Tensor,
                        depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The source image seen from the reference through ``depth``, differentiable in the depth.

    source (B, 3, H, W); *_proj (B, 2, 4, 4) [extrinsic, intrinsic] at the image's size; depth (B, H, W) mm.
    Returns the warped image (B, 3, H, W) and where its 3x3 neighbourhood lies inside the source, in front of it
    (B, H, W) bool (the SSIM window of a pixel at the edge reads the zeros outside)."""
    batch, _, height, width = source.shape
    transform = projection(source_proj) @ torch.linalg.inv(projection(reference_proj))
    rays = transform[:, :3, :3] @ _pixel_grid(height, width, depth.device, depth.dtype)  # (B, 3, H*W)
    points = rays * depth.reshape(batch, 1, -1) + transform[:, :3, 3:4]
    z = points[:, 2].clamp(min=1e-6)
    u, v = points[:, 0] / z, points[:, 1] / z
    grid = torch.stack([u / ((width - 1) / 2) - 1, v / ((height - 1) / 2) - 1], dim=-1).view(batch, height, width, 2)
    warped = F.grid_sample(source, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    inside = ((u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1) & (points[:, 2] > 0)).view(batch, 1, height,
                                                                                                      width)
    inside = -F.max_pool2d(-inside.to(source.dtype), 3, 1, padding=1)  # eroded: the whole window inside
    return warped, inside[:, 0] > 0.5


def photometric_error(reference: torch.Tensor, warped: torch.Tensor) -> torch.Tensor:
    """0.85 (1 - SSIM) / 2 + 0.15 |difference|, the mean over channels: (B, 3, H, W) twice -> (B, H, W)."""
    dissimilarity = ((1 - ssim(reference, warped)) / 2).clamp(0, 1)
    return (SSIM_WEIGHT * dissimilarity + (1 - SSIM_WEIGHT) * (reference - warped).abs()).mean(1)


def edge_aware_smoothness(depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Mean |gradient| of depth / its mean, damped by exp(-|image gradient|): depth (B, H, W), image (B, 3, H, W)."""
    normalised = depth / depth.mean(dim=(1, 2), keepdim=True).clamp(min=1e-9)
    dx, dy = (normalised[:, :, 1:] - normalised[:, :, :-1]).abs(), (normalised[:, 1:] - normalised[:, :-1]).abs()
    wx = torch.exp(-(image[:, :, :, 1:] - image[:, :, :, :-1]).abs().mean(1))
    wy = torch.exp(-(image[:, :, 1:] - image[:, :, :-1]).abs().mean(1))
    return (dx * wx).mean() + (dy * wy).mean()


def self_supervised_loss(imgs: torch.Tensor, proj: torch.Tensor, depth: torch.Tensor,
                         smoothness: float = 1e-3) -> tuple[torch.Tensor, dict[str, float]]:
    """Photometric consistency of a depth map with its sources, no label read.

    imgs (B, V, 3, H, W) in [0, 1], view 0 the reference; proj (B, V, 2, 4, 4) at the depth's size; depth (B, H, W).
    Images at another size than the depth are resized to it. Returns the loss (a scalar with gradient) and its parts
    (``photometric``, ``smoothness``, ``valid``: the share of pixels some source sees)."""
    height, width = depth.shape[-2:]
    if imgs.shape[-2:] != (height, width):
        imgs = F.interpolate(imgs.flatten(0, 1), size=(height, width), mode="bilinear", align_corners=False,
                             antialias=True).unflatten(0, imgs.shape[:2])
    reference = imgs[:, 0]
    errors = []
    for view in range(1, imgs.shape[1]):
        warped, inside = warp_into_reference(imgs[:, view], proj[:, view], proj[:, 0], depth)
        # outside the source, an error above any real one (at most 1), so the minimum takes another source
        errors.append(torch.where(inside, photometric_error(reference, warped), torch.full_like(depth, 2.0)))
    best = torch.stack(errors).min(0).values
    seen = best < 2.0
    photometric = (best * seen).sum() / seen.sum().clamp(min=1)
    smooth = edge_aware_smoothness(depth, reference)
    loss = photometric + smoothness * smooth
    return loss, {"photometric": float(photometric.detach()), "smoothness": float(smooth.detach()),
                  "valid": float(seen.float().mean())}


def soft_depth(stage: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """A stage's depth with gradient: 1 / the probability-weighted mean of the inverse hypotheses, (B, H, W)."""
    return 1.0 / (stage["attn_weight"] / stage["hypo_depth"]).sum(1)


def scene_loss(net: torch.nn.Module, sample: Mapping[str, Any], stages: Sequence[str], smoothness: float):
    """The mean self-supervised loss of ``stages``' soft depths for one batch of samples, and the parts' means."""
    outputs = net(sample["imgs"], sample["proj_matrices"], sample["depth_values"])
    total, parts = 0.0, {}
    for stage in stages:
        loss, stage_parts = self_supervised_loss(sample["imgs"], sample["proj_matrices"][stage],
                                                 soft_depth(outputs[stage]), smoothness)
        total = total + loss / len(stages)
        for key, value in stage_parts.items():
            parts[key] = parts.get(key, 0.0) + value / len(stages)
    return total, parts


def _mean_loss(net, samples, stages, smoothness) -> float:
    with torch.no_grad():
        return sum(float(scene_loss(net, s, stages, smoothness)[0]) for s in samples) / max(len(samples), 1)


def adapt(net: torch.nn.Module, samples: Iterable[Mapping[str, Any]], steps: int, lr: float = 1e-4,
          stages: Sequence[str] = ALL_STAGES, smoothness: float = 1e-3, seed: int = 0,
          log_every: int = 10, on_step: Callable[[int, torch.nn.Module], None] | None = None) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Fine-tune a copy of ``net`` on one scene's ``samples`` (batches as the data loader gives them: imgs
    (B, V, 3, H, W), proj_matrices per stage, depth_values) for ``steps`` Adam steps, one sample per step in turn.

    The copy stays in eval mode throughout: BatchNorm keeps the running statistics the network was trained with
    (one scene's batches of one sample would give statistics of a few correlated images, and the adapted network
    would normalise its test images by them), and the function being tuned is the one that then predicts.
    Deterministic given ``seed`` on one machine. Returns the adapted copy (eval mode) and a report: steps, lr,
    stages, the mean loss over the samples before and after, and the time (s). ``on_step(step, network)`` is
    called after every step (e.g. to measure the copy part-way). ``steps=0`` returns ``net`` itself.
    """
    samples = list(samples)
    report: dict[str, Any] = {"steps": int(steps), "lr": float(lr), "stages": list(stages),
                              "smoothness": float(smoothness), "samples": len(samples)}
    if steps <= 0 or not samples:
        return net, {**report, "steps": 0}
    start = time.perf_counter()
    torch.manual_seed(seed)
    adapted = copy.deepcopy(net).eval()
    for parameter in adapted.parameters():
        parameter.requires_grad_(True)
    report["loss_before"] = _mean_loss(adapted, samples, stages, smoothness)
    optimizer = torch.optim.Adam([p for p in adapted.parameters()], lr=lr)
    running, count = 0.0, 0
    for step in range(1, steps + 1):
        loss, parts = scene_loss(adapted, samples[(step - 1) % len(samples)], stages, smoothness)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        running, count = running + float(loss.detach()), count + 1
        if on_step is not None:
            on_step(step, adapted)
        if step % log_every == 0 or step == steps:
            log.info("adapt step %d/%d: loss %.4f (mean of the last %d steps), %.0f s", step, steps,
                     running / count, count, time.perf_counter() - start)
            running, count = 0.0, 0
    report["loss_after"] = _mean_loss(adapted, samples, stages, smoothness)
    report["time_s"] = round(time.perf_counter() - start, 2)
    return adapted, report


#: what adaptation reads of a batch: the images and cameras, never the depth labels
UNLABELLED_KEYS = ("imgs", "proj_matrices", "depth_values")


def adapt_for_evaluation(model, datamodule, options: Mapping[str, Any], seed: int = 0) -> dict[str, Any]:
    """``eval.adapt``: fine-tune ``model.net`` (a LightningModule's network) on the test split's samples, their
    images and cameras only, and put the adapted weights into ``model.net`` in memory (the checkpoint file is not
    touched). One network is adapted to every test scene together; one scene per evaluation
    (``data.test_scans=[...]``) adapts to each. Returns the report that results.json records under ``adaptation``."""
    datamodule.setup("test")
    samples = [{key: batch[key] for key in UNLABELLED_KEYS} for batch in datamodule.test_dataloader()]
    log.info("adapting the network to %d test samples for %d steps (eval.adapt)", len(samples), options["steps"])
    adapted, report = adapt(model.net, samples, int(options["steps"]), float(options.get("lr", 1e-4)),
                            stages=tuple(options.get("stages", ALL_STAGES)),
                            smoothness=float(options.get("smoothness", 1e-3)), seed=seed)
    model.net.load_state_dict(adapted.state_dict())
    return report
