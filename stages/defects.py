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
        Length (mm, along the circumference) of the moving average that
        integrates a scratch along its length.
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
    line_mm: float = 6.0
    k_high: float = 6.0
    k_low: float = 3.0
    seed_floor_mm: float = 0.01
    grow_floor_mm: float = 0.005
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

def band_noise_scale(values: np.ndarray, smooth_bins: int = 2) -> np.ndarray:
    """(1, n_z) factor >= 1 by which each height bin's noise exceeds the
    typical bin's: the robust spread of the bin over the frames against the
    median of those spreads. Thresholds scaled by it hold a constant false
    alarm rate where some heights are noisier than others (rows a highlight
    blinds in one camera every turn, a dim band)."""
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


def _describe(mask: np.ndarray, value: np.ndarray, weight: np.ndarray, z_mm: np.ndarray,
              angle_deg: np.ndarray, arc_mm_per_frame: float, z_step_mm: float,
              wrap: bool) -> dict:
    n_frames = mask.shape[0]
    fi, zi = np.nonzero(mask)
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

def scratch_response(dev: np.ndarray, arc_mm_per_frame: float, z_step_mm: float,
                     params: ScratchParams = ScratchParams(), wrap: bool = True) -> np.ndarray:
    """The line filter's response: local depth of narrow-in-z, long-in-frames lines.

    The map minus its running median along z (over ``baseline_mm``),
    averaged along the frames over ``line_mm`` (NaN-aware).

    Returns
    -------
    numpy.ndarray
        (frames, n_z) response (mm), NaN where no data.
    """
    dev = _check_map(dev)
    nz = max(3, int(round(params.baseline_mm / z_step_mm)) | 1)
    filled = np.where(np.isfinite(dev), dev, np.nan)
    # nan-median along z through a sliding window view
    pad = nz // 2
    padded = np.pad(filled, ((0, 0), (pad, pad)), mode="edge")
    # The nan-median of each window of the edge-padded rows (numba; the
    # same values as numpy's nanmedian over a sliding window view).
    base = running_nanmedian_rows(padded, pad)[:, pad:pad + filled.shape[1]]
    local = filled - base
    nf = max(1, int(round(params.line_mm / arc_mm_per_frame)))
    valid = np.isfinite(local)
    mode = "wrap" if wrap else "nearest"
    num = ndimage.uniform_filter1d(np.where(valid, local, 0.0), nf, axis=0, mode=mode)
    den = ndimage.uniform_filter1d(valid.astype(np.float64), nf, axis=0, mode=mode)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~(den >= 0.5)] = np.nan
    return out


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
    resp = scratch_response(dev, arc_mm_per_frame, z_step_mm, params, wrap)
    finite = resp[np.isfinite(resp)]
    if finite.size == 0:
        return [], np.zeros(dev.shape, dtype=np.int32)
    sigma = _MAD_TO_SIGMA * float(np.median(np.abs(finite - np.median(finite))))
    high = max(params.k_high * sigma, params.seed_floor_mm)
    low = max(params.k_low * sigma, params.grow_floor_mm)
    score = -resp if params.grooves_only else np.abs(resp)
    if params.per_height_noise:
        score = score / band_noise_scale(resp)
    labels = hysteresis(score, high, low, wrap)
    out_labels = np.zeros(dev.shape, dtype=np.int32)
    found: list[Defect] = []
    for lab in range(1, labels.max() + 1):
        mask = labels == lab
        d = _describe(mask, resp, resp, z_mm, angle_deg, arc_mm_per_frame, z_step_mm, wrap)
        if (d["length_mm"] < params.min_length_mm or d["width_mm"] > params.max_width_mm
                or d["length_mm"] < params.min_aspect * d["width_mm"]
                or int(mask.any(axis=1).sum()) < params.min_frames):
            continue
        new = len(found) + 1
        out_labels[mask] = new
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
        for lab in range(1, labels.max() + 1):
            mask = labels == lab
            if exclude is not None and np.count_nonzero(mask & exclude) * 2 > mask.sum():
                continue
            d = _describe(mask, smooth, smooth, z_mm, angle_deg, arc_mm_per_frame,
                          z_step_mm, wrap)
            if (d["frames"] < params.min_frames or d["length_mm"] < params.min_length_mm
                    or d["width_mm"] < params.min_width_mm):
                continue
            new = len(found) + 1
            out_labels[mask & (out_labels == 0)] = new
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
