"""The thesis's laser detector for ambient light (chapter 4), per image row.

Per row: Gaussian smoothing, local maxima, the one nearest the brightest pixel
to start, then row-to-row tracking in a +-``window_px`` window with the six
special cases:

1. a highlight beside the line: tracking keeps the line, the window never
   reaches the highlight;
2. a highlight merged with the line: only a broad or saturated peak where the
   line should be -> the row is HELD (not trusted) and left to the
   cross-camera repair;
3. holes: no peak above ``min_peak_grey`` -> HOLE;
4. a height jump outside the window: nothing in the window -> the search is
   widened to +-``widen_px`` and the nearest laser-like peak taken (WIDENED);
   a track lost for ``reacquire_rows`` rows is re-seeded where the line
   resumes farther off (two acquisition rows agreeing; WIDENED too);
5. a sharp laser peak beside a broad brighter highlight: only laser-like
   (narrow) peaks are candidates, the nearest to the previous row wins;
6. a diffused line with two close peaks: peaks closer than
   ``double_merge_px`` are fitted as one (their average); farther, nearest.

"Laser-like" means a smoothed FWHM within ``width_tolerance`` of the line's
running width, learnt from the longest steady run of rows. The centre is a
least-squares Gaussian fit on the raw pixels (``stages.frame.detect.subpixel``)
over +-``fit_span`` smoothed line widths, so that the background and its
slope are held by pixels beyond the line's flanks.
Grey levels are in 8-bit units whatever the bit depth.
"""
from __future__ import annotations

import threading
from dataclasses import asdict, dataclass

import cv2
import numpy as np
from stages.jit import njit  # numba's, compiled on first call

# Reassociation and contraction only: NaN and infinity checks stay valid.
_FAST = {"reassoc", "contract", "arcp"}

from stages.frame.detect.subpixel import centroid, clipped_centre_guided, fit_gaussian


@dataclass(frozen=True)
class ClassicalParams:
    """Parameters of the classical detector (px, grey levels in 8-bit units)."""

    smooth_sigma_px: float = 1.2
    window_px: int = 10
    widen_px: int = 40
    min_peak_grey: float = 12.0
    low_contrast_grey: float = 30.0
    double_merge_px: float = 5.0
    width_tolerance: float = 1.6
    diffuse_ratio: float = 1.25
    saturation_grey: float = 250.0
    fit_half_px: int = 4
    #: The Gaussian fit's half window in the line's smoothed FWHMs (at least
    #: ``fit_half_px``): pixels beyond the line's flanks pin its background
    #: and slope, which a window of the flanks alone leaves to the noise.
    fit_span: float = 1.3
    fit_iterations: int = 8
    background_px: int = 10
    acquire_stride: int = 16
    track_step_px: float = 3.0
    seed_slope: float = 0.2
    #: After this many rows without a line, the acquisition samples ahead may
    #: re-seed the track wherever the line resumes (beyond the widened
    #: search): two consecutive samples that agree, laser-like and not weak.
    reacquire_rows: int = 32

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class LineDetection:
    """One camera's line: per image row (px, stored-image columns)."""

    centre: np.ndarray   # float64 (rows,), NaN where none
    peak: np.ndarray     # fitted amplitude (grey above background)
    width: np.ndarray    # fitted Gaussian sigma (px)
    flags: np.ndarray    # uint16 (rows,), stages.frame.detect.flags
    line_width_px: float = float("nan")   # the line's smoothed FWHM the track used
    seed_row: int = -1                     # where the track started


def to_grey8(image: np.ndarray) -> np.ndarray:
    """An image as float32 in 8-bit grey units (a 16-bit frame is scaled)."""
    scale = 255.0 / 65535.0 if image.dtype == np.uint16 else 1.0
    return image.astype(np.float32) * np.float32(scale)


def gaussian_kernel(sigma_px: float) -> np.ndarray:
    """The row-smoothing kernel: a sampled Gaussian of +-3 sigma (px), sum 1."""
    k = 2 * int(np.ceil(3 * sigma_px)) + 1
    return cv2.getGaussianKernel(k, sigma_px).ravel().astype(np.float64)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _local_bg(s, i, inner, outer):
    n = s.shape[0]
    m = 1e30
    for j in range(i - outer, i - inner + 1):
        if 0 <= j < n and s[j] < m:
            m = s[j]
    for j in range(i + inner, i + outer + 1):
        if 0 <= j < n and s[j] < m:
            m = s[j]
    if m == 1e30:
        m = s[i]
    return m


@njit(cache=True, nogil=True, fastmath=_FAST)
def _half_width(s, i, step, outer):
    """Distance (px) from the peak at i to its half height on one side,
    against that side's own minimum (a peak on a highlight's flank keeps its
    true width on the far side)."""
    n = s.shape[0]
    lo = s[i]
    for k in range(1, outer + 1):
        j = i + step * k
        if j < 0 or j >= n:
            break
        if s[j] < lo:
            lo = s[j]
    half = lo + 0.5 * (s[i] - lo)
    j = i
    while 0 < j < n - 1 and s[j] > half and abs(j - i) < outer:
        j += step
    if s[j] > half:
        return float(outer)
    prev = j - step
    return abs(j - i) - (half - s[j]) / (s[prev] - s[j] + 1e-9)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _fwhm(s, i, outer):
    """Width of a smoothed peak: twice its narrower half-width (px)."""
    return 2.0 * min(_half_width(s, i, -1, outer), _half_width(s, i, 1, outer))


@njit(cache=True, nogil=True, fastmath=_FAST)
def _peaks(s, lo, hi, min_peak, bg_inner, bg_outer, out_pos, out_con, out_wid):
    """Local maxima of s in [lo, hi] with contrast >= min_peak."""
    n = s.shape[0]
    if lo < 1:
        lo = 1
    if hi > n - 2:
        hi = n - 2
    count = 0
    for i in range(lo, hi + 1):
        if s[i] >= s[i - 1] and s[i] > s[i + 1]:
            bg = _local_bg(s, i, bg_inner, bg_outer)
            con = s[i] - bg
            if con >= min_peak and count < out_pos.shape[0]:
                out_pos[count] = i
                out_con[count] = con
                out_wid[count] = _fwhm(s, i, bg_outer)
                count += 1
    return count


@njit(cache=True, nogil=True, fastmath=_FAST)
def _best_in_row(s, min_peak, bg_inner, bg_outer, pos, con, wid):
    """Acquisition: the local maximum nearest the brightest pixel."""
    n = s.shape[0]
    cnt = _peaks(s, 1, n - 2, min_peak, bg_inner, bg_outer, pos, con, wid)
    if cnt == 0:
        return -1, 0.0
    bright = 0
    for i in range(n):
        if s[i] > s[bright]:
            bright = i
    best = 0
    for k in range(1, cnt):
        if abs(pos[k] - bright) < abs(pos[best] - bright):
            best = k
    return pos[best], wid[best]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _ensure(raw, s, lo_v, hi_v, r, a, b, kern):
    """Smooth row r of ``raw`` over columns [a, b) into ``s`` unless done:
    only the columns the search reads are ever smoothed (px)."""
    cols = raw.shape[1]
    hk = kern.shape[0] // 2
    a = max(a, 0)
    b = min(b, cols)
    if a >= b:
        return
    if lo_v[r] < 0:
        segs = ((a, b), (0, 0))
        lo_v[r] = a
        hi_v[r] = b
    else:
        # Extend to the union; the gap between old and new ranges is filled.
        segs = ((a, lo_v[r]), (hi_v[r], b))
        lo_v[r] = min(lo_v[r], a)
        hi_v[r] = max(hi_v[r], b)
    for seg in segs:
        for i in range(seg[0], seg[1]):
            acc = 0.0
            for k in range(kern.shape[0]):
                j = i + k - hk
                if j < 0:
                    j = 0
                elif j >= cols:
                    j = cols - 1
                acc += kern[k] * raw[r, j]
            s[r, i] = acc


@njit(cache=True, nogil=True, fastmath=_FAST)
def _persistent(raw, s, lo_v, hi_v, kern, margin, r, direction, col, min_peak, bg_inner,
                bg_outer, rows_back=3):
    """Whether the ``rows_back`` rows before r (in tracking order) all hold a
    local maximum within 1 px of ``col``."""
    rows, cols = s.shape
    for b in range(1, rows_back + 1):
        q = r - direction * b
        if q < 0 or q >= rows:
            return False
        _ensure(raw, s, lo_v, hi_v, q, col - margin, col + margin + 1, kern)
        found = False
        for j in range(max(col - 1, 1), min(col + 2, cols - 1)):
            if s[q, j] >= s[q, j - 1] and s[q, j] > s[q, j + 1] and \
                    s[q, j] - _local_bg(s[q], j, bg_inner, bg_outer) >= min_peak:
                found = True
        if not found:
            return False
    return True


@njit(cache=True, nogil=True, fastmath=_FAST)
def _track(raw, s, kern, window, widen, min_peak, low_con, merge, tol, diffuse, sat, half, iters,
           bgw, stride, max_slope, step_px, reacquire, span_ratio, centre, peak, width, flg,
           info):
    """``s`` is scratch space of ``raw``'s shape: only the columns the
    search reads are smoothed into it, which ``lo_v``/``hi_v`` record, so
    what it held before does not matter."""
    rows, cols = raw.shape
    lo_v = np.full(rows, -1, np.int64)
    hi_v = np.full(rows, -1, np.int64)
    pos = np.zeros(64, np.int64)
    con = np.zeros(64)
    wid = np.zeros(64)
    bg_inner = half
    bg_outer = half + bgw
    # 1. Acquisition on every stride-th row (a whole-row search is the
    # costly part), then the longest steady run of samples seeds the track.
    n_s = (rows + stride - 1) // stride
    first = np.full(n_s, -1, np.int64)
    fw = np.zeros(n_s)
    clipped = np.zeros(n_s, np.bool_)
    for i in range(n_s):
        _ensure(raw, s, lo_v, hi_v, i * stride, 0, cols, kern)
        first[i], fw[i] = _best_in_row(s[i * stride], min_peak, bg_inner, bg_outer, pos, con, wid)
        clipped[i] = first[i] >= 0 and raw[i * stride, first[i]] >= sat
    # A clipped pick is more likely a highlight than the line: seed on
    # unclipped samples, unless the line itself is clipped nearly everywhere.
    if (clipped & (first >= 0)).sum() * 2 < (first >= 0).sum():
        for i in range(n_s):
            if clipped[i]:
                first[i] = -1
    # Between samples the line moves little (it is nearly along the columns);
    # a looser tolerance would let a run hop onto a highlight beside it.
    step_tol = 2.0 + stride * max_slope
    best_len, best_end, run = 0, -1, 0
    for i in range(n_s):
        if first[i] >= 0 and i > 0 and first[i - 1] >= 0 and \
                abs(first[i] - first[i - 1]) <= step_tol:
            run += 1
        elif first[i] >= 0:
            run = 1
        else:
            run = 0
        if run > best_len:
            best_len, best_end = run, i
    if best_len < 3:
        for r in range(rows):
            flg[r] = 1  # HOLE
            centre[r] = np.nan
        return
    seed_i = best_end - best_len // 2
    seed = seed_i * stride
    # The line's own width from the steady run (median of smoothed FWHM).
    ws = np.sort(fw[best_end - best_len + 1: best_end + 1])
    line_w = ws[ws.shape[0] // 2]
    info[0] = line_w
    info[1] = seed
    # A wide line (a photograph, a defocused rig) needs a wider fit window.
    half = max(half, int(np.ceil(0.85 * line_w)))
    # The Gaussian fit reaches this much farther than the search's half.
    fit_extra = max(half, int(np.ceil(span_ratio * line_w))) - half
    bg_inner = half
    bg_outer = half + bgw
    margin = bg_outer + 2
    for direction in (1, -1):
        prev = float(first[seed_i])
        r = seed if direction == 1 else seed - 1
        lost = 0
        while 0 <= r < rows:
            row_s = s[r]
            row_r = raw[r]
            f = 0
            if lost >= reacquire and r % stride == 0:
                # Long lost (the line resumes on another surface, farther
                # off than the widened search reaches): re-seed from this
                # sample row if it and the next sample ahead agree on a
                # laser-like line. (Its rows before this sample are left:
                # they would look like a camera-fixed highlight.)
                i = r // stride
                j = i + direction
                if 0 <= j < n_s and first[i] >= 0 and first[j] >= 0 and \
                        abs(first[i] - first[j]) <= step_tol and \
                        fw[i] <= tol * line_w and abs(first[i] - prev) > widen and \
                        row_s[first[i]] - _local_bg(row_s, first[i], bg_inner, bg_outer) \
                        >= low_con:
                    prev = float(first[i])
                    f |= 4  # WIDENED: found past a jump beyond the search
            lo = int(prev) - window
            hi = int(prev) + window + 1
            _ensure(raw, s, lo_v, hi_v, r, lo - margin, hi + margin + 1, kern)
            cnt = _peaks(row_s, lo, hi, min_peak, bg_inner, bg_outer, pos, con, wid)
            # Laser-like candidates: narrow enough for the line.
            best = -1
            broad = False
            for k in range(cnt):
                # No lower width bound here: on a highlight's flank the line's
                # narrower half is measured against the dip and reads narrow.
                if wid[k] <= tol * line_w:
                    # A peak off the track that the rows before already show
                    # at the same column is a camera-fixed highlight, not
                    # the line moving (the line is missing here: a hole).
                    if abs(pos[k] - prev) > step_px and \
                            _persistent(raw, s, lo_v, hi_v, kern, margin, r, direction,
                                        pos[k], min_peak, bg_inner, bg_outer):
                        continue
                    if best < 0 or abs(pos[k] - prev) < abs(pos[best] - prev):
                        best = k
                elif abs(pos[k] - prev) <= window:
                    broad = True
            if best < 0 and not broad:
                # Case 4 or 3: widen the search; a hole stays empty.
                _ensure(raw, s, lo_v, hi_v, r, int(prev) - widen - margin,
                        int(prev) + widen + margin + 1, kern)
                cnt = _peaks(row_s, int(prev) - widen, int(prev) + widen + 1, min_peak,
                             bg_inner, bg_outer, pos, con, wid)
                for k in range(cnt):
                    # A widened find must be a real line: not weak, and not a
                    # peak that the rows already tracked show at the same
                    # column (a camera-fixed highlight stays put; a line
                    # after a jump is new there).
                    if wid[k] <= tol * line_w and wid[k] >= line_w / tol and \
                            con[k] >= low_con and \
                            not _persistent(raw, s, lo_v, hi_v, kern, margin, r, direction,
                                            pos[k], min_peak, bg_inner, bg_outer):
                        if best < 0 or abs(pos[k] - prev) < abs(pos[best] - prev):
                            best = k
                if best >= 0:
                    f |= 4  # WIDENED
            if best < 0:
                centre[r] = np.nan
                flg[r] = 32 if broad else 1  # HELD (merged highlight) or HOLE
                lost += 1
                r += direction
                continue
            c0 = float(pos[best])
            fit_half = half
            if wid[best] > diffuse * line_w:
                # Case 6 with the two peaks merged by smoothing: a flat top.
                f |= 64  # DOUBLE
                fit_half = half + 1
            # Case 6: a second narrow peak close by -> fit both as one line.
            for k in range(cnt):
                if k != best and abs(pos[k] - pos[best]) <= merge and \
                        wid[k] <= tol * line_w * 1.5 and con[k] >= 0.5 * con[best]:
                    c0 = 0.5 * (pos[k] + pos[best])
                    fit_half = half + int(abs(pos[k] - pos[best]) // 2 + 1)
                    f |= 64  # DOUBLE
                    break
            s0 = max(line_w / 2.3548, 0.5)
            top = 0.0
            for i in range(max(int(c0) - 1, 0), min(int(c0) + 2, cols)):
                top = max(top, row_r[i])
            if top >= sat:
                bg = _local_bg(row_s, int(c0), bg_inner, bg_outer)
                c = clipped_centre_guided(row_r, row_s, c0, bg, 3 * half)
                a = top
                sg = line_w / 2.3548
                f = (f | 256) & ~64  # SATURATED (not a double peak)
            elif f & 64:
                # A double peak: one Gaussian over both (a window two px
                # wider) is their average. The grey centroid was 0.14 px off
                # on the simulator's double band, the rows' Gaussian fits
                # 0.01 px; rows flipping between the two read as a bump.
                c, a, sg, b = fit_gaussian(row_r, c0, max(fit_half, half + 2) + fit_extra, s0,
                                          sat, iters)
            else:
                c, a, sg, b = fit_gaussian(row_r, c0, fit_half + fit_extra, s0, sat, iters)
            if not np.isfinite(c):
                bg = _local_bg(row_s, int(c0), bg_inner, bg_outer)
                c = centroid(row_r, c0, fit_half, bg)
                a = row_s[int(c0)] - bg
                sg = line_w / 2.3548
            if not np.isfinite(c):
                centre[r] = np.nan
                flg[r] = 1
                lost += 1
                r += direction
                continue
            lost = 0
            if con[best] < low_con:
                f |= 8  # LOW_CONTRAST
            centre[r] = c
            peak[r] = a
            width[r] = sg
            flg[r] = f
            # A clipped plateau off the track may be a highlight: it does not
            # steer the track (one on the track is the line, clipped).
            if not (f & 256) or abs(c - prev) <= step_px:
                prev = c
            r += direction


_LOCAL = threading.local()


def _buffers(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """This thread's float32 grey image and smoothing space of ``shape``,
    reused from frame to frame: two new 6 MB arrays a camera a frame cost
    more in page faults than the detector's own search."""
    cache = getattr(_LOCAL, "buffers", None)
    if cache is None or cache[0].shape != tuple(shape):
        cache = (np.empty(shape, np.float32), np.empty(shape, np.float32))
        _LOCAL.buffers = cache
    return cache


def detect_line(image: np.ndarray, params: ClassicalParams = ClassicalParams()) -> LineDetection:
    """Detect the laser centre in every row of one camera's image.

    Parameters
    ----------
    image:
        (rows, cols) uint8 or uint16 frame, as stored (raw, not rectified).
    params:
        Detector parameters.

    Returns
    -------
    LineDetection
        Centres in px (stored-image columns), NaN where there is no line.
    """
    if image.ndim != 2:
        raise ValueError(f"expected a single-channel image, got shape {image.shape}")
    grey, smooth = _buffers(image.shape)
    np.multiply(image, np.float32(255.0 / 65535.0 if image.dtype == np.uint16 else 1.0),
                out=grey, casting="unsafe")
    rows = image.shape[0]
    centre = np.full(rows, np.nan)
    peak = np.zeros(rows)
    width = np.zeros(rows)
    flg = np.zeros(rows, np.uint16)
    info = np.full(2, np.nan)
    _track(grey, smooth, gaussian_kernel(params.smooth_sigma_px), params.window_px, params.widen_px, params.min_peak_grey,
           params.low_contrast_grey, params.double_merge_px, params.width_tolerance,
           params.diffuse_ratio,
           params.saturation_grey, params.fit_half_px, params.fit_iterations,
           params.background_px, max(1, min(params.acquire_stride, rows // 32)),
           params.seed_slope, params.track_step_px, params.reacquire_rows, params.fit_span,
           centre, peak, width, flg, info)
    return LineDetection(centre, peak, width, flg, float(info[0]), int(info[1]))
