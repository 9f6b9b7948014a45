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
from stages.jit import njit  # numba's, compiled on first call

from schemas.calibration import StereoCalibration
from stages.camera import _distort_one, undistort_normalised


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


#: Grid spacing (px on the full sensor) of the precomputed undistortion map.
MAP_STEP_PX = 16
#: Newton steps that polish a mapped point to the exact inverse distortion:
#: the map's bilinear guess starts so close that one step (Newton's error
#: squares at each) lands where ``rectify_points``' eight from scratch do,
#: far below a pixel's precision (test_profile_kernel holds the two equal
#: to 1e-9 px).
MAP_NEWTON_STEPS = 1
_NEWTON_H = 1e-7


@dataclass(frozen=True, eq=False)
class RectificationMap:
    """A rig's rectification as arrays for the compiled per-frame kernel:
    per camera (0 left, 1 right) its intrinsics, distortion (8 terms), the
    rectifying rotation and projection, the stored window's corner, and the
    ideal normalised coordinates (x, y) of the undistorted sensor on a grid
    of ``step_px`` (nodes at -step, 0, step, ... past the sensor's far edge).
    """

    step_px: float
    K: np.ndarray        # (2, 3, 3)
    dist: np.ndarray     # (2, 8)
    rot: np.ndarray      # (2, 3, 3)
    proj: np.ndarray     # (2, 3, 4)
    window: np.ndarray   # (2, 2) x0, y0 (px, full sensor)
    grid: np.ndarray     # (2, 2, rows, cols): x, y at the nodes


def rectification_map(rect: Rectification, step_px: int = MAP_STEP_PX) -> RectificationMap:
    """Precompute ``rect`` for ``rectify_mapped`` (a few ms per rig)."""
    w, h = (int(s) for s in rect.calib.image_size)
    gx = np.arange(-1, int(np.ceil(w / step_px)) + 2) * float(step_px)
    gy = np.arange(-1, int(np.ceil(h / step_px)) + 2) * float(step_px)
    X, Y = np.meshgrid(gx, gy)
    K, dist, grid = [], [], []
    for cam in (rect.calib.left, rect.calib.right):
        d = np.zeros(8)
        d[:len(cam.dist)] = cam.dist
        xy = undistort_normalised(np.stack([X.ravel(), Y.ravel()], axis=-1), cam.K, cam.dist)
        grid.append(xy.T.reshape(2, *X.shape))
        K.append(np.asarray(cam.K, np.float64))
        dist.append(d)
    win = np.array([rect.windows["left"], rect.windows["right"]], np.float64)
    return RectificationMap(float(step_px), np.stack(K), np.stack(dist),
                            np.stack([rect.R1, rect.R2]).astype(np.float64),
                            np.stack([rect.P1, rect.P2]).astype(np.float64), win,
                            np.ascontiguousarray(np.stack(grid)))


@njit(cache=True, nogil=True)
def rectify_mapped(cam, col, row, step, K, dist, rot, proj, window, grid):
    """One stored-image point (px) of camera ``cam`` -> rectified (u, v) px:
    the map's bilinear guess, polished by Newton steps on the distortion
    model (the same fixed point ``rectify_points`` reaches). NaN in, NaN out."""
    if not (col == col and row == row):
        return np.nan, np.nan
    X = col + window[cam, 0]
    Y = row + window[cam, 1]
    fy = (Y - K[cam, 1, 2]) / K[cam, 1, 1]
    fx = (X - K[cam, 0, 2] - K[cam, 0, 1] * fy) / K[cam, 0, 0]
    gr, gc = grid.shape[2], grid.shape[3]
    a = X / step + 1.0
    b = Y / step + 1.0
    i = min(max(int(np.floor(a)), 0), gc - 2)
    j = min(max(int(np.floor(b)), 0), gr - 2)
    s, t = a - i, b - j
    x = ((1 - s) * (1 - t) * grid[cam, 0, j, i] + s * (1 - t) * grid[cam, 0, j, i + 1]
         + (1 - s) * t * grid[cam, 0, j + 1, i] + s * t * grid[cam, 0, j + 1, i + 1])
    y = ((1 - s) * (1 - t) * grid[cam, 1, j, i] + s * (1 - t) * grid[cam, 1, j, i + 1]
         + (1 - s) * t * grid[cam, 1, j + 1, i] + s * t * grid[cam, 1, j + 1, i + 1])
    k1, k2, p1, p2 = dist[cam, 0], dist[cam, 1], dist[cam, 2], dist[cam, 3]
    k3, k4, k5, k6 = dist[cam, 4], dist[cam, 5], dist[cam, 6], dist[cam, 7]
    h = _NEWTON_H
    for _ in range(MAP_NEWTON_STEPS):
        gx, gy = _distort_one(x, y, k1, k2, p1, p2, k3, k4, k5, k6)
        ex, ey = gx - fx, gy - fy
        ax, ay = _distort_one(x + h, y, k1, k2, p1, p2, k3, k4, k5, k6)
        bx, by = _distort_one(x, y + h, k1, k2, p1, p2, k3, k4, k5, k6)
        j11, j21 = (ax - gx) / h, (ay - gy) / h
        j12, j22 = (bx - gx) / h, (by - gy) / h
        det = j11 * j22 - j12 * j21
        x, y = x - (j22 * ex - j12 * ey) / det, y - (-j21 * ex + j11 * ey) / det
    r0 = rot[cam, 0, 0] * x + rot[cam, 0, 1] * y + rot[cam, 0, 2]
    r1 = rot[cam, 1, 0] * x + rot[cam, 1, 1] * y + rot[cam, 1, 2]
    r2 = rot[cam, 2, 0] * x + rot[cam, 2, 1] * y + rot[cam, 2, 2]
    i0 = proj[cam, 0, 0] * r0 + proj[cam, 0, 1] * r1 + proj[cam, 0, 2] * r2
    i1 = proj[cam, 1, 0] * r0 + proj[cam, 1, 1] * r1 + proj[cam, 1, 2] * r2
    i2 = proj[cam, 2, 0] * r0 + proj[cam, 2, 1] * r1 + proj[cam, 2, 2] * r2
    return i0 / i2, i1 / i2


def rectify_points_mapped(rmap: RectificationMap, camera: str, cols: np.ndarray,
                          rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``rectify_points`` through the precomputed map (same result to
    rounding)."""
    cam = 0 if camera == "left" else 1
    u = np.empty(np.shape(cols))
    v = np.empty(np.shape(cols))
    _rectify_many(cam, np.asarray(cols, np.float64).ravel(), np.asarray(rows, np.float64).ravel(),
                  rmap.step_px, rmap.K, rmap.dist, rmap.rot, rmap.proj, rmap.window, rmap.grid,
                  u.reshape(-1), v.reshape(-1))
    return u, v


@njit(cache=True, nogil=True)
def _rectify_many(cam, cols, rows, step, K, dist, rot, proj, window, grid, u, v):
    for k in range(cols.shape[0]):
        u[k], v[k] = rectify_mapped(cam, cols[k], rows[k], step, K, dist, rot, proj, window, grid)
