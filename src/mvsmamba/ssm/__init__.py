"""Selective state-space layers: the selective scan and the causal convolution (several backends each) and a
pure-PyTorch Mamba block.

The Mamba modules keep mamba-ssm's parameter names and shapes, so the MVSMamba authors' checkpoints load. On a GPU
the scan runs mamba-ssm's CUDA kernel when it is installed, else the Triton programs of :mod:`.triton_kernel`.
"""
from mvsmamba.ssm.conv_backends import causal_conv1d
from mvsmamba.ssm.mamba import Mamba, MambaBlock, RMSNorm, parallel_blocks, rescale_prenorm_residual_
from mvsmamba.ssm.scan_backends import available_backends, selective_scan, selective_scan_reference

__all__ = [
    "Mamba",
    "MambaBlock",
    "RMSNorm",
    "available_backends",
    "causal_conv1d",
    "parallel_blocks",
    "rescale_prenorm_residual_",
    "selective_scan",
    "selective_scan_reference",
]
