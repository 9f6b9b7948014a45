"""Accuracy of profiles against a simulated drum's truth (mm)."""
from __future__ import annotations

import numpy as np

from stages.geometry import rot_z
from stages.render.drum import DrumSpec


def radial_errors(xyz: np.ndarray, theta: np.ndarray, shake: np.ndarray, drum: DrumSpec,
                  step_guard_mm: float = 0.5) -> np.ndarray:
    """Signed radial error (mm) of profile points against the true surface.

    Parameters
    ----------
    xyz:
        (frames, rows, 3) points in the turntable frame (mm).
    theta:
        (frames,) turntable angle of each frame (rad).
    shake:
        (frames, 3) true per-frame displacement of the part (mm), removed
        before comparing (zeros when the profiles are already corrected).
    drum:
        The true drum.
    step_guard_mm:
        Points within this height of a radial step (the flange's underside,
        where the surface is horizontal and a radial error means nothing)
        give NaN.
    """
    out = np.full(xyz.shape[:2], np.nan)
    for k in range(xyz.shape[0]):
        p = (xyz[k].astype(np.float64) - shake[k]) @ rot_z(-theta[k]).T
        q = drum.placement.to_design(p)
        phi = np.arctan2(q[:, 1], q[:, 0])
        r = drum.radius(phi, q[:, 2])
        lo = drum.radius(phi, q[:, 2] - step_guard_mm, holes=False)
        hi = drum.radius(phi, q[:, 2] + step_guard_mm, holes=False)
        flat = np.abs(hi - lo) < 0.5 * max(drum.flange_step_mm, 1e-9)
        out[k] = np.where(flat, np.hypot(q[:, 0], q[:, 1]) - r, np.nan)
    return out


def laser_sheet(r_rect: np.ndarray, world: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The simulator's laser sheet (the turntable frame's y = 0 plane) in the
    rectified left frame, as the profile's plane is: (nx, ny, nz, d) with
    ``n . x = d`` (mm).

    Parameters
    ----------
    r_rect:
        The left camera's rectifying rotation (``Rectification.R1``).
    world:
        ``(R_cw, t_cw)`` of the turntable frame in the left camera frame.
    """
    r_cw, t_cw = world
    e_y = np.array([0.0, 1.0, 0.0])
    n = r_rect @ r_cw @ e_y
    return np.array([*n, float((r_cw @ e_y) @ np.asarray(t_cw, float).reshape(3))])

