"""3D points from rectified line points: stereo disparity, or one camera's
ray against the laser plane. Points come out in the turntable frame (mm)."""
from __future__ import annotations

import numpy as np

from stages.geometry import camera_to_world
from stages.frame.rectify import Rectification


def stereo_points(rect: Rectification, u_left: np.ndarray, u_right: np.ndarray) -> np.ndarray:
    """(rows, 3) points in the rectified left camera frame (mm) from the
    columns of the line in both rectified images at each row; NaN where
    either is NaN or the disparity is not positive."""
    rows = np.arange(u_left.size, dtype=np.float64)
    d = u_left - u_right
    h = np.stack([u_left, rows, d, np.ones_like(d)], axis=-1) @ rect.Q.T
    with np.errstate(invalid="ignore", divide="ignore"):
        xyz = h[:, :3] / h[:, 3:4]
    xyz[~(d > 0)] = np.nan
    return xyz


def ray_plane_points(rect: Rectification, camera: str, u: np.ndarray,
                     plane: tuple[np.ndarray, float]) -> np.ndarray:
    """(rows, 3) points in the rectified left frame (mm) where each row's ray
    of ``camera`` meets the plane ``n . X = d`` (rectified left frame)."""
    normal, dist = plane
    rows = np.arange(u.size, dtype=np.float64)
    f = rect.P1[0, 0]
    cx, cy = rect.P1[0, 2], rect.P1[1, 2]
    centre = np.zeros(3) if camera == "left" else np.array([rect.baseline_mm, 0.0, 0.0])
    ray = np.stack([(u - cx) / f, (rows - cy) / f, np.ones_like(u)], axis=-1)
    if camera == "right":
        ray[:, 0] = (u - rect.P2[0, 2]) / f
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (dist - normal @ centre) / (ray @ normal)
    return centre + ray * t[:, None]


def to_world(rect: Rectification, xyz_rect: np.ndarray, r_cw: np.ndarray,
             t_cw: np.ndarray) -> np.ndarray:
    """Rectified left frame -> left camera -> turntable frame (mm)."""
    return camera_to_world(xyz_rect @ rect.R1, r_cw, t_cw)
