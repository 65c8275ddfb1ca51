"""Data: MVSNet file formats, sample building, one parser per layout (chosen by _target_). The synthetic scenes are mvsmamba.synthetic's."""

from mvsmamba.data.dtu import DTUTrainDataset
from mvsmamba.data.io import (
    Camera,
    MVSDataError,
    read_cam_file,
    read_image,
    read_mask,
    read_pair_file,
    read_pfm,
    write_cam_file,
    write_image,
    write_pair_file,
    write_pfm,
)
from mvsmamba.data.blendedmvs import BlendedMVSDataset
from mvsmamba.data.colmap import ColmapDataset
from mvsmamba.data.mvs_eval import DTUTestDataset, ETH3DDataset, TanksDataset
from mvsmamba.data.sample import build_proj_matrices, check_image_size, multiscale, stage_intrinsics

__all__ = [
    "BlendedMVSDataset",
    "ColmapDataset",
    "Camera",
    "DTUTestDataset",
    "DTUTrainDataset",
    "ETH3DDataset",
    "TanksDataset",
    "MVSDataError",
    "build_proj_matrices",
    "check_image_size",
    "multiscale",
    "read_cam_file",
    "read_image",
    "read_mask",
    "read_pair_file",
    "read_pfm",
    "stage_intrinsics",
    "write_cam_file",
    "write_image",
    "write_pair_file",
    "write_pfm",
]
