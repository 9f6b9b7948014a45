"""Profiles of a part (turntable frame, one per frame) into one part-frame cloud.

A part point ``p`` appears at ``Rz(theta_k) p`` in the turntable frame at
frame ``k`` (contract section 3), so frame ``k``'s points are brought back by
``Rz(-theta_k)``. Everything is one batched matrix product, no loop per frame.
"""
from __future__ import annotations

import numpy as np
from stages.jit import njit  # numba's, compiled on first call


def _check_profiles(xyz: np.ndarray, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xyz = np.asarray(xyz)
    angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise ValueError(f"profiles must be (frames, rows, 3), got shape {xyz.shape}")
    if angles.shape[0] != xyz.shape[0]:
        raise ValueError(f"{angles.shape[0]} angles for {xyz.shape[0]} frames")
    return xyz, angles


def to_part_frame(xyz: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """Rotate each frame's profile into the part frame.

    Parameters
    ----------
    xyz:
        (frames, rows, 3) points in the turntable frame (mm), NaN where a row
        has no point.
    angles_rad:
        (frames,) turntable angle ``theta_k`` of each frame (rad).

    Returns
    -------
    (frames, rows, 3) float64 points in the part frame (mm), NaN kept.
    """
    xyz, theta = _check_profiles(xyz, angles_rad)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x, y = xyz[..., 0].astype(np.float64), xyz[..., 1].astype(np.float64)
    # Rz(-theta) = [[c, s], [-s, c]] on (x, y); z is unchanged.
    return np.stack([c * x + s * y, -s * x + c * y, xyz[..., 2].astype(np.float64)], axis=-1)


@njit(cache=True, nogil=True)
def _finite_part_points(xyz, c, s, out, frames):
    n = 0
    for k in range(xyz.shape[0]):
        for r in range(xyz.shape[1]):
            x, y, z = xyz[k, r, 0], xyz[k, r, 1], xyz[k, r, 2]
            if np.isfinite(x) and np.isfinite(y) and np.isfinite(z):
                xf, yf = np.float64(x), np.float64(y)
                out[n, 0] = c[k] * xf + s[k] * yf
                out[n, 1] = -s[k] * xf + c[k] * yf
                out[n, 2] = np.float64(z)
                frames[n] = k
                n += 1
    return n


def part_points(xyz: np.ndarray, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The finite points of a part in the part frame, (n, 3) float64 mm, and
    the frame each came from (n,) int64: ``to_part_frame`` without its NaN
    rows, in one pass (no (frames, rows, 3) float64 temporary)."""
    xyz, theta = _check_profiles(xyz, angles_rad)
    src = np.ascontiguousarray(xyz)
    out = np.empty((src.shape[0] * src.shape[1], 3))
    frames = np.empty(src.shape[0] * src.shape[1], np.int64)
    n = _finite_part_points(src, np.cos(theta), np.sin(theta), out, frames)
    return out[:n], frames[:n]


def merge_cloud(xyz: np.ndarray, angles_rad: np.ndarray, stride: int = 1) -> np.ndarray:
    """All finite points of a part in the part frame.

    Parameters
    ----------
    xyz:
        (frames, rows, 3) profiles in the turntable frame (mm).
    angles_rad:
        (frames,) turntable angles (rad).
    stride:
        Keep every ``stride``-th frame and row (1 keeps all).

    Returns
    -------
    (n, 3) float64 points (mm), frame-major order.
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    xyz, theta = _check_profiles(xyz, angles_rad)
    part = to_part_frame(xyz[::stride, ::stride], theta[::stride])
    flat = part.reshape(-1, 3)
    return flat[np.isfinite(flat).all(axis=1)]
