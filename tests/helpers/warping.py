"""Test helper: an independent float64 plane-sweep warp for the camera-convention tests of every layout."""
import torch
import torch.nn.functional as F


def warp_source(src: torch.Tensor, ref_proj: torch.Tensor, src_proj: torch.Tensor, depth: torch.Tensor):
    """Source image (3, H, W) seen from the reference through ``depth`` (H, W) mm, with (2, 4, 4) [extrinsic,
    intrinsic] cameras at the image's resolution; returns the warped image and where it is valid."""
    H, W = depth.shape
    ref_proj, src_proj, depth = ref_proj.double(), src_proj.double(), depth.double()
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    pix = torch.stack([xs, ys, torch.ones_like(xs)]).reshape(3, -1)
    X_ref = torch.linalg.inv(ref_proj[1, :3, :3]) @ pix * depth.reshape(1, -1)
    X_world = torch.linalg.inv(ref_proj[0]) @ torch.cat([X_ref, torch.ones(1, H * W, dtype=torch.float64)])
    p = src_proj[1, :3, :3] @ (src_proj[0] @ X_world)[:3]
    u, v = p[0] / p[2], p[1] / p[2]
    grid = torch.stack([u / (W - 1) * 2 - 1, v / (H - 1) * 2 - 1], -1).reshape(1, H, W, 2)
    warped = F.grid_sample(src[None].double(), grid, mode="bilinear", align_corners=True)[0]
    inside = ((u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1) & (p[2] > 0)).reshape(H, W)
    return warped.float(), inside
