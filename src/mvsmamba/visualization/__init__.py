"""Depth/error/confidence colour maps, image panels, PCA feature pictures, probability volumes and point clouds."""
from mvsmamba.visualization.colormaps import (INVALID_COLOR, colorize, confidence_to_rgb, depth_to_rgb, error_range,
                                              error_to_rgb, figure_png, image_to_rgb, save_confidence_png, save_depth_png, with_colorbar)
from mvsmamba.visualization.features import PCABasis, aggregated_features, feature_pca_figure, fit_pca, pca_rgb
from mvsmamba.visualization.panels import depth_panel
from mvsmamba.visualization.pointcloud import load_points, subsample_points
from mvsmamba.visualization.probability import pixel_probabilities, probability_volume_figure

__all__ = ["INVALID_COLOR", "PCABasis", "aggregated_features", "colorize", "confidence_to_rgb", "depth_panel",
           "depth_to_rgb", "error_range", "error_to_rgb", "feature_pca_figure", "figure_png", "fit_pca", "image_to_rgb", "load_points", "pca_rgb",
           "pixel_probabilities", "probability_volume_figure", "save_confidence_png", "save_depth_png",
           "subsample_points", "with_colorbar"]
