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
from stages.filters import nanmedian_axis
from stages.jit import njit  # numba's, compiled on first call


#: Share of each window's samples left out at either end of the steady
#: state's trimmed mean: 0.25, the interquartile mean. It follows the
#: shake-free level more closely than the median does, since it averages
#: half the window rather than picking one sample, while still ignoring
#: the few bad references a quarter at each end can hold; and it bends with
#: the part's own shape (an oval) about as little as the median.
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


@njit(cache=True, nogil=True, error_model="numpy")
def _step_row(prof, smooth_rows):
    """Subpixel row of the strongest dark-to-bright step of a row profile
    (float32): a box-smoothed gradient's first maximum, then where the
    profile crosses halfway between its dark and bright sides."""
    n = prof.shape[0]
    w = 2 * smooth_rows + 1
    kval = np.float32(1.0) / np.float32(w)
    sm = np.empty(n, np.float32)
    for i in range(n):   # np.convolve(prof, box, "same")
        acc = np.float32(0.0)
        for j in range(i - smooth_rows, i + smooth_rows + 1):
            if 0 <= j < n:
                acc += prof[j] * kval
        sm[i] = acc
    best, i = -np.inf, -1
    for q in range(smooth_rows, n - 1 - smooth_rows):
        g = sm[q + 1] - sm[q]
        if g > best:
            best, i = g, q
    if i < 0 or i + 9 > n:  # the step is at the profile's end: no bright side to measure
        return np.nan
    a0, a1 = max(i - 8, 0), max(i - 3, 1)
    lo_s = np.float32(0.0)
    for j in range(a0, a1):
        lo_s += prof[j]
    hi_s = np.float32(0.0)
    for j in range(i + 4, i + 9):
        hi_s += prof[j]
    lo = np.float64(lo_s / np.float32(a1 - a0))
    hi = np.float64(hi_s / np.float32(5))
    if not hi > lo:
        return np.nan
    # The crossing in float32, the profile's type (as numpy computes it).
    mid = np.float32(0.5 * (lo + hi))
    for j in range(max(i - 4, 0), min(i + 5, n - 1)):
        if prof[j] < mid <= prof[j + 1]:
            return np.float64(np.float32(j) + (mid - prof[j]) / (prof[j + 1] - prof[j]))
    return np.nan


@njit(cache=True, nogil=True, error_model="numpy")
def _quadratic_fit(x, y):
    """``np.polyfit(x, y, 2)``: least squares on the column-scaled
    Vandermonde matrix."""
    m = x.shape[0]
    lhs = np.empty((m, 3))
    for i in range(m):
        lhs[i, 0], lhs[i, 1], lhs[i, 2] = x[i] * x[i], x[i], 1.0
    scale = np.sqrt((lhs * lhs).sum(axis=0))
    for c in range(3):
        lhs[:, c] /= scale[c]
    coef = np.linalg.lstsq(lhs, y.copy(), m * 2.220446049250313e-16)[0]
    return coef / scale


@njit(cache=True, nogil=True, error_model="numpy")
def _edge_row(image, line, group_px, exclude_px, smooth_rows, search_rows):
    n_line = line.shape[0]
    first, count = -1, 0
    top = np.empty(10)
    for r in range(n_line):
        if np.isfinite(line[r]):
            if first < 0:
                first = r
            if count < 10:
                top[count] = line[r]
            count += 1
    if count < 10:
        return np.nan
    u_top = np.median(top)
    # The edge is where the line begins: look only in rows around there.
    r0 = max(first - search_rows, 0)
    r1 = min(first + search_rows, image.shape[0])
    rows, cols = r1 - r0, image.shape[1]
    prof = np.empty(max(rows, 0), np.float32)
    us = np.empty(cols // group_px + 1)
    vs = np.empty(cols // group_px + 1)
    m = 0
    for c0 in range(0, cols - group_px + 1, group_px):
        centre = c0 + 0.5 * (group_px - 1)
        if abs(centre - u_top) <= exclude_px + 0.5 * group_px:
            continue
        for r in range(rows):   # the group's mean row profile (exact: sums of integers)
            acc = np.float32(0.0)
            for c in range(c0, c0 + group_px):
                acc += np.float32(image[r0 + r, c])
            prof[r] = acc / np.float32(group_px)
        v = _step_row(prof, smooth_rows)
        if np.isfinite(v):
            us[m], vs[m] = centre, v
            m += 1
    if m < 4:
        return np.nan
    u, v = us[:m] - u_top, vs[:m]
    keep = np.ones(m, np.bool_)
    coef = _quadratic_fit(u, v)
    for it in range(3):
        if it > 0:
            coef = _quadratic_fit(u[keep], v[keep])
        resid = np.abs((coef[0] * u + coef[1]) * u + coef[2] - v)   # np.polyval
        med = np.median(resid[keep])
        new = resid <= max(3.0 * med * 1.4826, 0.05)
        if new.sum() < 4 or np.all(new == keep):
            break
        keep = new
    return coef[2] + r0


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
    return float(_edge_row(np.ascontiguousarray(image), np.ascontiguousarray(line, np.float64),
                           int(group_px), float(exclude_px), int(smooth_rows), int(search_rows)))


#: Half width of the steady state's window as a turn angle (deg): 100 frames
#: at the thesis's 2500 pulses. It is an angle, not a count of frames, so
#: that a coarser encoder does not widen it: over a wider arc the steady
#: state bends with the part's own shape (an oval's two lobes a turn), and
#: what it misses of that shape is read as "vibration" and taken off the
#: profiles.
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
        Frames either side in the steady state (``steady_state``): its
        error over 2w+1 shaken frames falls as 1 / sqrt(2w+1), so wide is
        better, as long as the part's shape (ovality) is straight over it
        (``steady_window_frames`` gives the flows' choice).
    min_half_window:
        Shorter scans are left uncorrected (the steady state is unknown).
    circular:
        The scan covers a full revolution (the window wraps around).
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


#: A frame's shift is contradicted by its own profile when the two disagree
#: by more than this (mm) on the frame's offset from its neighbours (see
#: ``confirm_shifts``). Unshaken or not, the profiles give that offset to
#: 0.01 mm (the median over some thousand rows); a reference taken off
#: another surface (the flange's line lost, the band below it read instead)
#: is off by tenths to mm.
CONFIRM_TOL_MM = 0.05
#: Share of the checked frames contradicted from which the reference is
#: taken not to follow the part at all: no frame is corrected.
MAX_CONTRADICTED = 0.1
#: Fewest rows a frame and both its neighbours must share for the check.
CONFIRM_MIN_ROWS = 50


def confirm_shifts(shifts: np.ndarray, blocks: list[np.ndarray], circular: bool,
                   tol_mm: float = CONFIRM_TOL_MM,
                   max_contradicted: float = MAX_CONTRADICTED) -> np.ndarray:
    """The shifts that the frames' own points bear out (frames, 3).

    A shake toward the cameras moves a whole profile, so at every row the
    frame's x differs from the mean of its two neighbours' by the frame's
    shift less the mean of theirs (the part's shape between three profiles
    0.6 mm apart is straight to hundredths; the median over the rows drops
    holes and edges). ``estimate_shifts`` reads the shift from a reference
    at the top edge alone: where that reference jumps between surfaces
    (a frame whose flange line was lost measures the cylinder below it), it
    reports shakes of tenths of a mm that no profile shows, and taking them
    off bends the profiles that way. A frame whose shift its points
    contradict by more than ``tol_mm`` keeps its points as measured (no
    correction); where more than ``max_contradicted`` of the frames checked
    are contradicted, the reference does not follow the part and no frame is
    corrected.

    Parameters
    ----------
    shifts:
        (frames, 3) from ``estimate_shifts`` (mm).
    blocks:
        The frames' uncorrected points, in frame order: (n_i, rows, 3) arrays
        in the turntable frame (mm, NaN where none), x toward the cameras.
    circular:
        The frames are a whole turn (the last neighbours the first).
    """
    shifts = np.array(shifts, dtype=np.float64)
    if not np.any(shifts[:, 0]):
        return shifts
    x = np.concatenate([np.asarray(b)[..., 0] for b in blocks]).astype(np.float64)
    if x.shape[0] != shifts.shape[0] or x.shape[0] < 3:
        return shifts
    if circular:
        before, after = np.roll(x, 1, axis=0), np.roll(x, -1, axis=0)
        s_before, s_after = np.roll(shifts[:, 0], 1), np.roll(shifts[:, 0], -1)
        idx = np.arange(x.shape[0])
    else:
        before, after = x[:-2], x[2:]
        s_before, s_after = shifts[:-2, 0], shifts[2:, 0]
        x = x[1:-1]
        idx = np.arange(1, shifts.shape[0] - 1)
    second = x - 0.5 * (before + after)
    rows = np.isfinite(second).sum(axis=1)
    # np.nanmedian's values by selection in numba: numpy's loops in Python
    # over every frame (each holds NaN), about a second a 2500-frame part.
    seen = nanmedian_axis(second, axis=1)
    claimed = shifts[idx, 0] - 0.5 * (s_before + s_after)
    checked = rows >= CONFIRM_MIN_ROWS
    bad = checked & (np.abs(seen - claimed) > tol_mm)
    if not checked.any():
        return shifts
    if bad.sum() > max_contradicted * checked.sum():
        return np.zeros_like(shifts)
    shifts[idx[bad]] = 0.0
    return shifts
