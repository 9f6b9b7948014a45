"""Noise-aware segmentation of a part's unwrapped deviation map.

The map ``dev`` (frames, n_z) holds the signed deviation from the reference
surface in mm (positive outward), NaN where there is no data. Rows are laser
profiles (``arc_mm_per_frame`` mm of circumference apart), columns height
bins (``z_step_mm`` mm apart). The noise sigma is estimated from the map
itself (MAD of its second difference along z); the map is detrended and
smoothed; hysteresis thresholds give connected components, labelled across
the seam of a full revolution (``wrap=True``: frame 0 follows frame N-1),
and each component is described as a :class:`Defect`. The dent, bump and
scratch detectors (``defects``, ``scratches``) are built on these.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from stages.filters import _select, nanmedian_axis
from stages.jit import njit

KINDS = ("dent", "bump", "scratch")
#: MAD to sigma for a normal distribution.
MAD_TO_SIGMA = 1.4826
#: The variance of a second difference of white noise is 6 sigma^2.
_SECOND_DIFF_VAR = 6.0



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
        spread = MAD_TO_SIGMA * nanmedian_axis(np.abs(resid), 0)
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
    dev = check_map(dev)
    # The finite second differences and the median of their distance to
    # their median, by selection in one compiled pass (np.median's values:
    # a median is the same number whichever way it is found).
    mad = _second_diff_mad(np.ascontiguousarray(dev))
    if mad != mad:
        return 0.0
    return float(MAD_TO_SIGMA * mad / np.sqrt(_SECOND_DIFF_VAR))


@njit(cache=True, nogil=True)
def _median_of(buf, n):
    """np.median of ``buf[:n]`` (finite values, n >= 1), reordering it: the
    middle one, or the mean of the two middle ones."""
    lo, hi = (n - 1) // 2, n // 2
    _select(buf, n, lo)
    low = buf[lo]
    if hi == lo:
        return low
    high = buf[hi]  # the smallest of those after the lower middle
    for j in range(hi + 1, n):
        if buf[j] < high:
            high = buf[j]
    return (low + high) / 2.0


def finite_mad(values: np.ndarray) -> float:
    """``np.median(np.abs(f - np.median(f)))`` of the finite values ``f`` of
    a 2D array (unscaled), by selection in one compiled pass; NaN when none
    is finite."""
    v = np.ascontiguousarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected a 2D array, got shape {v.shape}")
    return float(_finite_mad(v))


@njit(cache=True, nogil=True)
def _mad_of(buf, n):
    """``np.median(np.abs(x - np.median(x)))`` of ``x = buf[:n]`` (finite
    values), reordering and overwriting it; NaN when ``n`` is 0."""
    if n == 0:
        return np.nan
    med = _median_of(buf, n)
    for k in range(n):
        buf[k] = np.abs(buf[k] - med)
    return _median_of(buf, n)


@njit(cache=True, nogil=True)
def _finite_mad(v):
    buf = np.empty(v.size)
    n = 0
    for i in range(v.shape[0]):
        for j in range(v.shape[1]):
            x = v[i, j]
            if np.isfinite(x):
                buf[n] = x
                n += 1
    return _mad_of(buf, n)


@njit(cache=True, nogil=True)
def _second_diff_mad(dev):
    """``np.median(np.abs(h - np.median(h)))`` of the finite second
    differences ``h`` along z of a map; NaN when there is none."""
    n_f, n_z = dev.shape
    buf = np.empty(n_f * max(n_z - 2, 0))
    n = 0
    for i in range(n_f):
        for j in range(n_z - 2):
            h = dev[i, j] - 2.0 * dev[i, j + 1] + dev[i, j + 2]
            if np.isfinite(h):
                buf[n] = h
                n += 1
    return _mad_of(buf, n)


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


def check_map(dev: np.ndarray) -> np.ndarray:
    dev = np.asarray(dev, dtype=np.float64)
    if dev.ndim != 2 or dev.shape[0] < 2 or dev.shape[1] < 3:
        raise ValueError(f"expected a (frames, n_z) map with frames >= 2 and n_z >= 3, "
                         f"got shape {dev.shape}")
    return dev


def check_grid(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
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


def smoothing_gain(sigma_px: tuple[float, float]) -> float:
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
    score = np.ascontiguousarray(score, dtype=np.float64)
    labels = np.zeros(score.shape, np.int32)
    if score.size:
        _grow_from_seeds(score, float(high), float(low), bool(wrap), labels)
    return labels


@njit(cache=True, nogil=True)
def _flood(grow, labels, stack, f0, z0, value, wrap):
    """Give ``value`` to the 8-connected (frames periodic with ``wrap``)
    pixels of ``grow`` reachable from (f0, z0) whose label is not yet
    ``value``; ``stack`` holds at least every pixel."""
    n_f, n_z = grow.shape
    labels[f0, z0] = value
    stack[0] = f0 * n_z + z0
    top = 1
    while top > 0:
        top -= 1
        f = stack[top] // n_z
        z = stack[top] % n_z
        for df in (-1, 0, 1):
            g = f + df
            if g < 0 or g >= n_f:
                if not wrap:
                    continue
                g %= n_f
            for dz in (-1, 0, 1):
                y = z + dz
                if y < 0 or y >= n_z or (df == 0 and dz == 0):
                    continue
                if grow[g, y] and labels[g, y] != value:
                    labels[g, y] = value
                    stack[top] = g * n_z + y
                    top += 1


@njit(cache=True, nogil=True)
def _grow_from_seeds(score, high, low, wrap, labels):
    """``hysteresis`` in two passes: every component reached from a seed is
    marked (-1), then the marked ones are numbered 1, 2, ... in the order
    of their first pixel (row-major), the order ``label_periodic``'s labels
    and the lookup of the seeded ones give."""
    n_f, n_z = score.shape
    grow = score > low           # NaN is below both
    stack = np.empty(n_f * n_z, np.int64)
    for f in range(n_f):
        for z in range(n_z):
            if score[f, z] > high and grow[f, z] and labels[f, z] == 0:
                _flood(grow, labels, stack, f, z, -1, wrap)
    n = 0
    for f in range(n_f):
        for z in range(n_z):
            if labels[f, z] == -1:
                n += 1
                _flood(grow, labels, stack, f, z, n, wrap)


def dilate_line(mask: np.ndarray, half: int, axis: int) -> np.ndarray:
    """``scipy.ndimage.binary_dilation(mask, structure)`` of a 2D bool mask
    with a line of ``2 * half + 1`` ones along ``axis`` (0 or 1) as its
    structure, outside the mask counting as False: whether any pixel within
    ``half`` along that axis is set. The same booleans, in one compiled
    pass with a running count (scipy's dilation walks the structure per
    pixel: some 50 ms on a part's map)."""
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    if m.ndim != 2 or axis not in (0, 1):
        raise ValueError(f"expected a 2D mask and axis 0 or 1, got shape {m.shape}, axis {axis}")
    half = int(half)
    if half < 0:
        raise ValueError(f"half must be >= 0, got {half}")
    out = np.empty(m.shape, np.bool_)
    if m.size:
        (_dilate_rows if axis == 1 else _dilate_cols)(m, half, out)
    return out


@njit(cache=True, nogil=True)
def _dilate_rows(m, half, out):
    n_r, n_c = m.shape
    for i in range(n_r):
        count = 0
        for j in range(min(half, n_c)):
            count += m[i, j]
        for j in range(n_c):
            k = j + half
            if k < n_c:
                count += m[i, k]
            k = j - half - 1
            if k >= 0:
                count -= m[i, k]
            out[i, j] = count > 0


@njit(cache=True, nogil=True)
def _dilate_cols(m, half, out):
    n_r, n_c = m.shape
    count = np.zeros(n_c, np.int64)
    for i in range(min(half, n_r)):
        for j in range(n_c):
            count[j] += m[i, j]
    for i in range(n_r):
        k = i + half
        if k < n_r:
            for j in range(n_c):
                count[j] += m[k, j]
        k = i - half - 1
        if k >= 0:
            for j in range(n_c):
                count[j] -= m[k, j]
        for j in range(n_c):
            out[i, j] = count[j] > 0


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


def components(labels: np.ndarray):
    """``(label, frame indices, z indices)`` of each labelled component, each
    found inside its own bounding box (a map can hold hundreds)."""
    for lab, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None:
            continue
        fi, zi = np.nonzero(labels[box] == lab)
        yield lab, fi + box[0].start, zi + box[1].start


def describe_component(fi: np.ndarray, zi: np.ndarray, value: np.ndarray, weight: np.ndarray,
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

def as_defect(label: int, kind: str, d: dict) -> Defect:
    """A component's description (``describe_component``) as a :class:`Defect`."""
    return Defect(label=label, kind=kind, depth_mm=d["depth_mm"], length_mm=d["length_mm"],
                  width_mm=d["width_mm"], area_mm2=d["area_mm2"],
                  frame_start=d["frame_start"], frame_end=d["frame_end"],
                  z_mm=d["z_mm"], angle_deg=d["angle_deg"])
