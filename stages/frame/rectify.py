"""Stereo rectification of detected line points (not of whole images).

The detector runs on the stored (distorted) rows, where the line is sharp and
nothing has been resampled; only its centres are mapped into the rectified
frame, which costs a few thousand point transforms per frame instead of two
full-image remaps, and is exact where a remap would interpolate pixels.
``rectified_rows`` then resamples the mapped polyline at integer rectified
rows, so that left and right points on the same row are conjugate.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from schemas.calibration import StereoCalibration
from stages.camera import undistort_normalised


@dataclass(frozen=True, eq=False)
class Rectification:
    """Rectifying rotations and projections (OpenCV ``stereoRectify``) of a
    rig, with the stored-image windows of a scan (px on the full sensor)."""

    calib: StereoCalibration
    windows: dict[str, tuple[int, int]]
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray

    @property
    def rows(self) -> int:
        return int(self.calib.image_size[1])

    @property
    def focal_px(self) -> float:
        return float(self.P1[0, 0])

    @property
    def baseline_mm(self) -> float:
        return float(-self.P2[0, 3] / self.P2[0, 0])


def stereo_rectification(calib: StereoCalibration,
                         windows: dict[str, tuple[int, int]]) -> Rectification:
    """Rectification of a rig: both principal points equal (zero disparity at
    infinity), the full sensor size kept."""
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        calib.left.K, calib.left.dist, calib.right.K, calib.right.dist,
        tuple(calib.image_size), calib.R, calib.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    return Rectification(calib, dict(windows), r1, r2, p1, p2, q)


def rectify_points(rect: Rectification, camera: str, cols: np.ndarray,
                   rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map stored-image points (px) of one camera to rectified pixels (px).

    NaN columns stay NaN.
    """
    cam = rect.calib.left if camera == "left" else rect.calib.right
    rot, proj = (rect.R1, rect.P1) if camera == "left" else (rect.R2, rect.P2)
    x0, y0 = rect.windows[camera]
    ok = np.isfinite(cols)
    u = np.full(cols.shape, np.nan)
    v = np.full(cols.shape, np.nan)
    if ok.any():
        pts = np.stack([cols[ok] + x0, rows[ok] + y0], axis=-1).astype(np.float64)
        xy = undistort_normalised(pts, cam.K, cam.dist)
        ray = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1) @ rot.T
        img = ray @ proj[:, :3].T
        u[ok], v[ok] = img[:, 0] / img[:, 2], img[:, 1] / img[:, 2]
    return u, v


def rectified_rows(u: np.ndarray, v: np.ndarray, flags: np.ndarray, n_rows: int,
                   max_step_px: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Resample a rectified polyline at integer rows.

    Parameters
    ----------
    u, v:
        Rectified coordinates (px) of the line's point in each stored row,
        NaN where the detector found none.
    flags:
        The detector's flags per stored row.
    n_rows:
        Rows of the rectified image.
    max_step_px:
        Two stored rows whose columns differ by more than this straddle a
        height jump: no point is interpolated between them (it would lie
        on neither surface).

    Returns
    -------
    u_rows, flags_rows:
        The line's column at each rectified row (NaN where no two points of
        adjacent stored rows bracket it), and the flags of the stored rows
        around it.
    """
    target = np.arange(n_rows, dtype=np.float64)
    idx = np.flatnonzero(np.isfinite(u))
    out_u = np.full(n_rows, np.nan)
    out_f = np.zeros(n_rows, flags.dtype)
    if idx.size < 2:
        out_f[:] = flags.max() if flags.size else 0
        return out_u, out_f
    vv = v[idx]
    order = np.argsort(vv, kind="stable")
    idx, vv = idx[order], vv[order]
    pos = np.minimum(np.searchsorted(vv, target, side="right") - 1, idx.size - 2)
    inside = (target >= vv[0]) & (target <= vv[-1])
    p = np.clip(pos, 0, idx.size - 2)
    adjacent = (np.abs(idx[p + 1] - idx[p]) == 1) & (np.abs(u[idx[p + 1]] - u[idx[p]]) <= max_step_px)
    use = inside & adjacent
    t = (target - vv[p]) / np.maximum(vv[p + 1] - vv[p], 1e-9)
    out_u[use] = (u[idx[p]] * (1 - t) + u[idx[p + 1]] * t)[use]
    # Flags: of the bracketing rows where a point is, else of the nearest row.
    near = np.clip(np.rint(np.interp(target, vv, idx.astype(float))).astype(int), 0, u.size - 1)
    out_f[:] = flags[near]
    out_f[use] = (flags[idx[p]] | flags[idx[p + 1]])[use]
    return out_u, out_f
