"""The contract's coordinate frames (section 3) as arithmetic.

The turntable frame: origin on the axis in the table-top plane, +Z along the
axis (up), +X horizontal from the axis toward the midpoint of the two camera
centres, +Y = Z x X. ``X_left = R_cw @ p_world + t_cw``.
"""
from __future__ import annotations

import numpy as np

from schemas.calibration import StereoCalibration


def right_camera_centre(R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Centre of the right camera in the left camera's frame (mm)."""
    return -R.T @ T


def turntable_frame(calib: StereoCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the turntable frame in the left camera's frame.

    Returns
    -------
    R_cw, t_cw:
        Rotation (3x3) and translation (mm) with ``X_left = R_cw @ p + t_cw``.
    """
    z = calib.turntable.axis / np.linalg.norm(calib.turntable.axis)
    origin = calib.turntable.origin
    midpoint = 0.5 * right_camera_centre(calib.R, calib.T)
    v = midpoint - origin
    x = v - (v @ z) * z
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("the camera midpoint lies on the turntable axis; +X is undefined")
    x = x / norm
    y = np.cross(z, x)
    return np.column_stack([x, y, z]), origin.astype(np.float64)


def rot_z(theta: float) -> np.ndarray:
    """Rotation by ``theta`` (rad) about +Z."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_to_camera(points: np.ndarray, R_cw: np.ndarray, t_cw: np.ndarray) -> np.ndarray:
    """Map (..., 3) points from the turntable frame to a camera frame (mm)."""
    return points @ R_cw.T + t_cw


def camera_to_world(points: np.ndarray, R_cw: np.ndarray, t_cw: np.ndarray) -> np.ndarray:
    """Map (..., 3) points from a camera frame to the turntable frame (mm)."""
    return (points - t_cw) @ R_cw
