"""Pinhole projection with OpenCV's distortion model, vectorised in numpy."""
from __future__ import annotations

import numpy as np
from stages.jit import njit  # numba's, compiled on first call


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


@njit(cache=True, nogil=True)
def _undistort_points(xd, yd, d, iterations, h, x_out, y_out):
    """Newton steps per point, the same arithmetic as the numpy form."""
    k1, k2, p1, p2, k3, k4, k5, k6 = d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]
    for i in range(xd.shape[0]):
        x, y = xd[i], yd[i]
        for _ in range(iterations):
            fx, fy = _distort_one(x, y, k1, k2, p1, p2, k3, k4, k5, k6)
            ex, ey = fx - xd[i], fy - yd[i]
            ax, ay = _distort_one(x + h, y, k1, k2, p1, p2, k3, k4, k5, k6)
            bx, by = _distort_one(x, y + h, k1, k2, p1, p2, k3, k4, k5, k6)
            j11, j21 = (ax - fx) / h, (ay - fy) / h
            j12, j22 = (bx - fx) / h, (by - fy) / h
            det = j11 * j22 - j12 * j21
            x, y = x - (j22 * ex - j12 * ey) / det, y - (-j21 * ex + j11 * ey) / det
        x_out[i] = x
        y_out[i] = y


@njit(cache=True, nogil=True, inline="always")
def _distort_one(x, y, k1, k2, p1, p2, k3, k4, k5, k6):
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def undistort_normalised(uv: np.ndarray, K: np.ndarray, dist: np.ndarray,
                         iterations: int = 8) -> np.ndarray:
    """Invert the distortion: distorted pixels (n, 2) -> ideal normalised
    coordinates (n, 2), by Newton steps on the forward model (a numerical
    Jacobian), accurate to far below 1e-6 px for lens-like distortion."""
    d = np.zeros(8)
    d[: len(dist)] = dist
    uv = np.asarray(uv, dtype=np.float64)
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = np.empty_like(xd), np.empty_like(yd)
    # One compiled pass per point (the numpy form made 24 temporaries of
    # every coordinate per call: a millisecond a camera per frame).
    _undistort_points(np.ascontiguousarray(xd), np.ascontiguousarray(yd), d, int(iterations),
                      1e-7, x, y)
    return np.stack([x, y], axis=-1)
