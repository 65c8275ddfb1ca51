"""Data: MVSNet file formats, sample building, one parser per layout (registry), synthetic DTU-like data."""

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
from mvsmamba.data.registry import DATASETS, get_dataset, register_dataset
from mvsmamba.data.sample import build_proj_matrices, check_image_size, multiscale, stage_intrinsics
from mvsmamba.data.synthetic import ensure_synthetic_dtu, generate_dtu_like

__all__ = [
    "DATASETS",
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
    "ensure_synthetic_dtu",
    "generate_dtu_like",
    "get_dataset",
    "multiscale",
    "read_cam_file",
    "read_image",
    "read_mask",
    "read_pair_file",
    "read_pfm",
    "register_dataset",
    "stage_intrinsics",
    "write_cam_file",
    "write_image",
    "write_pair_file",
    "write_pfm",
]
