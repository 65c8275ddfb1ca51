"""A photograph on a tilted plane seen by a ring of cameras, rendered exactly (ray-plane intersection, 2x2
supersampled), as the network's batches: a hand-written COLMAP scene without the files. The photograph is one
that a package ships (never a calibrated stereo pair); depth ranges as colmap2mvsnet sets them from the points a
view sees ([0.75 x 1st percentile, 1.25 x 99th percentile]). The tests judge fusion on such planes; the learned
confidence head (:mod:`mvsmamba.tools.fit_confidence`) fits on planes of other photographs."""
from __future__ import annotations

from typing import Iterator, Sequence

import cv2
import numpy as np
import torch

from mvsmamba.synthetic.dtu_like import look_at
from mvsmamba.synthetic.transfer import read_photos

#: the cascade's stage scales of the full-resolution camera
STAGE_SCALES = {"stage1": 0.125, "stage2": 0.25, "stage3": 0.5, "stage4": 1.0}


def photo_plane(photo: str = "skimage:rocket.jpg", n_views: int = 9, size: tuple[int, int] = (128, 192),
                tilt_degrees: float = 30.0, distance: float = 100.0, baseline: float = 0.08) -> dict:
    """``images`` (V, 3, H, W) in [0, 1], ``depths`` (V, H, W) true depth, ``K`` (3, 3), ``extrinsics`` (V, 4, 4),
    ``ranges`` (V, 2). The plane passes through (0, 0, ``distance``), tilted by ``tilt_degrees`` about x; cameras on
    a ring of radius ``baseline`` x distance, all aimed at that point."""
    texture = read_photos((photo,))[0]
    height, width = size
    K = np.array([[1.1 * width, 0, (width - 1) / 2], [0, 1.1 * width, (height - 1) / 2], [0, 0, 1.0]])
    K_inv = np.linalg.inv(K)
    tilt = np.deg2rad(tilt_degrees)
    origin = np.array([0.0, 0.0, distance])
    normal = np.array([0.0, np.sin(tilt), -np.cos(tilt)])
    axis_u, axis_v = np.array([1.0, 0, 0]), np.array([0.0, np.cos(tilt), np.sin(tilt)])
    extent = 0.9 * distance  # the photograph's width on the plane (mirrored beyond it)
    sub = 2  # supersampling
    ys, xs = np.meshgrid(np.arange(height * sub), np.arange(width * sub), indexing="ij")
    fine = np.stack([(xs + 0.5) / sub - 0.5, (ys + 0.5) / sub - 0.5, np.ones_like(xs, float)], -1)
    ys0, xs0 = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    centres_px = np.stack([xs0, ys0, np.ones_like(xs0)], -1).astype(float)
    images, depths, extrinsics, ranges = [], [], [], []
    for i in range(n_views):
        angle = 2 * np.pi * i / n_views
        centre = baseline * distance * np.array([np.cos(angle), np.sin(angle), 0.0])
        E = look_at(centre, origin)
        R = E[:3, :3]
        rays = fine @ K_inv.T @ R                 # world directions of camera rays at z_cam = 1
        lam = ((origin - centre) @ normal) / (rays @ normal)  # the ray's camera depth at the plane
        X = centre + lam[..., None] * rays
        u = ((X - origin) @ axis_u / extent + 0.5) * texture.shape[1]
        v = ((X - origin) @ axis_v / extent + 0.5) * texture.shape[1]
        colour = cv2.remap(texture, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT_101)
        images.append(cv2.resize(colour, (width, height), interpolation=cv2.INTER_AREA).transpose(2, 0, 1))
        depth = ((origin - centre) @ normal) / (centres_px @ K_inv.T @ R @ normal)  # at pixel centres
        depths.append(depth)
        extrinsics.append(E)
        z = np.sort(depth.ravel())
        ranges.append((0.75 * z[int(0.01 * z.size)], 1.25 * z[int(0.99 * z.size)]))
    return {"images": np.stack(images).astype(np.float32), "depths": np.stack(depths).astype(np.float32), "K": K,
            "extrinsics": np.stack(extrinsics), "ranges": np.array(ranges)}


def sources_of(scene: dict, ref: int, count: int) -> list[int]:
    """The ``count`` other views nearest the reference's camera centre (the ring's neighbours)."""
    centres = [-E[:3, :3].T @ E[:3, 3] for E in scene["extrinsics"]]
    others = [v for v in range(len(centres)) if v != ref]
    return sorted(others, key=lambda v: (np.linalg.norm(centres[v] - centres[ref]), v))[:count]


def batch_of(scene: dict, views: list[int]) -> dict:
    """The network's inputs for ``views`` (reference first): imgs (1, V, 3, H, W), proj_matrices, depth_values
    (1, 2); and the reference's true depth and mask at full size, ``depth["stage4"]``, ``mask["stage4"]`` (1, H, W)."""
    proj = {}
    for stage, scale in STAGE_SCALES.items():
        m = np.zeros((len(views), 2, 4, 4), np.float32)
        m[:, 0] = scene["extrinsics"][views]
        K = scene["K"].copy()
        K[:2] *= scale
        m[:, 1, :3, :3] = K
        m[:, 1, 3, 3] = 1
        proj[stage] = torch.from_numpy(m)[None]
    depth = torch.from_numpy(scene["depths"][views[0]])[None]
    return {"imgs": torch.from_numpy(scene["images"][views])[None], "proj_matrices": proj,
            "depth_values": torch.tensor(scene["ranges"][views[0]], dtype=torch.float32)[None],
            "depth": {"stage4": depth}, "mask": {"stage4": torch.ones_like(depth)}}


def plane_batches(photos: Sequence[str], n_views: int, size: tuple[int, int], tilts: Sequence[float],
                  ring: int = 9) -> Iterator[tuple[str, dict]]:
    """Yield (name, batch) for every reference of a ``ring``-view plane of each photograph at each tilt (degrees),
    with its ``n_views - 1`` nearest neighbours as sources."""
    for photo in photos:
        for tilt in tilts:
            scene = photo_plane(photo, n_views=ring, size=size, tilt_degrees=tilt)
            for ref in range(ring):
                yield f"{photo}@{tilt:g}", batch_of(scene, [ref] + sources_of(scene, ref, n_views - 1))
