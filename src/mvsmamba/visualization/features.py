"""The appendix figure's feature picture: reference and source features after the DM module, their three principal
components as RGB, from one PCA basis fitted on all views so that a colour means the same feature in every view."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn

from mvsmamba.visualization.colormaps import image_to_rgb, to_numpy

#: the components are scaled to [0, 1] between these percentiles over all views (outliers would grey the rest)
PCA_PERCENTILES = (1.0, 99.0)


@dataclass(frozen=True)
class PCABasis:
    """mean (C,), components (K, C) orthonormal rows (largest variance first), low/high (K,) projection percentiles."""

    mean: np.ndarray
    components: np.ndarray
    low: np.ndarray
    high: np.ndarray

    def project(self, features) -> np.ndarray:
        """features (..., C, H, W) -> (..., H, W, K) projections."""
        values = np.moveaxis(to_numpy(features), -3, -1)
        return (values - self.mean) @ self.components.T


def _tokens(features) -> np.ndarray:
    """(V, C, H, W), (C, H, W) or a list of (C, H_v, W_v) -> (N, C) rows of every pixel of every view."""
    if isinstance(features, (list, tuple)):
        views = [to_numpy(f) for f in features]
    else:
        stacked = to_numpy(features)
        views = list(stacked[None] if stacked.ndim == 3 else stacked)
    return np.concatenate([v.reshape(v.shape[0], -1).T for v in views], axis=0)


def fit_pca(features, n_components: int = 3) -> PCABasis:
    """One PCA basis for all views: features (V, C, H, W) (or a list of (C, H_v, W_v)).

    Each component's sign is fixed so that its largest loading is positive (the colours do not flip between runs).
    """
    tokens = _tokens(features)
    mean = tokens.mean(axis=0)
    _, _, vt = np.linalg.svd(tokens - mean, full_matrices=False)
    components = vt[:n_components]
    signs = np.sign(components[np.arange(len(components)), np.abs(components).argmax(axis=1)])
    components = components * signs[:, None]
    projected = (tokens - mean) @ components.T
    low, high = np.percentile(projected, PCA_PERCENTILES, axis=0)
    return PCABasis(mean, components, low, high)


def pca_rgb(features, basis: PCABasis | None = None) -> np.ndarray:
    """features (V, C, H, W) -> (V, H, W, 3) uint8: components 1-3 as R, G, B, in the shared ``basis`` (fitted on
    these features when None)."""
    basis = basis if basis is not None else fit_pca(features)
    scaled = (basis.project(features) - basis.low) / np.maximum(basis.high - basis.low, 1e-12)
    return (np.clip(scaled, 0.0, 1.0) * 255).round().astype(np.uint8)


def _dm_modules(net: nn.Module) -> list[tuple[int, nn.Module]]:
    dm = getattr(getattr(getattr(net, "feature", None), "aggregation", None), "dm", None)
    return sorted((int(scale), module) for scale, module in dm.items()) if dm is not None else []


@torch.no_grad()
def aggregated_features(net: nn.Module, imgs: torch.Tensor, proj_matrices: dict[str, torch.Tensor] | None = None
                        ) -> tuple[torch.Tensor, str]:
    """Features of every view after the DM module at its coarsest scale: (B, V, C, H/8, W/8) for the paper's DM at
    s=0, and where they come from ("dm s=0"); for a network without a DM module, the FPN's stage-1 output ("fpn").

    Runs only the network's feature net, with a forward hook (the network is not changed). The reference is the
    DM's last output for it: it is refined source after source.
    """
    modules = _dm_modules(net)
    pairs: list[tuple[torch.Tensor, torch.Tensor]] = []
    handle = modules[0][1].register_forward_hook(lambda module, args, output: pairs.append(output)) if modules else None
    try:
        outputs = net.feature(imgs, proj_matrices)
    finally:
        if handle is not None:
            handle.remove()
    if not pairs:
        return outputs["stage1"], "fpn"
    reference = pairs[-1][0]
    return torch.stack([reference, *(source for _, source in pairs)], dim=1), f"dm s={modules[0][0]}"


def feature_pca_figure(features, images=None, titles=None):
    """A row per view role: optional images (V, 3, H, W) above the PCA colours of features (V, C, h, w), one shared
    basis; returns a matplotlib Figure (for notebooks; :func:`pca_rgb` gives the arrays)."""
    colours = pca_rgb(features)
    views = len(colours)
    titles = titles or ["reference"] + [f"source {k}" for k in range(1, views)]
    rows = 2 if images is not None else 1
    figure = Figure(figsize=(3 * views, 2.6 * rows))
    axes = figure.subplots(rows, views, squeeze=False)
    for v in range(views):
        if images is not None:
            axes[0, v].imshow(image_to_rgb(images[v]))
        axes[-1, v].imshow(colours[v], interpolation="nearest")
        axes[0, v].set_title(titles[v])
    for axis in axes.flat:
        axis.axis("off")
    figure.tight_layout()
    return figure
