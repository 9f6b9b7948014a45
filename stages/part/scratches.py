"""Scratches: narrow in z, long along the frames.

A bank of line filters on the deviation map (the map minus a running median
along z, averaged along the frames over several lengths and widths), each its
own detector at a multiple of its own noise, merged by best response; then
each scratch is measured again on the registered points at the profile's row
step (its cross-section gives depth and width, its per-frame depth its ends).
Map conventions as in :mod:`stages.part.segmentation`.
"""
from __future__ import annotations

import warnings
from concurrent.futures import Executor
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from stages.filters import running_nanmedian_rows
from stages.jit import njit  # numba's, compiled on first call
from stages.part.unwrap import binned_median

from stages.part.segmentation import (Defect, MAD_TO_SIGMA, angle_at, as_defect, band_noise_scale,
                                      check_grid, check_map, components, describe_component,
                                      detrend_map, finite_mad, hysteresis)


@dataclass(frozen=True)
class ScratchParams:
    """The line detector for scratches (narrow in z, long along the frames).

    Attributes
    ----------
    baseline_mm:
        Window (mm, along z) of the running median taken as the local surface.
    line_mm:
        Lengths (mm, along the circumference) of the moving averages that
        integrate a scratch along its length: a bank of line filters, each
        judged against its own noise, so that a long shallow scratch is
        integrated over most of its length and a short one is not diluted.
    width_bins:
        Widths (height bins) over which the response is also averaged across
        the line: a groove narrower than a bin but straddling two puts half
        its depth in each.
    k_high, k_low:
        Seed and grow thresholds in units of the line response's noise sigma.
    seed_floor_mm, grow_floor_mm:
        Absolute floors (mm) of those thresholds.
    min_length_mm:
        Least length along the circumference (mm).
    max_width_mm:
        Greatest width along z (mm); wider structures are dents or bumps.
    min_aspect:
        Least ratio of length to width.
    min_frames:
        Least number of consecutive profiles the scratch is seen in: the
        thesis's persistence rule, as for dents and bumps. A line in a few
        profiles is noise however long the frame step makes it look, or
        the rim of a hole (a 5 mm hole crosses a few profiles of a coarse
        scan, and its rim's points differ from the golden's binned surface).
    grooves_only:
        Detect only grooves (negative deviation); ``False`` also finds
        narrow raised lines.
    detrend:
        Subtract each height bin's median over the frames first, so that a
        band that differs all the way round is not taken for a scratch.
    per_height_noise:
        Raise the thresholds of height bins noisier than the typical one by
        their ratio (``band_noise_scale``).
    """

    baseline_mm: float = 2.0
    line_mm: tuple[float, ...] = (6.0, 12.0, 24.0)
    width_bins: tuple[int, ...] = (1, 2)
    k_high: float = 6.0
    k_low: float = 3.0
    #: A 0.03 mm deep, 0.3 mm wide groove averages to about 0.01 mm over the
    #: 0.2 mm bins it straddles: the floors sit below that.
    seed_floor_mm: float = 0.005
    grow_floor_mm: float = 0.0025
    min_length_mm: float = 10.0
    max_width_mm: float = 1.0
    min_aspect: float = 5.0
    min_frames: int = 10
    grooves_only: bool = True
    detrend: bool = True
    per_height_noise: bool = True

# -- detectors --------------------------------------------------------------------------------

def scratch_local(dev: np.ndarray, z_step_mm: float,
                  params: ScratchParams = ScratchParams()) -> np.ndarray:
    """The map less its running median along z over ``baseline_mm``: what
    stands out of the local surface in height (mm, NaN where no data)."""
    dev = check_map(dev)
    nz = max(3, int(round(params.baseline_mm / z_step_mm)) | 1)
    pad = nz // 2
    # The map (NaN where not finite) edge-padded along z, made once: the map
    # itself is its middle.
    padded = np.pad(dev, ((0, 0), (pad, pad)), mode="edge")
    padded[~np.isfinite(padded)] = np.nan
    filled = padded[:, pad:pad + dev.shape[1]]
    # The nan-median of each window of the edge-padded rows (numba; the
    # same values as numpy's nanmedian over a sliding window view).
    base = running_nanmedian_rows(padded, pad)[:, pad:pad + dev.shape[1]]
    return filled - base


@njit(cache=True, nogil=True)
def _line_average(local, nf, wrap, out):
    """``line_average`` in one pass: the moving sums of the values (NaN as
    0) and of the valid count along axis 0, as scipy's ``uniform_filter1d``
    forms them (a running sum over the extended line, each step adding the
    incoming sample less the outgoing one, divided by the size at each
    output), so the values are the same; all columns of a row at once."""
    n, m = local.shape
    s1 = nf // 2
    num = np.zeros(m)
    den = np.zeros(m)
    for e in range(nf):  # the first window, from the extended line's start
        k = e - s1
        k = k % n if wrap else min(max(k, 0), n - 1)
        for j in range(m):
            v = local[k, j]
            if np.isfinite(v):
                num[j] += v
                den[j] += 1.0
            else:
                num[j] += 0.0
                den[j] += 0.0
    for i in range(n):
        if i > 0:
            k_in = i + nf - 1 - s1
            k_out = i - 1 - s1
            if wrap:
                k_in, k_out = k_in % n, k_out % n
            else:
                k_in = min(max(k_in, 0), n - 1)
                k_out = min(max(k_out, 0), n - 1)
            for j in range(m):
                a, b = local[k_in, j], local[k_out, j]
                fa, fb = np.isfinite(a), np.isfinite(b)
                num[j] += (a if fa else 0.0) - (b if fb else 0.0)
                den[j] += (1.0 if fa else 0.0) - (1.0 if fb else 0.0)
        for j in range(m):
            d = den[j] / nf
            out[i, j] = (num[j] / nf) / d if d >= 0.5 else np.nan


def line_average(local: np.ndarray, line_mm: float, arc_mm_per_frame: float,
                 wrap: bool = True) -> np.ndarray:
    """NaN-aware moving average along the frames over ``line_mm`` (NaN
    where under half the window has data)."""
    nf = max(1, int(round(line_mm / arc_mm_per_frame)))
    values = np.ascontiguousarray(local, dtype=np.float64)
    out = np.empty(values.shape)
    _line_average(values, nf, bool(wrap), out)
    return out


def scratch_response(dev: np.ndarray, arc_mm_per_frame: float, z_step_mm: float,
                     params: ScratchParams = ScratchParams(), wrap: bool = True,
                     line_mm: float | None = None) -> np.ndarray:
    """The line filter's response: local depth of narrow-in-z, long-in-frames lines.

    The map minus its running median along z (over ``baseline_mm``),
    averaged along the frames over ``line_mm`` (default: the shortest of
    ``params.line_mm``; NaN-aware).

    Returns
    -------
    numpy.ndarray
        (frames, n_z) response (mm), NaN where no data.
    """
    length = min(params.line_mm) if line_mm is None else line_mm
    return line_average(scratch_local(dev, z_step_mm, params), length, arc_mm_per_frame, wrap)


def _across(resp: np.ndarray, width: int) -> np.ndarray:
    """Mean of ``width`` consecutive height bins, at the first of them (NaN
    unless all are finite)."""
    if width <= 1:
        return resp
    out = np.full(resp.shape, np.nan)
    n = resp.shape[1] - width + 1
    if n > 0:
        _across_into(np.ascontiguousarray(resp, dtype=np.float64), width, out)
    return out


@njit(cache=True, nogil=True)
def _across_into(resp, width, out):
    # The sum in the order Python's ``sum`` of the shifted slices takes
    # (0, then bin k, k + 1, ...), divided once: the same values.
    n = resp.shape[1] - width + 1
    for i in range(resp.shape[0]):
        for j in range(n):
            acc = 0.0
            for k in range(width):
                acc = acc + resp[i, j + k]
            out[i, j] = acc / width


def _spread(values: np.ndarray, width: int) -> np.ndarray:
    """Each bin takes the largest of the windows of ``width`` bins starting
    at or before it that cover it (NaN ignored)."""
    if width <= 1:
        return values
    out = np.empty(values.shape)
    _spread_into(np.ascontiguousarray(values, dtype=np.float64), width, out)
    return out


@njit(cache=True, nogil=True)
def _spread_into(values, width, out):
    # Bin j takes the largest finite value of bins j - width + 1 .. j (those
    # before the first count as -inf), NaN where there is none.
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            best = -np.inf
            for k in range(max(j - width + 1, 0), j + 1):
                v = values[i, k]
                if np.isfinite(v) and v > best:
                    best = v
            out[i, j] = best if np.isfinite(best) else np.nan


@njit(cache=True, nogil=True, error_model="numpy")
def _scores(resp, grooves, sigma, scale, grow_floor, seed_floor, k_high, depth, score):
    """A line response's depth (-resp for grooves, else |resp|) and its
    score: depth over ``sigma * scale`` of its height bin where the depth
    reaches the grow floor (else 0), at most ``k_high`` where it does not
    reach the seed floor; the operations of the array expressions they
    replace, in their order."""
    for i in range(resp.shape[0]):
        for j in range(resp.shape[1]):
            d = -resp[i, j] if grooves else abs(resp[i, j])
            u = d / (sigma * scale[j])
            sc = u if d >= grow_floor else 0.0
            if not d >= seed_floor:
                sc = sc if (sc != sc or sc <= k_high) else k_high
            depth[i, j] = d
            score[i, j] = sc


def _run_through(on: np.ndarray, i: int) -> tuple[int, int]:
    """First and last index of the run of ``on`` that holds index ``i``."""
    lo = hi = i
    while lo > 0 and on[lo - 1]:
        lo -= 1
    while hi < on.size - 1 and on[hi + 1]:
        hi += 1
    return lo, hi


def _frame_span(first: int, last: int, n: int, wrap: bool) -> np.ndarray:
    """Angle bins ``first`` to ``last`` (may run past either end): taken
    round the turn when ``wrap``, else cut to the map."""
    span = np.arange(first, last + 1)
    return span % n if wrap else span[(span >= 0) & (span < n)]


def _half_run(prof: np.ndarray) -> tuple[int, int, float] | None:
    """Where a line's profile along the frames holds half its typical depth
    (its 90th percentile), in one run through the deepest frame: ``(first,
    last, half)``; None for a profile without data."""
    if not np.isfinite(prof).any():
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        half = 0.5 * np.nanpercentile(prof, 90)
    on = np.nan_to_num(prof, nan=-np.inf) >= half
    lo, hi = _run_through(on, int(np.nanargmax(prof)))
    return lo, hi, float(half)


def _line_extent(fi: np.ndarray, zi: np.ndarray, depth: np.ndarray, reach: int,
                 wrap: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pixels of a detected line, measured on its filter's response.

    A moving average over a line longer than itself reaches half the line's
    depth at the line's true ends, whatever threshold found it: along the
    component's height bins, the frames (up to ``reach`` beyond the
    component, where the filter may have smeared it or the grow threshold
    cut it short) whose deepest response holds half the line's typical
    depth (its 90th percentile), in one run through the component's
    deepest frame.
    """
    n = depth.shape[0]
    rows = np.unique(zi)
    order = np.sort(np.unique(fi))
    if wrap and order.size and order[-1] - order[0] > n // 2:  # across the seam
        order = np.sort(np.where(order < n // 2, order + n, order))
    frames = _frame_span(int(order[0]) - reach, int(order[-1]) + reach, n, wrap)
    sub = depth[np.ix_(frames, rows)]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        run = _half_run(np.nanmax(sub, axis=1))
    if run is None:
        return fi[:0], zi[:0]
    lo, hi, half = run
    with np.errstate(invalid="ignore"):
        keep = np.nan_to_num(sub[lo:hi + 1], nan=-np.inf) >= half
    f_idx, z_idx = np.nonzero(keep)
    return frames[lo:hi + 1][f_idx], rows[z_idx]


def _length_candidates(local: np.ndarray, length: float, z_mm: np.ndarray,
                       angle_deg: np.ndarray, arc_mm_per_frame: float, z_step_mm: float,
                       params: ScratchParams, wrap: bool
                       ) -> list[tuple[float, tuple[np.ndarray, np.ndarray], dict]]:
    """The lines the filters of one length (each of ``params.width_bins``
    across) find on ``local``, each judged against its own noise: (score,
    pixels, measures) in width order. A pure function of its inputs, so the
    lengths may run on threads of their own."""
    grooves = params.grooves_only
    candidates: list[tuple[float, tuple[np.ndarray, np.ndarray], dict]] = []
    along = line_average(local, length, arc_mm_per_frame, wrap)
    for width in params.width_bins:
        resp = _across(along, width)
        # The response is an average over ``nf`` frames: its noise is
        # estimated from every (nf / 4)-th frame, which holds the same.
        stride = max(1, int(round(length / arc_mm_per_frame)) // 4)
        sample = resp[::stride]
        mad = finite_mad(np.ascontiguousarray(sample))  # NaN: no finite value
        if mad != mad:
            continue
        sigma = MAD_TO_SIGMA * float(mad)
        if not sigma > 0:
            continue
        scale = (band_noise_scale(resp, stride=stride)[0] if params.per_height_noise
                 else np.ones(resp.shape[1]))
        # Depth over its noise; seeds need the seed floor's depth, growth
        # the grow floor's (one compiled pass).
        depth, score = np.empty(resp.shape), np.empty(resp.shape)
        _scores(np.ascontiguousarray(resp, dtype=np.float64), grooves, sigma,
                np.ascontiguousarray(scale, dtype=np.float64), params.grow_floor_mm,
                params.seed_floor_mm, params.k_high, depth, score)
        # Each map let go once its last use is done: the bank's lengths run
        # side by side, and each map is tens of MB of fresh memory.
        del resp, sample
        depth_bins = _spread(depth, width)
        del depth
        labels = hysteresis(_spread(score, width), params.k_high, params.k_low, wrap)
        reach = max(1, int(round(length / arc_mm_per_frame))) // 2 + 1
        for _, fi, zi in components(labels):
            # Wider than a scratch where the filter found it: a blob
            # (a dent's flank, a stretch of bad profiles), however narrow
            # its deepest core.
            if (zi.max() - zi.min() + 1 - (width - 1)) * z_step_mm > params.max_width_mm:
                continue
            fi, zi = _line_extent(fi, zi, depth_bins, reach, wrap)
            if fi.size == 0:
                continue
            d = describe_component(fi, zi, along, along, z_mm, angle_deg, arc_mm_per_frame,
                                   z_step_mm, wrap)
            if (d["length_mm"] < params.min_length_mm or d["width_mm"] > params.max_width_mm
                    or d["length_mm"] < params.min_aspect * d["width_mm"]
                    or d["frames"] < params.min_frames):
                continue
            candidates.append((float(np.nanmax(score[fi, zi])), (fi, zi), d))
    return candidates


def find_scratches(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                   arc_mm_per_frame: float, z_step_mm: float,
                   params: ScratchParams = ScratchParams(),
                   wrap: bool = True, pool: Executor | None = None
                   ) -> tuple[list[Defect], np.ndarray]:
    """Scratches: narrow in z (a bin or two), long along the frames.

    Parameters
    ----------
    dev:
        (frames, n_z) signed deviation (mm), NaN where no data.
    z_mm:
        (n_z,) bin centres (mm).
    angle_deg:
        (frames,) part-frame angles (deg).
    arc_mm_per_frame, z_step_mm:
        Grid steps (mm).
    params:
        The line detector's parameters.
    wrap:
        Whether the map is a full revolution.
    pool:
        Threads to run the filter bank's lengths on (each a task; their
        lines are merged in the bank's order, so the result is the same
        as without), or None to run them here one after another.

    Returns
    -------
    tuple
        The scratches (``kind="scratch"``, labels 1..n) and their (frames,
        n_z) int32 label image.
    """
    dev = check_map(dev)
    z_mm, angle_deg = check_grid(dev, z_mm, angle_deg, arc_mm_per_frame, z_step_mm)
    if params.detrend:
        # A band of height that differs all the way round (a camera-fixed
        # highlight's rows, a golden's own error) is not a scratch.
        dev = detrend_map(dev)
    local = scratch_local(dev, z_step_mm, params)
    # A bank of line filters (a length along the frames, a width across),
    # each run as a detector of its own against its own noise; a line seen
    # by several is kept once, from the filter that sees it most clearly.
    def one(length: float):
        return _length_candidates(local, length, z_mm, angle_deg, arc_mm_per_frame, z_step_mm,
                                  params, wrap)

    # On a pool the caller's thread runs the bank's first length itself
    # rather than waiting: with the other stages already on the pool, three
    # lengths on its two threads left the last one running alone.
    lengths = tuple(params.line_mm)
    if pool is not None and len(lengths) > 1:
        rest = [pool.submit(one, length) for length in lengths[1:]]
        per_length = [one(lengths[0])] + [f.result() for f in rest]
    else:
        per_length = [one(length) for length in lengths]
    candidates = [c for found in per_length for c in found]
    out_labels = np.zeros(dev.shape, dtype=np.int32)
    found: list[Defect] = []
    for _, where, d in sorted(candidates, key=lambda c: -c[0]):
        if (out_labels[where] > 0).any():
            continue  # the same line, seen better by another filter
        new = len(found) + 1
        out_labels[where] = new
        found.append(as_defect(new, "scratch", d))
    return found, out_labels


def _points_near(point_z, point_dev, order, starts, bins, z_centre_mm, half_mm):
    sel = np.concatenate([order[starts[a]:starts[a + 1]] for a in bins]) if bins.size \
        else np.zeros(0, np.int64)
    z = point_z[sel]
    keep = (np.abs(z - z_centre_mm) <= half_mm) & np.isfinite(point_dev[sel])
    return z[keep], point_dev[sel][keep]


@dataclass(frozen=True)
class GrooveSection:
    """A scratch's cross-section from its points: depth (mm, signed), the
    height of its deepest step (mm) and its half width at half depth (mm)."""

    depth_mm: float
    z_mm: float
    half_width_mm: float


def groove_section(point_z: np.ndarray, point_dev: np.ndarray, order: np.ndarray,
                   starts: np.ndarray, frame_start: int, frame_end: int, z_centre_mm: float,
                   half_window_mm: float, step_mm: float, grooves: bool = True,
                   min_points: int = 3) -> GrooveSection | None:
    """A scratch's cross-section from the points themselves, not the map.

    A groove narrower than a map bin loses part of its depth to the bin's
    median; its points keep it at the profile's row step. The deviations of
    the points in the scratch's frames (``frame_start`` to ``frame_end``,
    through the seam when ``frame_start > frame_end``) within
    ``half_window_mm`` of its height are taken per ``step_mm`` of height, as
    medians along the scratch, against their median over the window; the
    deepest step is the depth. ``None`` when too few points.

    Parameters
    ----------
    point_z, point_dev:
        (n,) height (mm) and deviation (mm) of every point.
    order, starts:
        The points of angle bin ``a`` are ``order[starts[a]:starts[a + 1]]``.
    """
    n = starts.size - 1
    bins = _frame_span(frame_start, frame_end + (n if frame_start > frame_end else 0), n, True)
    if not bins.size or not step_mm > 0:
        return None
    z, dev = _points_near(point_z, point_dev, order, starts, bins, z_centre_mm, half_window_mm)
    if not z.size:
        return None
    lo = z_centre_mm - half_window_mm
    k = np.floor((z - lo) / step_mm).astype(np.int64)
    n_bins = int(np.ceil(2 * half_window_mm / step_mm)) + 1
    k = np.clip(k, 0, n_bins - 1)
    counts = np.bincount(k, minlength=n_bins)
    profile = binned_median(k, dev, n_bins)
    profile[counts < min_points] = np.nan
    if np.isfinite(profile).sum() < 3:
        return None
    rel = profile - np.nanmedian(profile)
    j = int(np.nanargmin(rel)) if grooves else int(np.nanargmax(np.abs(rel)))
    depth = float(rel[j])
    # half width at half depth, in steps either side of the deepest one
    a, b = _run_through(np.nan_to_num(rel / depth, nan=0.0) >= 0.5, j)
    return GrooveSection(depth, lo + (0.5 * (a + b) + 0.5) * step_mm,
                         0.5 * (b - a + 1) * step_mm)


def groove_depth(point_z: np.ndarray, point_dev: np.ndarray, order: np.ndarray,
                 starts: np.ndarray, frame_start: int, frame_end: int, z_centre_mm: float,
                 half_window_mm: float, step_mm: float, grooves: bool = True,
                 min_points: int = 3) -> float:
    """``groove_section``'s depth (mm), NaN when it has none."""
    sec = groove_section(point_z, point_dev, order, starts, frame_start, frame_end,
                         z_centre_mm, half_window_mm, step_mm, grooves, min_points)
    return float("nan") if sec is None else sec.depth_mm


def groove_extent(point_z: np.ndarray, point_dev: np.ndarray, order: np.ndarray,
                  starts: np.ndarray, frame_start: int, frame_end: int,
                  section: GrooveSection, half_window_mm: float, reach: int,
                  smooth_frames: int, wrap: bool = True) -> tuple[int, int] | None:
    """A scratch's first and last angle bin, from its points.

    Per bin from ``reach`` before ``frame_start`` to ``reach`` after
    ``frame_end``: the median deviation of the points within the groove's
    half width of its height, less the median of the rest of the window
    (the local surface). Averaged over ``smooth_frames`` bins, the groove is
    where that holds half the typical depth along it (the 90th percentile),
    in one run through the deepest bin; a moving average over a line longer
    than itself reaches half its depth at the line's true ends. ``None``
    when there are too few points.
    """
    n = starts.size - 1
    last = frame_end + reach + (n if frame_start > frame_end else 0)
    bins = _frame_span(frame_start - reach, last, n, wrap)
    inner = max(section.half_width_mm, 1e-6)
    depth = np.full(bins.size, np.nan)
    for i, a in enumerate(bins):
        z, dev = _points_near(point_z, point_dev, order, starts, np.array([a]), section.z_mm,
                              half_window_mm)
        if z.size < 4:
            continue
        inside = np.abs(z - section.z_mm) <= inner
        if inside.any() and (~inside).sum() >= 2:
            depth[i] = np.median(dev[inside]) - np.median(dev[~inside])
    if np.isfinite(depth).sum() < max(3, smooth_frames):
        return None
    sign = 1.0 if section.depth_mm < 0 else -1.0
    valid = np.isfinite(depth)
    width = max(int(smooth_frames), 1)
    num = ndimage.uniform_filter1d(np.where(valid, -sign * depth, 0.0), width, mode="nearest")
    den = ndimage.uniform_filter1d(valid.astype(np.float64), width, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        prof = np.where(den >= 0.5, num / den, np.nan)
    run = _half_run(prof)
    if run is None:
        return None
    return int(bins[run[0]]), int(bins[run[1]])


def refine_scratch(d: Defect, point_z: np.ndarray, point_dev: np.ndarray, order: np.ndarray,
                   starts: np.ndarray, angle_deg: np.ndarray, arc_mm_per_frame: float,
                   row_mm: float, params: ScratchParams = ScratchParams(),
                   wrap: bool = True) -> Defect:
    """A scratch found on the map, measured again on its points: its
    cross-section (depth, height, width: ``groove_section``) at the
    profile's row step, then its ends along the frames (``groove_extent``).
    Whatever cannot be measured so keeps the map's value."""
    half = 0.5 * params.baseline_mm
    sec = groove_section(point_z, point_dev, order, starts, d.frame_start, d.frame_end,
                         d.z_mm, half, row_mm, params.grooves_only)
    if sec is None:
        return d
    out = replace(d, depth_mm=sec.depth_mm, z_mm=sec.z_mm,
                  width_mm=max(2 * sec.half_width_mm, row_mm))
    reach = int(round(max(params.line_mm) / arc_mm_per_frame)) // 2 + 2
    smooth = max(1, int(round(min(params.line_mm) / arc_mm_per_frame)))
    ends = groove_extent(point_z, point_dev, order, starts, d.frame_start, d.frame_end, sec,
                         half, reach, smooth, wrap)
    if ends is None:
        return out
    n = starts.size - 1
    start, end = ends
    count = (end - start) % n + 1 if wrap else end - start + 1
    centre = (start + 0.5 * (count - 1)) % n if wrap else start + 0.5 * (count - 1)
    return replace(out, frame_start=start, frame_end=end, length_mm=count * arc_mm_per_frame,
                   area_mm2=count * arc_mm_per_frame * out.width_mm,
                   angle_deg=angle_at(centre, angle_deg, wrap))
