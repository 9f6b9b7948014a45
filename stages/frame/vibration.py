"""Vibration cancellation (thesis chapter 4), as a part-level correction.

Each frame measures a reference on the part's top outer edge: the image row
of the edge itself (the part against the dark background, averaged over many
columns, subpixel), its depth, and the radial position of the laser points
just below it (``stages.frame.profile``). Against the steady state -- a running
trimmed mean over neighbouring frames, which keeps the part's real shape (ovality,
run-out) and drops frame-to-frame shake -- the differences give the frame's
shift toward the cameras (x) and along the axis (z), and the frame's points
are moved back by it. A sideways shift (y) moves neither the laser points nor
the edge measurably and is not corrected (the thesis's method cannot either).
"""
from __future__ import annotations

import warnings

import numpy as np


#: Share of each window's samples left out at either end of the steady
#: state's trimmed mean: 0.25, the interquartile mean, is off by about
#: 1.1 sigma / sqrt(2w+1) against the median's 1.25 and bends with a
#: 0.1 mm oval by 0.0034 mm over the turn against the median's 0.0032
#: (the 10 % trimmed mean: 1.04 and 0.0039).
STEADY_TRIM = 0.25


def steady_state(signal: np.ndarray, half_window: int, circular: bool,
                 trim: float = STEADY_TRIM) -> np.ndarray:
    """Running trimmed mean (NaN-aware) over +-``half_window`` samples:
    ``trim`` of each window's finite samples dropped at either end
    (``STEADY_TRIM``); a few bad references do not pull it, and
    ``trim=0.5`` is the running median."""
    n = signal.size
    if circular:
        pad = np.concatenate([signal[-half_window:], signal, signal[:half_window]])
    else:
        pad = np.pad(signal, half_window, mode="reflect")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half_window + 1)[:n]
    if trim >= 0.5:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(win, axis=1)
    ordered = np.sort(win, axis=1)                      # NaN last
    m = np.isfinite(ordered).sum(axis=1)
    k = np.floor(trim * m).astype(np.int64)
    csum = np.concatenate([np.zeros((n, 1)), np.cumsum(np.nan_to_num(ordered), axis=1)], axis=1)
    rows = np.arange(n)
    kept = m - 2 * k
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (csum[rows, m - k] - csum[rows, k]) / kept
    out[kept <= 0] = np.nan
    return out


def _step_row(prof: np.ndarray, smooth_rows: int) -> float:
    """Subpixel row of the strongest dark-to-bright step of a row profile."""
    k = np.ones(2 * smooth_rows + 1, np.float32) / (2 * smooth_rows + 1)
    sm = np.convolve(prof, k, mode="same")
    grad = np.diff(sm)
    i = int(np.argmax(grad[smooth_rows:-smooth_rows])) + smooth_rows
    if i + 9 > prof.size:  # the step is at the profile's end: no bright side to measure
        return float("nan")
    lo = float(np.mean(prof[max(i - 8, 0): max(i - 3, 1)]))
    hi = float(np.mean(prof[i + 4: i + 9]))
    if not hi > lo:
        return float("nan")
    mid = 0.5 * (lo + hi)
    for j in range(max(i - 4, 0), min(i + 5, prof.size - 1)):
        if prof[j] < mid <= prof[j + 1]:
            return j + (mid - prof[j]) / (prof[j + 1] - prof[j])
    return float("nan")


def edge_row(image: np.ndarray, line: np.ndarray, group_px: int = 16,
             exclude_px: float = 15.0, smooth_rows: int = 2, search_rows: int = 60) -> float:
    """Subpixel image row (px, stored image) of the part's top outer edge
    where the laser sheet meets it.

    The edge is found in groups of ``group_px`` columns (the strongest
    dark-to-bright step of each group's mean row profile, leaving out columns
    within ``exclude_px`` of the laser), a parabola ``v(u)`` is fitted to the
    groups, and it is read at the laser's column at the top of the line
    (``line``: the detected centre per row). There the edge point lies in the
    laser sheet, so a sideways shake of the part does not move it; elsewhere
    the rim's slope in the image would. Only ``search_rows`` rows either
    side of the line's first row are searched. NaN if it cannot be found.
    """
    ok = np.flatnonzero(np.isfinite(line))
    if ok.size < 10:
        return float("nan")
    u_top = float(np.median(line[ok[:10]]))
    # The edge is where the line begins: look only in rows around there.
    r0 = max(int(ok[0]) - search_rows, 0)
    image = image[r0:int(ok[0]) + search_rows]
    rows, cols = image.shape
    us, vs = [], []
    for c0 in range(0, cols - group_px + 1, group_px):
        centre = c0 + 0.5 * (group_px - 1)
        if abs(centre - u_top) <= exclude_px + 0.5 * group_px:
            continue
        v = _step_row(image[:, c0:c0 + group_px].astype(np.float32).mean(axis=1), smooth_rows)
        if np.isfinite(v):
            us.append(centre)
            vs.append(v)
    if len(us) < 4:
        return float("nan")
    u, v = np.asarray(us), np.asarray(vs)
    keep = np.ones(u.size, bool)
    for _ in range(3):
        coef = np.polyfit(u[keep] - u_top, v[keep], 2)
        resid = np.abs(np.polyval(coef, u - u_top) - v)
        new = resid <= max(3.0 * np.median(resid[keep]) * 1.4826, 0.05)
        if new.sum() < 4 or np.array_equal(new, keep):
            break
        keep = new
    return float(np.polyval(coef, 0.0)) + r0


#: Half width of the steady-state median as a turn angle (deg): 100 frames
#: at the thesis's 2500 pulses. Fixed in frames instead, a coarser encoder
#: widens it in angle and the median bends with the part's own shape: at
#: 1000 pulses (+-36 deg) a 0.1 mm oval's 2-UPR form leaked 0.0096 mm into
#: the "vibration" and was taken off the profiles (a tenth of the ovality).
STEADY_WINDOW_DEG = 14.4


def steady_window_frames(pulses_per_rev: int) -> int:
    """``STEADY_WINDOW_DEG`` in frames for an encoder of ``pulses_per_rev``."""
    return max(1, int(round(STEADY_WINDOW_DEG / 360.0 * pulses_per_rev)))


def estimate_shifts(reference: np.ndarray, focal_px: float, cy_px: float,
                    half_window: int = 100, circular: bool = True,
                    max_shift_mm: float = 2.0, min_half_window: int = 7) -> np.ndarray:
    """Per-frame shift (frames, 3) in the turntable frame (mm).

    Parameters
    ----------
    reference:
        (frames, 3): radial x (mm) of the laser points just below the top
        edge, the edge's row on the full sensor (px), and its depth from the
        left camera (mm).
    focal_px, cy_px:
        The left camera's focal length and principal row (px).
    half_window:
        Frames either side in the steady-state median: the median of 2w+1
        shaken frames is off by about 1.25 sigma / sqrt(2w+1), so wide is
        better, as long as the part's shape (ovality) is straight over it
        (``steady_window_frames`` gives the flows' choice).
    min_half_window:
        Shorter scans are left uncorrected (the steady state is unknown).
    circular:
        The scan covers a full revolution (the median wraps around).
    max_shift_mm:
        Larger differences are not vibration (a bad reference): no correction.
    """
    frames = reference.shape[0]
    shifts = np.zeros((frames, 3))
    # A short (partial) scan gets a shorter window; too short, no correction.
    half_window = min(half_window, (frames - 1) // 2)
    if half_window < min_half_window:
        return shifts
    x, v, depth = reference[:, 0], reference[:, 1], reference[:, 2]
    dx = x - steady_state(x, half_window, circular)
    dx[~np.isfinite(dx) | (np.abs(dx) > max_shift_mm)] = 0.0
    # The edge row moves with a vertical shift and, through perspective,
    # with the shift toward the cameras: v = cy + f Y / Z, Z falling by dx.
    dv = v - steady_state(v, half_window, circular)
    dz = -dv * depth / focal_px + (v - cy_px) / focal_px * dx
    dz[~np.isfinite(dz) | (np.abs(dz) > max_shift_mm)] = 0.0
    shifts[:, 0], shifts[:, 2] = dx, dz
    return shifts
