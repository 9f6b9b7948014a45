"""Dents, bumps and scratches on a part's unwrapped deviation map.

The map ``dev`` (frames, n_z) holds the signed deviation from the reference
surface in mm (positive outward: a bump; negative: a dent), NaN where there is
no data. Rows are laser profiles (frames, ``arc_mm_per_frame`` mm of
circumference apart), columns are height bins (``z_step_mm`` mm apart).

Segmentation is noise-aware: the noise sigma is estimated from the map
itself (MAD of its second difference along z), the map is detrended (median
per z bin, then per frame) and smoothed a little,
and hysteresis thresholds (seed at ``k_high`` sigma, grow at ``k_low`` sigma,
each with an absolute floor in mm) give connected components, of which those
persisting over at least ``min_frames`` consecutive profiles (the thesis's
rule, L1353) and of a minimum size are kept. Scratches, narrow in z and long
along the frames, have their own line detector: the map minus a running
median along z, averaged along the frames.

For a full revolution (``wrap=True``) frame 0 follows frame N-1: filters wrap
and components crossing the seam are one defect (``frame_start >
frame_end`` then).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from stages.filters import nanmedian_axis, running_nanmedian_rows
from stages.part.unwrap import binned_median

KINDS = ("dent", "bump", "scratch")
#: MAD to sigma for a normal distribution.
_MAD_TO_SIGMA = 1.4826
#: The variance of a second difference of white noise is 6 sigma^2.
_SECOND_DIFF_VAR = 6.0


@dataclass(frozen=True)
class DefectParams:
    """Segmentation of dents and bumps.

    Attributes
    ----------
    smooth_mm:
        Gaussian sigma (mm, on both axes) of the smoothing before
        thresholding; 0 for none.
    k_high, k_low:
        Seed and grow thresholds in units of the smoothed map's noise sigma.
    seed_floor_mm, grow_floor_mm:
        Absolute floors (mm) of the seed and grow thresholds, so that a very
        clean map does not report sub-micron texture.
    min_frames:
        Least number of consecutive profiles a defect spans (thesis: 10).
    min_length_mm, min_width_mm:
        Least extent along the circumference and along z (mm).
    min_coverage:
        Least weight of valid samples under the smoothing kernel for a
        smoothed value to count (0..1).
    detrend:
        Subtract each z bin's median over the frames, then each frame's
        median over z, so that elevation offsets and a leftover form
        (eccentricity, taper) are not flagged (thesis L1323); a dent must
        then cover less than half of a frame's height and of a bin's turn.
    per_height_noise:
        Raise the thresholds of height bins noisier than the typical one by
        their ratio (``band_noise_scale``).
    """

    smooth_mm: float = 0.5
    k_high: float = 5.0
    k_low: float = 2.5
    seed_floor_mm: float = 0.015
    grow_floor_mm: float = 0.0075
    min_frames: int = 10
    min_length_mm: float = 1.0
    min_width_mm: float = 1.0
    min_coverage: float = 0.5
    detrend: bool = True
    per_height_noise: bool = True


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
        Least number of profiles the scratch is seen in: a line in one
        profile alone is noise however long the frame step makes it look
        (at 120 pulses a revolution one frame is 13 mm of a drum).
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
    min_frames: int = 3
    grooves_only: bool = True
    detrend: bool = True
    per_height_noise: bool = True


@dataclass(frozen=True)
class Defect:
    """One defect.

    Attributes
    ----------
    label:
        Its value in the label image (1, 2, ...).
    kind:
        ``"dent"``, ``"bump"`` or ``"scratch"``.
    depth_mm:
        Extreme (smoothed) deviation, signed: negative into the surface (mm).
    length_mm, width_mm:
        Extent along the circumference and along z (mm).
    area_mm2:
        Area of its pixels (mm^2).
    frame_start, frame_end:
        First and last frame, inclusive; ``frame_start > frame_end`` when it
        crosses the seam of a full revolution.
    z_mm, angle_deg:
        Height (mm) and part-frame angle (deg, in [0, 360)) of its centre,
        weighted by the deviation.
    """

    label: int
    kind: str
    depth_mm: float
    length_mm: float
    width_mm: float
    area_mm2: float
    frame_start: int
    frame_end: int
    z_mm: float
    angle_deg: float

    def to_dict(self) -> dict:
        """The ``defects`` table's defect columns (CONTRACT section 5)."""
        return {"kind": self.kind, "frame_start": self.frame_start,
                "frame_end": self.frame_end, "z_mm": self.z_mm,
                "angle_deg": self.angle_deg, "depth_mm": self.depth_mm,
                "length_mm": self.length_mm, "width_mm": self.width_mm,
                "area_mm2": self.area_mm2}


# -- noise and filters ------------------------------------------------------------------------

def band_noise_scale(values: np.ndarray, smooth_bins: int = 2, stride: int = 1) -> np.ndarray:
    """(1, n_z) factor >= 1 by which each height bin's noise exceeds the
    typical bin's: the robust spread of the bin over the frames against the
    median of those spreads. Thresholds scaled by it hold a constant false
    alarm rate where some heights are noisier than others (rows a highlight
    blinds in one camera every turn, a dim band). ``stride`` > 1 takes the
    spreads from every stride-th frame (for a response already averaged
    along the frames, whose neighbours say little more)."""
    values = values[::max(int(stride), 1)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        resid = values - nanmedian_axis(values, 0, keepdims=True)
        spread = _MAD_TO_SIGMA * nanmedian_axis(np.abs(resid), 0)
        typical = np.nanmedian(spread)
    if not np.isfinite(typical) or typical <= 0:
        return np.ones((1, values.shape[1]))
    ratio = np.nan_to_num(spread / typical, nan=1.0)
    ratio = ndimage.maximum_filter1d(ratio, 2 * smooth_bins + 1, mode="nearest")
    return np.maximum(ratio, 1.0)[None, :]


def noise_sigma(dev: np.ndarray) -> float:
    """Robust noise sigma of a deviation map (mm).

    The MAD of the second difference along z (a high-pass that ignores
    smooth form and steps wider than a bin) scaled to a normal sigma.

    Parameters
    ----------
    dev:
        (frames, n_z) deviation (mm), NaN where no data.

    Returns
    -------
    float
        Sigma (mm); 0 when fewer than 3 valid bins lie side by side.
    """
    dev = _check_map(dev)
    h = dev[:, :-2] - 2.0 * dev[:, 1:-1] + dev[:, 2:]
    h = h[np.isfinite(h)]
    if h.size == 0:
        return 0.0
    mad = np.median(np.abs(h - np.median(h)))
    return float(_MAD_TO_SIGMA * mad / np.sqrt(_SECOND_DIFF_VAR))


def detrend_map(dev: np.ndarray) -> np.ndarray:
    """The map less its median per z bin, then its median per frame (mm).

    Parameters
    ----------
    dev:
        (frames, n_z) deviation (mm), NaN where no data.

    Returns
    -------
    numpy.ndarray
        The detrended map (mm), NaN where ``dev`` is.
    """
    out = np.array(dev, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # bins or frames without data
        out -= np.nan_to_num(nanmedian_axis(out, 0))[None, :]
        out -= np.nan_to_num(nanmedian_axis(out, 1))[:, None]
    return out


def _check_map(dev: np.ndarray) -> np.ndarray:
    dev = np.asarray(dev, dtype=np.float64)
    if dev.ndim != 2 or dev.shape[0] < 2 or dev.shape[1] < 3:
        raise ValueError(f"expected a (frames, n_z) map with frames >= 2 and n_z >= 3, "
                         f"got shape {dev.shape}")
    return dev


def _check_grid(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                arc_mm_per_frame: float, z_step_mm: float) -> tuple[np.ndarray, np.ndarray]:
    z_mm = np.asarray(z_mm, dtype=np.float64)
    angle_deg = np.asarray(angle_deg, dtype=np.float64)
    if z_mm.shape != (dev.shape[1],):
        raise ValueError(f"z_mm has shape {z_mm.shape}, the map has {dev.shape[1]} bins")
    if angle_deg.shape != (dev.shape[0],):
        raise ValueError(f"angle_deg has shape {angle_deg.shape}, "
                         f"the map has {dev.shape[0]} frames")
    if not (arc_mm_per_frame > 0 and z_step_mm > 0):
        raise ValueError(f"grid steps must be positive, got arc_mm_per_frame="
                         f"{arc_mm_per_frame}, z_step_mm={z_step_mm}")
    return z_mm, angle_deg


def _modes(wrap: bool) -> tuple[str, str]:
    return ("wrap" if wrap else "nearest", "nearest")


def smooth_map(dev: np.ndarray, sigma_px: tuple[float, float], wrap: bool,
               min_coverage: float = 0.5) -> np.ndarray:
    """NaN-aware Gaussian smoothing (normalised convolution).

    Parameters
    ----------
    dev:
        (frames, n_z) map (mm), NaN where no data.
    sigma_px:
        Gaussian sigma along frames and along z (px).
    wrap:
        Whether the frames axis is periodic.
    min_coverage:
        Least kernel weight of valid samples (0..1); below it the result is NaN.

    Returns
    -------
    numpy.ndarray
        The smoothed map (mm), NaN where coverage is too low.
    """
    valid = np.isfinite(dev)
    if sigma_px[0] <= 0 and sigma_px[1] <= 0:
        return np.where(valid, dev, np.nan)
    filled = np.where(valid, dev, 0.0)
    modes = _modes(wrap)
    num = ndimage.gaussian_filter(filled, sigma_px, mode=modes)
    den = ndimage.gaussian_filter(valid.astype(np.float64), sigma_px, mode=modes)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~(den >= min_coverage)] = np.nan
    return out


def _gain(sigma_px: tuple[float, float]) -> float:
    # The factor by which the smoothing scales white noise's sigma: the L2
    # norm of the kernel, measured on an impulse so truncation is included.
    if sigma_px[0] <= 0 and sigma_px[1] <= 0:
        return 1.0
    size = [2 * int(4 * s + 0.5) + 3 for s in sigma_px]
    impulse = np.zeros(size)
    impulse[size[0] // 2, size[1] // 2] = 1.0
    k = ndimage.gaussian_filter(impulse, sigma_px, mode="constant")
    return float(np.sqrt(np.sum(k * k)))


def hysteresis(score: np.ndarray, high: float, low: float, wrap: bool) -> np.ndarray:
    """Labels of the components of ``score > low`` that hold a ``score > high``.

    Parameters
    ----------
    score:
        (frames, n_z) map; NaN counts as below both thresholds.
    high, low:
        Seed and grow thresholds, in the units of ``score``.
    wrap:
        Whether frame 0 neighbours frame N-1.

    Returns
    -------
    numpy.ndarray
        (frames, n_z) int32 labels 1..n, 0 elsewhere.
    """
    with np.errstate(invalid="ignore"):
        grow = score > low
        seed = score > high
    labels = label_periodic(grow, wrap)
    keep = np.unique(labels[seed & (labels > 0)])
    lut = np.zeros(labels.max() + 1, dtype=np.int32)
    lut[keep] = np.arange(1, keep.size + 1, dtype=np.int32)
    return lut[labels]


def label_periodic(mask: np.ndarray, wrap: bool) -> np.ndarray:
    """8-connected labels of a mask, merged across the seam when ``wrap``.

    Parameters
    ----------
    mask:
        (frames, n_z) bool.
    wrap:
        Whether frame 0 neighbours frame N-1.

    Returns
    -------
    numpy.ndarray
        (frames, n_z) int32 labels 1..n (consecutive), 0 outside the mask.
    """
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    labels = labels.astype(np.int32)
    if not wrap or n == 0:
        return labels
    parent = np.arange(n + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    first, last = labels[0], labels[-1]
    for dz in (-1, 0, 1):
        a = first[max(dz, 0): len(first) + min(dz, 0)]
        b = last[max(-dz, 0): len(last) + min(-dz, 0)]
        for u, v in zip(a[(a > 0) & (b > 0)], b[(a > 0) & (b > 0)]):
            ru, rv = find(int(u)), find(int(v))
            if ru != rv:
                parent[max(ru, rv)] = min(ru, rv)
    roots = np.array([find(i) for i in range(n + 1)])
    _, dense = np.unique(roots, return_inverse=True)
    return dense.astype(np.int32)[labels]


# -- component geometry -----------------------------------------------------------------------

def frame_span(frames: np.ndarray, n_frames: int, wrap: bool) -> tuple[int, int, int]:
    """The run of frames a component covers.

    Parameters
    ----------
    frames:
        Frame indices of its pixels.
    n_frames:
        Frames in the map.
    wrap:
        Whether frame 0 follows frame N-1.

    Returns
    -------
    tuple of int
        ``(start, end, count)``: first and last frame (inclusive; ``start >
        end`` across the seam) and the frames from start to end.
    """
    u = np.unique(frames)
    if not wrap or u.size == 1:
        return int(u[0]), int(u[-1]), int(u[-1] - u[0] + 1)
    gaps = np.diff(np.concatenate([u, [u[0] + n_frames]]))
    i = int(np.argmax(gaps))  # the largest gap lies after u[i]
    start, end = int(u[(i + 1) % u.size]), int(u[i])
    return start, end, int((end - start) % n_frames + 1)


def angle_at(frame: float, angle_deg: np.ndarray, wrap: bool) -> float:
    """Part-frame angle (deg, in [0, 360)) at a fractional frame index."""
    n = angle_deg.size
    i0 = int(np.floor(frame)) % n
    frac = frame - np.floor(frame)
    i1 = (i0 + 1) % n if wrap else min(i0 + 1, n - 1)
    step = (angle_deg[i1] - angle_deg[i0] + 180.0) % 360.0 - 180.0
    return float((angle_deg[i0] + frac * step) % 360.0)


def _components(labels: np.ndarray):
    """``(label, frame indices, z indices)`` of each labelled component, each
    found inside its own bounding box (a map can hold hundreds)."""
    for lab, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None:
            continue
        fi, zi = np.nonzero(labels[box] == lab)
        yield lab, fi + box[0].start, zi + box[1].start


def _describe(fi: np.ndarray, zi: np.ndarray, value: np.ndarray, weight: np.ndarray,
              z_mm: np.ndarray, angle_deg: np.ndarray, arc_mm_per_frame: float,
              z_step_mm: float, wrap: bool) -> dict:
    """Kind-free measures of the component at pixels ``(fi, zi)``."""
    n_frames = value.shape[0]
    start, end, count = frame_span(fi, n_frames, wrap)
    unwrapped = np.where(fi < start, fi + n_frames, fi) if wrap else fi
    w = np.abs(weight[fi, zi])
    w = np.where(np.isfinite(w), w, 0.0)
    if w.sum() <= 0:
        w = np.ones_like(w)
    f_c = float(np.average(unwrapped, weights=w)) % n_frames
    z_c = float(np.average(zi, weights=w))
    v = value[fi, zi]
    v = v[np.isfinite(v)]
    depth = float(v[np.argmax(np.abs(v))]) if v.size else float("nan")
    return {
        "depth_mm": depth,
        "length_mm": count * arc_mm_per_frame,
        "width_mm": float(zi.max() - zi.min() + 1) * z_step_mm,
        "area_mm2": float(fi.size) * arc_mm_per_frame * z_step_mm,
        "frame_start": start, "frame_end": end, "frames": count,
        "z_mm": float(np.interp(z_c, np.arange(z_mm.size), z_mm)),
        "angle_deg": angle_at(f_c, angle_deg, wrap),
    }


# -- detectors --------------------------------------------------------------------------------

def scratch_local(dev: np.ndarray, z_step_mm: float,
                  params: ScratchParams = ScratchParams()) -> np.ndarray:
    """The map less its running median along z over ``baseline_mm``: what
    stands out of the local surface in height (mm, NaN where no data)."""
    dev = _check_map(dev)
    nz = max(3, int(round(params.baseline_mm / z_step_mm)) | 1)
    filled = np.where(np.isfinite(dev), dev, np.nan)
    pad = nz // 2
    padded = np.pad(filled, ((0, 0), (pad, pad)), mode="edge")
    # The nan-median of each window of the edge-padded rows (numba; the
    # same values as numpy's nanmedian over a sliding window view).
    base = running_nanmedian_rows(padded, pad)[:, pad:pad + filled.shape[1]]
    return filled - base


def line_average(local: np.ndarray, line_mm: float, arc_mm_per_frame: float,
                 wrap: bool = True) -> np.ndarray:
    """NaN-aware moving average along the frames over ``line_mm`` (NaN
    where under half the window has data)."""
    nf = max(1, int(round(line_mm / arc_mm_per_frame)))
    valid = np.isfinite(local)
    mode = "wrap" if wrap else "nearest"
    num = ndimage.uniform_filter1d(np.where(valid, local, 0.0), nf, axis=0, mode=mode)
    den = ndimage.uniform_filter1d(valid.astype(np.float64), nf, axis=0, mode=mode)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~(den >= 0.5)] = np.nan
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
        out[:, :n] = sum(resp[:, k:k + n] for k in range(width)) / width
    return out


def _spread(values: np.ndarray, width: int) -> np.ndarray:
    """Each bin takes the largest of the windows of ``width`` bins starting
    at or before it that cover it (NaN ignored)."""
    if width <= 1:
        return values
    filled = np.where(np.isfinite(values), values, -np.inf)
    out = ndimage.maximum_filter1d(filled, width, axis=1, mode="constant", cval=-np.inf,
                                   origin=(width - 1) // 2)
    return np.where(np.isfinite(out), out, np.nan)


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


def find_scratches(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                   arc_mm_per_frame: float, z_step_mm: float,
                   params: ScratchParams = ScratchParams(),
                   wrap: bool = True) -> tuple[list[Defect], np.ndarray]:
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

    Returns
    -------
    tuple
        The scratches (``kind="scratch"``, labels 1..n) and their (frames,
        n_z) int32 label image.
    """
    dev = _check_map(dev)
    z_mm, angle_deg = _check_grid(dev, z_mm, angle_deg, arc_mm_per_frame, z_step_mm)
    if params.detrend:
        # A band of height that differs all the way round (a camera-fixed
        # highlight's rows, a golden's own error) is not a scratch.
        dev = detrend_map(dev)
    local = scratch_local(dev, z_step_mm, params)
    grooves = params.grooves_only
    # A bank of line filters (a length along the frames, a width across),
    # each run as a detector of its own against its own noise; a line seen
    # by several is kept once, from the filter that sees it most clearly.
    candidates: list[tuple[float, tuple[np.ndarray, np.ndarray], dict]] = []
    for length in params.line_mm:
        along = line_average(local, length, arc_mm_per_frame, wrap)
        for width in params.width_bins:
            resp = _across(along, width)
            # The response is an average over ``nf`` frames: its noise is
            # estimated from every (nf / 4)-th frame, which holds the same.
            stride = max(1, int(round(length / arc_mm_per_frame)) // 4)
            sample = resp[::stride]
            finite = sample[np.isfinite(sample)]
            if finite.size == 0:
                continue
            sigma = _MAD_TO_SIGMA * float(np.median(np.abs(finite - np.median(finite))))
            if not sigma > 0:
                continue
            depth = -resp if grooves else np.abs(resp)
            scale = band_noise_scale(resp, stride=stride) if params.per_height_noise else 1.0
            with np.errstate(invalid="ignore"):
                u = depth / (sigma * scale)
                # Seeds need the seed floor's depth, growth the grow floor's.
                score = np.where(depth >= params.grow_floor_mm, u, 0.0)
                score = np.where(depth >= params.seed_floor_mm, score,
                                 np.minimum(score, params.k_high))
            labels = hysteresis(_spread(score, width), params.k_high, params.k_low, wrap)
            reach = max(1, int(round(length / arc_mm_per_frame))) // 2 + 1
            depth_bins = _spread(depth, width)
            for _, fi, zi in _components(labels):
                # Wider than a scratch where the filter found it: a blob
                # (a dent's flank, a stretch of bad profiles), however narrow
                # its deepest core.
                if (zi.max() - zi.min() + 1 - (width - 1)) * z_step_mm > params.max_width_mm:
                    continue
                fi, zi = _line_extent(fi, zi, depth_bins, reach, wrap)
                if fi.size == 0:
                    continue
                d = _describe(fi, zi, along, along, z_mm, angle_deg, arc_mm_per_frame,
                              z_step_mm, wrap)
                if (d["length_mm"] < params.min_length_mm or d["width_mm"] > params.max_width_mm
                        or d["length_mm"] < params.min_aspect * d["width_mm"]
                        or d["frames"] < params.min_frames):
                    continue
                candidates.append((float(np.nanmax(score[fi, zi])), (fi, zi), d))
    out_labels = np.zeros(dev.shape, dtype=np.int32)
    found: list[Defect] = []
    for _, where, d in sorted(candidates, key=lambda c: -c[0]):
        if (out_labels[where] > 0).any():
            continue  # the same line, seen better by another filter
        new = len(found) + 1
        out_labels[where] = new
        found.append(_defect(new, "scratch", d))
    return found, out_labels


def _defect(label: int, kind: str, d: dict) -> Defect:
    return Defect(label=label, kind=kind, depth_mm=d["depth_mm"], length_mm=d["length_mm"],
                  width_mm=d["width_mm"], area_mm2=d["area_mm2"],
                  frame_start=d["frame_start"], frame_end=d["frame_end"],
                  z_mm=d["z_mm"], angle_deg=d["angle_deg"])


def find_dents_bumps(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                     arc_mm_per_frame: float, z_step_mm: float,
                     params: DefectParams = DefectParams(), wrap: bool = True,
                     exclude: np.ndarray | None = None) -> tuple[list[Defect], np.ndarray]:
    """Dents (negative) and bumps (positive) by hysteresis on the smoothed map.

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
        Thresholds and minimum sizes.
    wrap:
        Whether the map is a full revolution.
    exclude:
        Optional (frames, n_z) bool of pixels already explained (scratches);
        a component lying mostly on them is dropped.

    Returns
    -------
    tuple
        The defects (labels 1..n) and their (frames, n_z) int32 label image.
    """
    dev = _check_map(dev)
    z_mm, angle_deg = _check_grid(dev, z_mm, angle_deg, arc_mm_per_frame, z_step_mm)
    if params.detrend:
        dev = detrend_map(dev)
    sigma_px = (params.smooth_mm / arc_mm_per_frame, params.smooth_mm / z_step_mm)
    smooth = smooth_map(dev, sigma_px, wrap, params.min_coverage)
    sigma = noise_sigma(dev) * _gain(sigma_px)
    high = max(params.k_high * sigma, params.seed_floor_mm)
    low = max(params.k_low * sigma, params.grow_floor_mm)
    scale = band_noise_scale(smooth) if params.per_height_noise else 1.0
    out_labels = np.zeros(dev.shape, dtype=np.int32)
    found: list[Defect] = []
    for kind, sign in (("dent", -1.0), ("bump", 1.0)):
        labels = hysteresis(sign * smooth / scale, high, low, wrap)
        for _, fi, zi in _components(labels):
            if exclude is not None and np.count_nonzero(exclude[fi, zi]) * 2 > fi.size:
                continue
            d = _describe(fi, zi, smooth, smooth, z_mm, angle_deg, arc_mm_per_frame,
                          z_step_mm, wrap)
            if (d["frames"] < params.min_frames or d["length_mm"] < params.min_length_mm
                    or d["width_mm"] < params.min_width_mm):
                continue
            new = len(found) + 1
            free = out_labels[fi, zi] == 0
            out_labels[fi[free], zi[free]] = new
            found.append(_defect(new, kind, d))
    return found, out_labels


def find_defects(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                 arc_mm_per_frame: float, z_step_mm: float,
                 params: DefectParams = DefectParams(),
                 scratch: ScratchParams | None = ScratchParams(),
                 wrap: bool = True) -> tuple[list[Defect], np.ndarray]:
    """All defects of a part: scratches first, then dents and bumps.

    Parameters
    ----------
    dev:
        (frames, n_z) signed deviation (mm, positive outward), NaN where no data.
    z_mm:
        (n_z,) bin centres (mm).
    angle_deg:
        (frames,) part-frame angles (deg).
    arc_mm_per_frame, z_step_mm:
        Grid steps (mm).
    params:
        Dent and bump segmentation.
    scratch:
        The scratch detector's parameters, or ``None`` to skip it.
    wrap:
        Whether the map is a full revolution (frame 0 follows frame N-1).

    Returns
    -------
    tuple
        The defects, labels 1..n in list order (scratches first), and the
        (frames, n_z) int32 label image (0: no defect).
    """
    dev = _check_map(dev)
    scratches: list[Defect] = []
    s_labels = np.zeros(dev.shape, dtype=np.int32)
    if scratch is not None:
        scratches, s_labels = find_scratches(dev, z_mm, angle_deg, arc_mm_per_frame,
                                             z_step_mm, scratch, wrap)
    blobs, b_labels = find_dents_bumps(dev, z_mm, angle_deg, arc_mm_per_frame, z_step_mm,
                                       params, wrap, exclude=s_labels > 0)
    offset = len(scratches)
    labels = s_labels.copy()
    put = (b_labels > 0) & (labels == 0)
    labels[put] = b_labels[put] + offset
    return scratches + [replace(b, label=b.label + offset) for b in blobs], labels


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
