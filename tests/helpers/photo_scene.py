"""A small scene textured with the photographs the installed packages ship (the transfer generator's allow-list,
never a calibrated stereo pair), seen by an arc of cameras and written as JPEG photos only, and what compares a
reconstruction of it with the truth: a similarity from the SfM cameras to the true ones, the true depth seen by an
SfM camera."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mvsmamba.evaluation.trajectory import fit_similarities
from mvsmamba.synthetic.dtu_like import Box, Quad, Scene, _frame, look_at
from mvsmamba.synthetic.transfer import transfer_textures


@dataclass
class PhotoScene:
    scene: Scene
    K: np.ndarray                  # (3, 3) at the photos' size, pixel centres at integers
    extrinsics: list[np.ndarray]   # world -> camera (4, 4) per photo
    names: list[str]
    size: tuple[int, int]          # (H, W)

    def depth(self, K: np.ndarray, extrinsic: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """True z-depth (H, W) seen by a camera (0 where nothing is hit)."""
        z, _, _ = self.scene.raycast(K, extrinsic, *size)
        return np.where(np.isfinite(z), z, 0.0)

    @property
    def centres(self) -> np.ndarray:
        return np.stack([-E[:3, :3].T @ E[:3, 3] for E in self.extrinsics])


def write_photo_scene(folder: Path, n_views: int = 6, size: tuple[int, int] = (192, 256)) -> PhotoScene:
    """Render ``n_views`` photos ``photo_{i:02d}.jpg`` (JPEG quality 92) of a textured wall, floor and two boxes
    from an arc of 36 degrees around them; scene units ~ metres (the cameras 8 from the boxes)."""
    h, w = size
    textures = transfer_textures("train", 0)[0::2]  # the bank's photograph textures (even entries)
    prims = [Quad(np.array([0.0, 0.0, 12.0]), _frame(np.array([0, 0, -1.0]), 0.3), texture=0, half=np.array([14.0, 10.0])),
             Quad(np.array([0.0, 2.5, 7.0]), _frame(np.array([0, -1.0, 0]), 0.0), texture=1, half=np.array([10.0, 10.0])),
             Box(np.array([-1.5, 1.2, 8.0]), _frame(np.array([0.3, 0, -1.0]), 0.5), texture=2, half=np.array([1.0, 1.3, 1.0])),
             Box(np.array([1.8, 0.5, 9.5]), _frame(np.array([-0.4, 0.2, -1.0]), 0.2), texture=3,
                 half=np.array([1.2, 2.0, 1.2]))]
    light = np.array([0.3, -0.8, -0.5])
    scene = Scene(prims, 0, light[None] / np.linalg.norm(light), np.array([0.7]), np.array([0.35]), 0.012, textures)
    f = 0.9 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    target = np.array([0.0, 0.5, 9.5])
    folder.mkdir(parents=True, exist_ok=True)
    extrinsics, names = [], []
    for i in range(n_views):
        a = np.radians(-18 + 36 * i / (n_views - 1))
        E = look_at(target + 8.0 * np.array([np.sin(a), -0.08 - 0.05 * np.cos(3 * a), -np.cos(a)]), target)
        z, ids, grid = scene.raycast(K, E, h, w)
        albedo, normal = scene.albedo_normal(grid, np.where(np.isfinite(z), z, 0.0), ids)
        rgb = (scene.shade(albedo, normal, 0) * 255).round().astype(np.uint8)
        names.append(f"photo_{i:02d}.jpg")
        cv2.imwrite(str(folder / names[-1]), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 92])
        extrinsics.append(E)
    return PhotoScene(scene, K, extrinsics, names, size)


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) with target ~ s R source + t, least squares (Umeyama) over points (N, 3): the package's fit."""
    matrix = fit_similarities(source[None], target[None])[0]
    s = float(np.linalg.norm(matrix[:3, 0]))
    return s, matrix[:3, :3] / s, matrix[:3, 3]


def camera_in_truth(extrinsic: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """An SfM camera (world -> camera (4, 4), SfM units) as a camera of the true world, its depth scaled by ``s``:
    X_cam_true = R_c R^T X_true + (s t_c - R_c R^T t)."""
    Rc, tc = extrinsic[:3, :3], extrinsic[:3, 3]
    out = np.eye(4)
    out[:3, :3] = Rc @ R.T
    out[:3, 3] = s * tc - Rc @ R.T @ t
    return out
