"""The laser sheet as a plane, fitted from a frame's own stereo points."""
from __future__ import annotations

import numpy as np


def fit_plane(points: np.ndarray, iterations: int = 3, clip_sigma: float = 3.0,
              min_points: int = 50) -> tuple[np.ndarray, float] | None:
    """Robust least-squares plane ``n . X = d`` through (n, 3) points (mm).

    Each iteration drops points farther than ``clip_sigma`` robust sigmas
    (from the median absolute deviation) and refits. Returns None when fewer
    than ``min_points`` finite points remain.
    """
    pts = points[np.all(np.isfinite(points), axis=1)]
    if pts.shape[0] < min_points:
        return None
    keep = np.ones(pts.shape[0], bool)
    normal, dist = np.array([1.0, 0.0, 0.0]), 0.0
    for _ in range(iterations + 1):
        sel = pts[keep]
        if sel.shape[0] < min_points:
            return None
        centre = sel.mean(axis=0)
        _, _, vt = np.linalg.svd(sel - centre, full_matrices=False)
        normal = vt[2]
        dist = float(normal @ centre)
        resid = np.abs(pts @ normal - dist)
        mad = np.median(resid[keep]) * 1.4826 + 1e-6
        keep = resid <= clip_sigma * mad
    return normal, dist


def plane_residual(points: np.ndarray, plane: tuple[np.ndarray, float]) -> np.ndarray:
    """Signed distance (mm) of each point from the plane."""
    normal, dist = plane
    return points @ normal - dist
