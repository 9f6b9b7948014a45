"""Pinhole projection with OpenCV's distortion model, vectorised in numpy."""
from __future__ import annotations

import numpy as np


def project(points_cam: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Project (..., 3) camera-frame points (mm) to distorted pixels (..., 2).

    Distortion is OpenCV's ``k1 k2 p1 p2 [k3 [k4 k5 k6]]``; points at or
    behind the camera give NaN.
    """
    d = np.zeros(8)
    d[: len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    z = points_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(z > 0, points_cam[..., 0] / z, np.nan)
        y = np.where(z > 0, points_cam[..., 1] / z, np.nan)
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return np.stack([u, v], axis=-1)
