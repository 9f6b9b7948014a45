"""A part unwrapped into a range image over (frame, height bin).

Each frame's laser profile is one column of the drum's surface; binning its
points by height and taking the median radius of each bin gives a regular
image ``radius[frame, z_bin]`` (mm) in which a dent is a dark blob whatever
the drum's radius. Medians are computed for all bins at once by sorting.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from stages.jit import njit  # numba's, compiled on first call


@dataclass(frozen=True)
class RangeImage:
    """Median radius (mm) per (frame, height bin).

    Attributes
    ----------
    radius:
        (frames, n_z) float32 median radius from the axis (mm), NaN where the
        bin holds no point.
    z_mm:
        (n_z,) height of each bin centre (mm).
    angle_rad:
        (frames,) part-frame angle of each frame's profile (rad, in [0, 2 pi)):
        the laser plane is at turntable angle 0, so frame ``k`` sees part angle
        ``-theta_k``.
    arc_mm_per_frame:
        Surface arc between consecutive frames at the median radius (mm).
    z_step_mm:
        Bin height (mm).
    """

    radius: np.ndarray
    z_mm: np.ndarray
    angle_rad: np.ndarray
    arc_mm_per_frame: float
    z_step_mm: float


def binned_median(ids: np.ndarray, values: np.ndarray, n_bins: int) -> np.ndarray:
    """Median of ``values`` per integer bin id, NaN for empty bins.

    Parameters
    ----------
    ids:
        (n,) integer bin of each value, in ``[0, n_bins)``.
    values:
        (n,) values (any unit).
    n_bins:
        Number of bins.

    Returns
    -------
    (n_bins,) float64 medians (the mean of the two middle values for an even
    count).
    """
    ids = np.asarray(ids, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    out = np.full(n_bins, np.nan)
    if ids.size == 0:
        return out
    if ids.min() < 0 or ids.max() >= n_bins:
        raise ValueError(f"bin ids must lie in [0, {n_bins})")
    counts = np.bincount(ids, minlength=n_bins)
    _binned_median(ids, values, counts, out)
    return out


@njit(cache=True, nogil=True)
def _binned_median(ids, values, counts, out):
    """Counting sort of the values into their bins, then each bin's median
    from its few values (linear in the number of points)."""
    n_bins = counts.size
    starts = np.zeros(n_bins + 1, np.int64)
    for b in range(n_bins):
        starts[b + 1] = starts[b] + counts[b]
    fill = starts[:-1].copy()
    grouped = np.empty(values.size, np.float64)
    for i in range(values.size):
        b = ids[i]
        grouped[fill[b]] = values[i]
        fill[b] += 1
    for b in range(n_bins):
        c = counts[b]
        if c == 0:
            continue
        s0 = starts[b]
        if c <= 32:  # a few values a bin: insertion sort in place, no allocation
            for i in range(s0 + 1, s0 + c):
                v = grouped[i]
                k = i
                while k > s0 and grouped[k - 1] > v:
                    grouped[k] = grouped[k - 1]
                    k -= 1
                grouped[k] = v
            out[b] = 0.5 * (grouped[s0 + (c - 1) // 2] + grouped[s0 + c // 2])
        else:
            seg = np.sort(grouped[s0:s0 + c])
            out[b] = 0.5 * (seg[(c - 1) // 2] + seg[c // 2])


def unwrap(xyz_part: np.ndarray, angles_rad: np.ndarray, z_step_mm: float = 0.2,
           z_range: tuple[float, float] | None = None,
           axis_offset: tuple[float, float] = (0.0, 0.0)) -> RangeImage:
    """Unwrap part-frame profiles into a :class:`RangeImage`.

    Parameters
    ----------
    xyz_part:
        (frames, rows, 3) points in the part frame (mm), NaN where none (see
        :func:`stages.part.merge.to_part_frame`).
    angles_rad:
        (frames,) turntable angle of each frame (rad).
    z_step_mm:
        Height of a bin (mm).
    z_range:
        (z_min, z_max) heights covered (mm); the finite points' extent if None.
    axis_offset:
        (x, y) of the axis in the part frame (mm); radii are measured from it.

    Returns
    -------
    RangeImage
    """
    xyz = np.asarray(xyz_part, dtype=np.float64)
    theta = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or theta.shape[0] != xyz.shape[0]:
        raise ValueError(f"need (frames, rows, 3) points and (frames,) angles, "
                         f"got {xyz.shape} and {theta.shape}")
    if z_step_mm <= 0:
        raise ValueError(f"z_step_mm must be positive, got {z_step_mm}")
    frames = xyz.shape[0]
    ok = np.isfinite(xyz).all(axis=2)
    k = np.broadcast_to(np.arange(frames)[:, None], ok.shape)[ok]
    p = xyz[ok]
    if z_range is None:
        z_range = (float(p[:, 2].min()), float(p[:, 2].max())) if len(p) else (0.0, z_step_mm)
    z0, z1 = z_range
    n_z = max(1, int(np.ceil((z1 - z0) / z_step_mm - 1e-9)))
    j = np.floor((p[:, 2] - z0) / z_step_mm).astype(np.int64)
    inside = (j >= 0) & (j < n_z)
    r = np.hypot(p[:, 0] - axis_offset[0], p[:, 1] - axis_offset[1])
    radius = binned_median(k[inside] * n_z + j[inside], r[inside], frames * n_z)
    radius = radius.reshape(frames, n_z).astype(np.float32)
    dtheta = float(np.median(np.abs(np.diff(theta)))) if frames > 1 else 0.0
    r_med = float(np.nanmedian(radius)) if np.isfinite(radius).any() else 0.0
    return RangeImage(radius=radius, z_mm=z0 + (np.arange(n_z) + 0.5) * z_step_mm,
                      angle_rad=np.mod(-theta, 2 * np.pi), arc_mm_per_frame=r_med * dtheta,
                      z_step_mm=float(z_step_mm))


def row_spacing_mm(xyz: np.ndarray) -> float:
    """Median height step (mm) between neighbouring rows of the profiles."""
    dz = np.abs(np.diff(xyz[..., 2], axis=1))
    dz = dz[np.isfinite(dz)]
    return float(np.median(dz)) if dz.size else float("nan")


def golden_z_step(row_spacings_mm: list[float], rows_per_bin: float = 2.0,
                  minimum_mm: float = 0.2) -> float:
    """Height bin (mm) of a golden's map: ``rows_per_bin`` profile rows per
    bin (a median needs a few points; finer bins are noise), at least
    ``minimum_mm``."""
    spacing = np.nanmedian(np.asarray(row_spacings_mm, dtype=float))
    if not np.isfinite(spacing):
        return 1.0
    return float(max(minimum_mm, round(rows_per_bin * spacing / 0.05) * 0.05))
