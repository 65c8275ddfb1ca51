"""Depth-map fusion into point clouds: the shared geometric check, dynamic and standard consistency fusion,
scan folders -> PLY (+ a JSON sidecar naming the fusion and its thresholds)."""

from mvsmamba.fusion.consistency import ConsistencyFusion, FusedCloud, FusionView, Reprojection, backproject, reproject
from mvsmamba.fusion.dynamic import TANKS_SETTINGS, DynamicFusion, dtu_dynamic_fusion, tanks_dynamic_fusion
from mvsmamba.fusion.ply import PointCloud, read_ply, read_sidecar, write_ply
from mvsmamba.fusion.scan import fuse_scan, load_view
from mvsmamba.fusion.standard import StandardFusion

__all__ = [
    "ConsistencyFusion",
    "DynamicFusion",
    "FusedCloud",
    "FusionView",
    "PointCloud",
    "Reprojection",
    "StandardFusion",
    "TANKS_SETTINGS",
    "backproject",
    "dtu_dynamic_fusion",
    "fuse_scan",
    "load_view",
    "read_ply",
    "read_sidecar",
    "reproject",
    "tanks_dynamic_fusion",
    "write_ply",
]
