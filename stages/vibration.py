"""Vibration cancellation (thesis chapter 4), as a part-level correction.

Each frame measures a reference on the part's top outer edge: its height and
the radial position of the laser points just below it (``stages.profile``).
Against the steady state -- a running median over neighbouring frames, which
keeps the part's real shape (ovality, run-out) and drops frame-to-frame
shake -- the difference is the frame's shift, and the frame's points are moved
back by it.
"""
from __future__ import annotations

import numpy as np


def steady_state(signal: np.ndarray, half_window: int, circular: bool) -> np.ndarray:
    """Running median (NaN-aware) over +-``half_window`` samples."""
    n = signal.size
    if circular:
        pad = np.concatenate([signal[-half_window:], signal, signal[:half_window]])
    else:
        pad = np.pad(signal, half_window, mode="reflect")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half_window + 1)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(win, axis=1)[:n]


def estimate_shifts(reference: np.ndarray, half_window: int = 12, circular: bool = True,
                    max_shift_mm: float = 2.0) -> np.ndarray:
    """Per-frame shift (frames, 3) in the turntable frame (mm).

    Parameters
    ----------
    reference:
        (frames, 2): radial x (mm) and height z (mm) of each frame's top edge.
    half_window:
        Frames either side in the steady-state median.
    circular:
        The scan covers a full revolution (the median wraps around).
    max_shift_mm:
        Larger differences are not vibration (a bad reference): no correction.
    """
    frames = reference.shape[0]
    shifts = np.zeros((frames, 3))
    if frames < 2 * half_window + 1:
        return shifts
    for axis, column in ((0, 0), (2, 1)):
        sig = reference[:, column]
        d = sig - steady_state(sig, half_window, circular)
        d[~np.isfinite(d) | (np.abs(d) > max_shift_mm)] = 0.0
        shifts[:, axis] = d
    return shifts
