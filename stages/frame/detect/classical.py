"""The laser line of one camera image, decided globally over all its rows.

The thesis's detector for ambient light (chapter 4) as a line extractor in
three steps, none of which commits to a row on its own:

1. Candidates (one pass over the pixels): each row is smoothed by a
   Gaussian; its local maxima that stand ``min_peak_grey`` above their
   surroundings are the row's candidates, each with its contrast, smoothed
   FWHM and whether its top is clipped (the ``max_candidates`` strongest).
2. The path (dynamic programming over all rows): every row is either on one
   of its candidates or in a gap. The cost of a path is the sum of
   - a gap cost for every row without the line, and an entry cost for
     every stretch on it (a spot of a few rows is not the line);
   - a jump cost for moving between consecutive path rows farther than the
     line moves by itself (after a gap, in proportion to its length), capped,
     so that the line is re-acquired anywhere after a long loss;
   - width and brightness mismatch between consecutive path rows (the line
     changes slowly, a highlight differs from it);
   - highlight-likeness of a candidate: much wider than the line (a clipped
     plateau wider than the background ring counts as that wide; a peak
     whose top is narrower than its half height, a line on a broad
     highlight, as wide as its top), clipped, or weak.
   The cheapest path over the whole image is found exactly (Viterbi): a
   highlight, a glint or a lost stretch changes the path only where it
   lowers the total, so one bad row cannot lead the path astray for the rows
   after it. The line's width is learnt from a first path without the width
   term, then the path is found again with it.
3. Refinement on the path's rows, where the thesis's special cases become
   checks: the centre is a least-squares Gaussian fit on the raw pixels
   (``stages.frame.detect.subpixel``) over +-``fit_span`` line widths; a
   clipped top is centred from its plateau and flanks (SATURATED), or,
   where it is the line's own (a plateau of a line width or so, on a smooth
   background such as a merged glow), by a Gaussian of the line's width on
   its unclipped flanks, trusted where it continues the line; two close
   peaks (a diffused line) are fitted as one (DOUBLE); a weak line is
   LOW_CONTRAST; a step farther than ``window_px`` is WIDENED; a peak about
   as bright beyond the diffused line's distance but inside the fit's window
   (a highlight beside the line) would pull the fit, so the centre comes
   from the line's own top and the row is HELD; so is a line on a broad
   highlight (its top narrower than its half height), whose curved flanks
   pull the fit. A row off the
   path is HELD where the line's place is covered by a bright highlight (the
   other camera repairs it on the laser plane), else a HOLE.
4. The second track (``second_track``): the cheapest path over the
   candidates the first one leaves, refined the same way
   (``LineDetection.alternative``). Where one camera's best path follows a
   line-shaped highlight, only the other camera can tell; the frame route
   chooses between the two tracks on the laser plane
   (``stages.frame.profile.choose_tracks``).

Grey levels are in 8-bit units whatever the bit depth.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from stages.jit import njit  # numba's, compiled on first call

from stages.frame.detect import flags as F
from stages.frame.detect.subpixel import (centroid, clipped_centre_guided, fit_clipped_line,
                                          fit_gaussian, fit_two_gaussians)

# Reassociation and contraction only: NaN and infinity checks stay valid.
_FAST = {"reassoc", "contract", "arcp"}
# The kernels called for every row or candidate make no array and are
# compiled without numba's reference counts (``_nrt=False``): an array
# passed to a kernel, or a view made of one, costs two atomic operations
# otherwise, which over a few thousand rows is a tenth of the detector's time.
# Arrays they are given stay alive in their callers.
_ROW = {"cache": True, "nogil": True, "fastmath": _FAST, "_nrt": False}

# Flag bits by name for the jitted code (numba freezes globals as constants).
HOLE = F.HOLE
WIDENED = F.WIDENED
LOW_CONTRAST = F.LOW_CONTRAST
HELD = F.HELD
DOUBLE = F.DOUBLE
SATURATED = F.SATURATED
#: Internal to the detector (never in its output): a clipped top centred by
#: ``fit_clipped_line``, SATURATED again unless ``_clip_chain`` finds it
#: continues the line.
_CLIP_FIT = 1 << 14
#: A Gaussian's FWHM over the half-width at which it has fallen by a
#: quarter of its height: sqrt(2 ln 2) / sqrt(2 ln 4/3).
TOP_TO_FWHM = float(np.sqrt(np.log(2.0) / np.log(4.0 / 3.0)))


@dataclass(frozen=True)
class ClassicalParams:
    """Parameters of the line extractor (px, grey levels in 8-bit units;
    path costs in units of one gap row's cost ``gap_cost``, dimensionless)."""

    smooth_sigma_px: float = 1.2
    #: A candidate stands at least this far above its surroundings (grey).
    min_peak_grey: float = 12.0
    #: Below this contrast a line is LOW_CONTRAST (grey).
    low_contrast_grey: float = 30.0
    #: Two peaks closer than this are one diffused line (px).
    double_merge_px: float = 5.0
    #: A second peak of a diffused line is at most this many line widths wide
    #: and within this factor of the first's contrast (its two halves) ...
    width_tolerance: float = 1.6
    double_balance: float = 1.5
    #: ... while a close peak off that balance but at least this share of
    #: the line's contrast is a highlight merged with it (HELD).
    merged_ratio: float = 0.3
    #: A peak this many line widths wide is two merged peaks (DOUBLE).
    diffuse_ratio: float = 1.25
    saturation_grey: float = 250.0
    #: A clipped top is the line's own, centred by a Gaussian of the line's
    #: width on its unclipped flanks (``subpixel.fit_clipped_line``) and
    #: trusted (not SATURATED), where its plateau is at most this many of
    #: the line's sigmas wide and the fit leaves at most ``clip_fit_rms_grey``
    #: of residual; a wider plateau buries the line in a highlight, a worse
    #: fit is not one line on a smooth background (0 turns it off). A
    #: narrow clipped highlight fits as well as the line: such a row is
    #: trusted only where it continues the line from a trusted row, by a
    #: chain of fitted rows each within ``clip_chain_px`` of the one before
    #: and at most ``clip_chain_rows`` rows after it (from either end of the
    #: clipped stretch): the line enters a highlight where it runs, while
    #: the path steps onto a highlight beside it by its offset.
    clip_fit_sigmas: float = 2.0
    clip_fit_rms_grey: float = 6.0
    clip_chain_px: float = 1.0
    clip_chain_rows: int = 8
    fit_half_px: int = 4
    #: The Gaussian fit's half window in the line's smoothed FWHMs (at least
    #: ``fit_half_px``): pixels beyond the line's flanks pin its background
    #: and slope, which a window of the flanks alone leaves to the noise.
    fit_span: float = 1.3
    fit_iterations: int = 8
    #: The surroundings a candidate's contrast is measured against: this far
    #: beyond ``fit_half_px`` on either side (px).
    background_px: int = 10
    #: Candidates kept per row (the strongest): a textured scene (a
    #: chessboard's squares, a room) fills a row with peaks brighter than the
    #: line, which must stay among them.
    max_candidates: int = 32
    #: A local maximum is examined only if it stands ``min_peak_grey / 2``
    #: above the smoothed row this far to one side (px): the cheap test that
    #: keeps noise out of the costly one.
    probe_px: int = 3
    #: A path step farther than this is flagged WIDENED (px).
    window_px: int = 10
    #: The cost of one row without the line.
    gap_cost: float = 0.01
    #: How far the line moves from one row to the next at no cost (px), at
    #: least ``step_free_widths`` of the line's smoothed FWHM (a wide line
    #: on a slanted surface moves more, and its top is less sharp).
    step_free_px: float = 2.0
    step_free_widths: float = 0.5
    #: A step beyond the free movement costs this per px squared (a few px
    #: more is noise on a wide or clipped top; ten is something else) ...
    jump_cost_per_px2: float = 0.02
    #: ... up to this excess (px), then growing linearly at the same slope.
    jump_knee_px: float = 8.0
    #: The most a jump can cost: after a loss of ``jump_cap / gap_cost``
    #: rows the line is re-acquired wherever it is.
    jump_cap: float = 1.0
    #: A step where the line ends at the old place just as it begins at the
    #: new one (a height step) costs this share of the jump.
    handover_factor: float = 0.1
    #: ... where the two places are lit together on at most this many of
    #: the line's smoothed FWHMs of rows: the step's edge is blurred as the
    #: line is, so both places stay lit for about a line width of rows
    #: across it. Where both stay lit longer, one of them is another track.
    handover_widths: float = 1.0
    #: After this many rows without the line, it may resume anywhere for
    #: ``reacquire_cost`` (on another surface, past a step).
    reacquire_rows: int = 30
    reacquire_cost: float = 0.2
    #: A candidate up to this factor wider than the line is a line; beyond,
    #: it costs ``width_cost`` per unit of log ratio (a broad highlight),
    #: its width read from its top where that is narrower (``_top_widths``:
    #: a line on a broad highlight; the row is then HELD).
    width_free_ratio: float = 2.0
    width_cost: float = 0.05
    #: Width and contrast change between consecutive path rows free up to
    #: these factors, then costing per unit of log ratio.
    width_step_ratio: float = 1.4
    width_step_cost: float = 1.0
    contrast_step_ratio: float = 1.6
    contrast_step_cost: float = 1.0
    #: The cost of a candidate at ``min_peak_grey`` (falling to 0 at
    #: ``low_contrast_grey``) and of a clipped one.
    weak_cost: float = 0.005
    saturated_cost: float = 0.005
    #: A clipped candidate costs ``saturated_cost`` only where an unclipped
    #: one stands within this distance (px): a saturated line with no
    #: better-shaped rival near it is the line, and a per-row cost on it
    #: would make a gap cheaper than the line over a long clipped stretch.
    saturated_near_px: float = 10.0
    #: A candidate more than this factor brighter than the line's median
    #: contrast (from a first path) costs ``bright_cost`` per unit of log
    #: ratio beyond: a highlight is mostly brighter than the line.
    bright_free_ratio: float = 2.0
    bright_cost: float = 0.02
    #: Every stretch of the path on the line begins at this cost (as many
    #: gap rows): a short spot is not worth it, and the gap goes on
    #: remembering where the line was.
    entry_cost: float = 0.05
    #: A row off the path is HELD when the smoothed row at the line's place
    #: stands ``low_contrast_grey`` above the darkest pixel this far around.
    held_reach_px: int = 40
    #: The line's width and contrast for the path come from the first path's
    #: unclipped rows, unless fewer than this share of its rows are
    #: unclipped: then from all of them (a saturated line, whose few
    #: unclipped rows are its dim ends or pieces of clutter).
    unclipped_share: float = 0.25
    #: A line on a highlight's flank makes no local maximum of the row, only
    #: a shoulder: a concave stretch of the smoothed row beyond the flank's
    #: inflection. Each candidate's flanks are followed down (as long as
    #: the row falls, by ``shoulder_rise_grey`` of noise at most) for up to
    #: ``shoulder_reach_px``, and every shoulder on them that stands
    #: ``min_peak_grey`` above the flank under it (its curvature times the
    #: square of its half-width) is a candidate as well, centred on its
    #: curvature's peak and HELD (the flank under it pulls the fit; the
    #: other camera repairs the row, but not from a DOUBLE ray: see
    #: ``stages.frame.profile``). 0 finds none (and saves the flank walks,
    #: about a sixth of the detector's time).
    shoulder_reach_px: int = 48
    shoulder_rise_grey: float = 1.0
    #: Also find the second-best track (the cheapest path that keeps off
    #: the best one), which ``stages.frame.profile`` chooses on the laser
    #: plane where the other camera says the best one is wrong.
    second_track: bool = True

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
    #: The second-best track (``ClassicalParams.second_track``), for the
    #: frame route to choose between on the laser plane; None if not made.
    alternative: "LineDetection | None" = None
    #: How far stray light may pull the centre (px): the Gaussian fit's
    #: centre against the centroid of the peak's top half (NaN off the line).
    doubt: "np.ndarray | None" = None
    #: (2, rows): where a row's peak may be two (DOUBLE, or wider than the
    #: line), the centres of its two components, lower column first (NaN
    #: elsewhere): a diffused line is their average (``centre``), a line
    #: beside a narrow highlight one of them. The frame route chooses on
    #: the laser plane (``stages.frame.profile.choose_tracks``); None if
    #: the detector gives none.
    split: "np.ndarray | None" = None


def to_grey8(image: np.ndarray) -> np.ndarray:
    """An image as float32 in 8-bit grey units (a 16-bit frame is scaled)."""
    scale = 255.0 / 65535.0 if image.dtype == np.uint16 else 1.0
    return image.astype(np.float32) * np.float32(scale)


def gaussian_kernel(sigma_px: float) -> np.ndarray:
    """The row-smoothing kernel: a sampled Gaussian of +-3 sigma (px), sum 1."""
    k = 2 * int(np.ceil(3 * sigma_px)) + 1
    return cv2.getGaussianKernel(k, sigma_px).ravel().astype(np.float64)


@njit(**_ROW)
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


@njit(**_ROW)
def _half_width(s, i, step, outer):
    """Distance (px) from the peak at i to its half height on one side,
    against that side's own minimum (a peak on a highlight's flank keeps its
    true width on the far side)."""
    return _top_half_width(s, i, step, outer, 0.5)


@njit(**_ROW)
def _top_half_width(s, i, step, outer, level):
    """As ``_half_width``, but to where the peak has fallen by ``1 - level``
    of its height on that side (``level`` 0.5: the half height)."""
    n = s.shape[0]
    lo = s[i]
    for k in range(1, outer + 1):
        j = i + step * k
        if j < 0 or j >= n:
            break
        if s[j] < lo:
            lo = s[j]
    cut = lo + level * (s[i] - lo)
    j = i
    while 0 < j < n - 1 and s[j] > cut and abs(j - i) < outer:
        j += step
    if s[j] > cut:
        return float(outer)
    prev = j - step
    return abs(j - i) - (cut - s[j]) / (s[prev] - s[j] + 1e-9)


@njit(**_ROW)
def _fwhm(s, i, outer):
    """Width of a smoothed peak: twice its narrower half-width (px)."""
    return 2.0 * min(_half_width(s, i, -1, outer), _half_width(s, i, 1, outer))


# -- 1. candidates -------------------------------------------------------------------------------
@njit(**_ROW)
def _load_span(img, r, scale, a, b, row):
    """``row[a:b]`` (clipped to the image): row r in 8-bit grey units."""
    a = max(a, 0)
    b = max(min(b, img.shape[1]), a)
    src = img[r, a:b]
    dst = row[a:b]
    for i in range(b - a):
        dst[i] = src[i] * scale


@njit(**_ROW)
def _smooth_at(row, kern, i):
    """``row`` convolved with the kernel at i, its ends repeated (float64)."""
    n = row.shape[0]
    hk = len(kern) // 2
    acc = 0.0
    for k in range(len(kern)):
        j = min(max(i + k - hk, 0), n - 1)
        acc += kern[k] * row[j]
    return acc


@njit(**_ROW)
def _smooth_span(row, kern, a, b, s, acc):
    """``s[a:b]``: ``row`` convolved with the kernel, its ends repeated
    (summed in float64 in ``acc``, a scratch row). Away from the row's ends
    by shifted views (see ``_smooth_row``), in the same order of terms."""
    n = row.shape[0]
    hk = len(kern) // 2
    lo = min(max(a, hk), b)
    hi = max(min(b, n - hk), lo)
    for i in range(a, lo):
        s[i] = _smooth_at(row, kern, i)
    for i in range(hi, b):
        s[i] = _smooth_at(row, kern, i)
    m = hi - lo
    if m <= 0:
        return
    sums = acc[:m]
    for i in range(m):
        sums[i] = 0.0
    for k in range(len(kern)):
        w = np.float64(kern[k])
        shifted = row[lo - hk + k:lo - hk + k + m]
        for i in range(m):
            sums[i] += w * shifted[i]
    out = s[lo:hi]
    for i in range(m):
        out[i] = sums[i]


@njit(**_ROW)
def _smooth_row(img, r, scale, kern, pad, inner, s):
    """Row r in 8-bit grey units, smoothed by the kernel into ``s`` (its end
    pixels repeated): one branch-free pass the compiler vectorises. The
    kernel is a tuple, whose length numba compiles in: the sum over its
    taps is unrolled and kept in registers (the same terms in the same
    order as a pass per tap). The copy in reads a shifted view indexed from
    0: an index ``i + k`` or ``i - k`` of a runtime ``k`` makes numba check
    it for wraparound, which keeps a loop scalar (six times slower)."""
    cols = img.shape[1]
    nk = len(kern)
    hk = nk // 2
    for i in range(cols):
        inner[i] = img[r, i] * scale
    for i in range(hk):
        pad[i] = pad[hk]
        pad[hk + cols + i] = pad[hk + cols - 1]
    for i in range(cols):
        acc = np.float32(0.0)
        for k in range(nk):
            acc += kern[k] * pad[i + k]
        s[i] = acc


@njit(**_ROW)
def _d2(s, i):
    """The smoothed row's concavity at i: ``2 s[i] - s[i-1] - s[i+1]``."""
    return 2.0 * np.float64(s[i]) - s[i - 1] - s[i + 1]


@njit(**_ROW)
def _flank_shoulders(s, row, p, step, reach, rise, min_peak, sat, off, count, kmax, pos, con,
                     wid, clip, sh):
    """Appends the shoulders on one flank of the candidate at p (``step``
    -1: its left flank) to the candidates of the row (``pos[off + count:]``
    and the same of the others, up to ``kmax`` in all); returns the count.

    The flank runs from p as long as the smoothed row falls (rising by
    ``rise`` grey at most, the noise), up to ``reach`` px. Past the flank's
    first inflection (the candidate's own top ends there), a concave stretch
    (``_d2`` > 0) is a peak riding on the flank: a Gaussian of amplitude A
    and sigma w there is concave over 2 w with a curvature of A / w^2 at its
    centre, whatever linear slope it sits on. A shoulder clipped near its
    top is left to the plateau's candidate."""
    n = s.shape[0]
    passed = False
    j = p
    lo = s[p]
    while count < kmax:
        k = j + step
        if k < 1 or k >= n - 1 or abs(k - p) > reach or s[k] > lo + rise:
            break
        lo = min(lo, s[k])
        j = k
        d = _d2(s, j)
        if d <= 0.0:
            # (A clipped plateau is flat, neither: its edge is its own top.)
            passed = passed or d < -1e-3
            continue
        if not passed:
            continue
        # A concave stretch: its extent and its most concave pixel.
        best = j
        dbest = d
        a = j
        while True:
            k = j + step
            if k < 1 or k >= n - 1 or abs(k - p) > reach or s[k] > lo + rise:
                break
            dk = _d2(s, k)
            if dk <= 0.0:
                break
            lo = min(lo, s[k])
            j = k
            if dk > dbest:
                best, dbest = j, dk
        # The stretch's ends at the zero crossings (linear between pixels).
        d_in = _d2(s, a - step)
        d_out = _d2(s, j + step) if 1 <= j + step < n - 1 else 0.0
        extent = abs(j - a) + _d2(s, a) / (_d2(s, a) - d_in + 1e-9) \
            + _d2(s, j) / (_d2(s, j) - d_out + 1e-9)
        w = 0.5 * extent
        amp = dbest * w * w
        if amp >= min_peak and max(row[best - 1], max(row[best], row[best + 1])) < sat:
            q = off + count
            pos[q] = best
            con[q] = amp
            wid[q] = 2.3548 * w
            clip[q] = False
            sh[q] = True
            count += 1
        passed = False
    return count


@njit(**_ROW)
def _row_candidates(s, row, views, pre, min_peak, bg_inner, bg_outer, sat, sat32, mark, words,
                    off, kmax, pos, con, wid, clip, reach, rise, sh):
    """The smoothed row's local maxima standing ``min_peak`` above their
    surroundings, strongest first, into ``pos[off:off + kmax]`` (and the
    same of ``con``, ``wid``, ``clip``), then the shoulders on their flanks
    (``_flank_shoulders``, ``sh`` True). Returns how many.

    A branch-free pass marks (``mark``, one byte a pixel, nil beyond the
    row's ``probe`` px at either end) each local maximum that stands
    ``pre`` or more above the row ``probe`` px to its lower side; only the
    marked pixels are read one by one (noise rarely passes), found eight at
    a time by the bytes' 64-bit words (``words``, the same memory). A
    clipped maximum is always marked: the top of a saturated line is a
    plateau wider than ``2 * probe``, on which the probe stays. ``views``
    are ``_scan_views``; ``sat32`` is ``_float32_at_least(sat)``.
    """
    here, before, after, far_before, far_after, raw, out = views
    for i in range(here.shape[0]):
        si = here[i]
        a = far_before[i]
        b = far_after[i]
        m = si - (a if a < b else b)
        peak = (si >= before[i]) & (si > after[i])
        out[i] = np.uint8(peak & ((m >= pre) | (raw[i] >= sat32)))
    count = 0
    for w in range(words.shape[0]):
        if words[w] == 0:
            continue
        for i in range(8 * w, 8 * w + 8):
            if mark[i] == 0:
                continue
            c = s[i] - _local_bg(s, i, bg_inner, bg_outer)
            if c < min_peak:
                continue
            if count == kmax and c <= con[off + kmax - 1]:
                continue
            # Insert by contrast (the weakest drops out of a full list).
            j = off + min(count, kmax - 1)
            while j > off and con[j - 1] < c:
                pos[j] = pos[j - 1]
                con[j] = con[j - 1]
                wid[j] = wid[j - 1]
                clip[j] = clip[j - 1]
                sh[j] = False
                j -= 1
            pos[j] = i
            con[j] = c
            wid[j] = _fwhm(s, i, bg_outer)
            clip[j] = max(row[i - 1], row[i], row[i + 1]) >= sat
            sh[j] = False
            if count < kmax:
                count += 1
    if reach > 0:
        peaks = count
        for b in range(peaks):
            for step in (-1, 1):
                count = _flank_shoulders(s, row, pos[off + b], step, reach, rise, min_peak, sat,
                                         off, count, kmax, pos, con, wid, clip, sh)
    return count


@njit(cache=True, nogil=True, fastmath=_FAST)
def _scan_views(s, row, mark, probe):
    """The shifted views of the smoothed row ``s``, the row and the marks
    that ``_row_candidates`` reads, indexed from 0 (see ``_smooth_row``):
    ``here[i]`` is ``s[probe + i]``. Made once per image, since the buffers
    are: a view made per row costs two atomic reference counts."""
    m2 = s.shape[0] - 2 * probe
    return (s[probe:probe + m2], s[probe - 1:probe - 1 + m2], s[probe + 1:probe + 1 + m2],
            s[0:m2], s[2 * probe:2 * probe + m2], row[probe:probe + m2],
            mark[probe:probe + m2])


@njit(cache=True, nogil=True, fastmath=_FAST)
def _float32_at_least(x):
    """The least float32 at or above ``x``: a float32 pixel reaches one as
    it reaches the other, so a pass compares in float32."""
    y = np.float32(x)
    if np.float64(y) < x:
        y = np.nextafter(y, np.float32(np.inf))
    return y


@njit(cache=True, nogil=True, fastmath=_FAST)
def _candidates(img, scale, kern, min_peak, probe, bg_inner, bg_outer, sat, kmax, reach=0,
                rise=1.0):
    """Step 1 over the whole image: every row's candidates (see above), at
    most ``kmax`` a row, as (rows, k) arrays (pos, con, wid, clip) and each
    row's count, k the most any row has.

    A row of a textured scene (a chessboard, a room) can hold many more
    peaks than the line and its highlights, so ``kmax`` is generous; most
    rows hold one or two. The rows are therefore written one after the
    other into flat buffers (only the candidates found touch memory), then
    laid out as wide as the busiest row: the path's arrays are no wider."""
    rows, cols = img.shape
    hk = len(kern) // 2
    pad = np.zeros(cols + 2 * hk, np.float32)
    inner = pad[hk:hk + cols]
    s = np.zeros(cols, np.float32)
    mark = np.zeros((cols + 7) // 8 * 8, np.uint8)
    words = mark.view(np.uint64)
    views = _scan_views(s, inner, mark, probe)
    sat32 = _float32_at_least(sat)
    pre = np.float32(0.5 * min_peak)
    fpos = np.empty(rows * kmax, np.int64)
    fcon = np.empty(rows * kmax, np.float32)
    fwid = np.empty(rows * kmax, np.float32)
    fclip = np.empty(rows * kmax, np.bool_)
    fsh = np.empty(rows * kmax, np.bool_)
    start = np.empty(rows, np.int64)
    count = np.zeros(rows, np.int64)
    off = 0
    for r in range(rows):
        _smooth_row(img, r, scale, kern, pad, inner, s)
        start[r] = off
        count[r] = _row_candidates(s, inner, views, pre, min_peak, bg_inner, bg_outer, sat,
                                   sat32, mark, words, off, kmax, fpos, fcon, fwid, fclip,
                                   reach, rise, fsh)
        off += count[r]
    k = max(count.max(), 1) if rows else 1
    pos = np.zeros((rows, k), np.int64)
    con = np.zeros((rows, k), np.float32)
    wid = np.zeros((rows, k), np.float32)
    clip = np.zeros((rows, k), np.bool_)
    sh = np.zeros((rows, k), np.bool_)
    for r in range(rows):
        o = start[r]
        for j in range(count[r]):
            pos[r, j] = fpos[o + j]
            con[r, j] = fcon[o + j]
            wid[r, j] = fwid[o + j]
            clip[r, j] = fclip[o + j]
            sh[r, j] = fsh[o + j]
    return pos, con, wid, clip, count, sh


# -- 2. the path -------------------------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def _excess(x, free):
    """How far |x| exceeds ``free`` (0 within it)."""
    return max(abs(x) - free, 0.0)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _jump(d, free, a, knee, cap):
    """The cost of a step of d px when ``free`` px are free: a px^-2 on the
    excess up to ``knee`` px, linear beyond at the same slope, at most ``cap``."""
    e = max(abs(d) - free, 0.0)
    if e <= knee:
        return min(a * e * e, cap)
    return min(a * knee * (2.0 * e - knee), cap)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _runs(pos, count, free, before, after):
    """How many rows each candidate's track has run (``before[r, k]``,
    counting row r) and will run (``after[r, k]``): a track goes on from
    row to row through any candidate within ``free`` px."""
    rows = pos.shape[0]
    for r in range(rows):
        for k in range(count[r]):
            n = 1
            if r > 0:
                for q in range(count[r - 1]):
                    if abs(pos[r - 1, q] - pos[r, k]) <= free:
                        n = max(n, before[r - 1, q] + 1)
            before[r, k] = n
    for r in range(rows - 1, -1, -1):
        for k in range(count[r]):
            n = 1
            if r < rows - 1:
                for q in range(count[r + 1]):
                    if abs(pos[r + 1, q] - pos[r, k]) <= free:
                        n = max(n, after[r + 1, q] + 1)
            after[r, k] = n


@njit(cache=True, nogil=True, fastmath=_FAST)
def _unclipped_near(pos, clip, count, r, k, near):
    """Whether row r has an unclipped candidate within ``near`` px of
    candidate k."""
    for q in range(count[r]):
        if not clip[r, q] and abs(pos[r, q] - pos[r, k]) <= near:
            return True
    return False


@njit(cache=True, nogil=True, fastmath=_FAST)
def _path(pos, lcon, lwid, clip, count, cols, log_line_w, log_line_c, use_width, c, choice):
    """Step 2: the cheapest path over all rows (Viterbi). ``choice[r]`` is
    the candidate of row r on it, -1 where the path is in a gap.

    ``c`` holds the costs: gap, step_free, (unused), jump_per_px2, jump_cap,
    log width_free, width_cost, log width_step, width_step_cost,
    log contrast_step, contrast_step_cost, weak_cost, saturated_cost,
    log min_peak, log low_contrast, log bright_free, bright_cost, entry, jump_knee,
    step_free_widths, handover_factor, reacquire_rows, reacquire_cost,
    saturated_near_px, handover_widths.

    A row is on one of its candidates or in a gap. A step from the row
    before costs its jump; a step farther than the line's width is onto
    another peak, whose width and contrast must match as well (within a peak
    they only vary with the noise). A stretch after a gap costs the entry,
    the gap rows and the jump from where the line was before the gap: every
    candidate that ends a stretch is remembered, and since a gap costs the
    same per row wherever it began, the cheapest way back onto column p is
    kept in one array over the columns (``reach[p]``: the best remembered
    place's cost plus the jump from it, gap rows counted from row 0), the
    cheapest way back anywhere (the jump's cap) in one number, and the
    path that never met the line in another. The path is therefore the
    cheapest exactly (but for the width and contrast match after a gap, which
    is taken against the one place that is cheapest to come back from).
    """
    (gap, free, _, a2, cap, w_free, w_cost, w_step, w_step_cost, c_step,
     c_step_cost, weak, sat_cost, log_min, log_low, b_free, b_cost, entry, knee) = (
        c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11], c[12], c[13],
        c[14], c[15], c[16], c[17], c[18])
    other = np.exp(log_line_w) if use_width else 4.0
    free = max(free, c[19] * other)
    handover = c[20]
    overlap = max(int(np.ceil(c[24] * other)), 1)
    # How far from a remembered place the jump stays below its cap (px).
    if a2 * knee * knee >= cap:
        e_cap = np.sqrt(cap / a2)
    else:
        e_cap = 0.5 * (cap / (a2 * knee) + knee)
    span = int(np.ceil(free + e_cap)) + 1
    # The jump from a remembered place to each column within ``span`` of it.
    jump_by = np.empty(2 * span + 1)
    for d in range(-span, span + 1):
        jump_by[d + span] = _jump(d, free, a2, knee, cap)
    rows, kmax = pos.shape
    inf = 1e30
    # Only a row's first ``count`` entries are read, each after it is
    # written: no fill needed.
    cost = np.empty((rows, kmax))
    # Where a row's candidate came from: the row and candidate before it
    # (row -1: the path never met the line before).
    from_row = np.empty((rows, kmax), np.int64)
    from_k = np.empty((rows, kmax), np.int64)
    reach = np.full(cols, inf)
    # ... and whence: the remembered candidate (q, j) as q * kmax + j, -1
    # where none (one array written, not one per field of it).
    reach_from = np.full(cols, -1, np.int64)
    best_mem = inf                   # the cheapest remembered place ...
    best_row = -1                    # ... and where it is
    best_k = -1
    old_mem = inf                    # the same for places lost long ago
    old_row = -1
    old_k = -1
    long_rows = int(c[21])
    long_cost = c[22]
    sat_near = c[23]
    unary = np.zeros(kmax)
    before = np.empty((rows, kmax), np.int64)
    after = np.empty((rows, kmax), np.int64)
    _runs(pos, count, free, before, after)
    for r in range(rows):
        n = count[r]
        # Remember the places where stretches of row r-2 end: a path may
        # leave them into a gap of at least one row (row r-1) and come back
        # here. Costs are kept net of the gap rows up to their own row.
        q = r - 2
        if q >= 0:
            for j in range(count[q]):
                base = cost[q, j] - gap * q
                if base < best_mem:
                    best_mem, best_row, best_k = base, q, j
                p0 = pos[q, j]
                lo = max(p0 - span, 0)
                hi = min(p0 + span + 1, cols)
                # Views indexed from 0 (see ``_smooth_row``).
                jumps = jump_by[lo - (p0 - span):hi - (p0 - span)]
                near = reach[lo:hi]
                whence = reach_from[lo:hi]
                here = q * kmax + j
                # Without branches (the compiler vectorises it): where the
                # place is cheaper, it replaces the one kept.
                for t in range(hi - lo):
                    v = base + jumps[t]
                    better = v < near[t]
                    near[t] = v if better else near[t]
                    whence[t] = here if better else whence[t]
        q = r - 1 - long_rows
        if q >= 0:
            for j in range(count[q]):
                base = cost[q, j] - gap * q
                if base < old_mem:
                    old_mem, old_row, old_k = base, q, j
        # What each candidate costs by itself: highlight-likeness.
        for k in range(n):
            u = 0.0
            if use_width:
                # Only wider: on a highlight's flank the line's narrower
                # half is measured against the dip and reads narrow.
                u += w_cost * max(lwid[r, k] - log_line_w - w_free, 0.0)
                u += b_cost * max(lcon[r, k] - log_line_c - b_free, 0.0)
            if lcon[r, k] < log_low:
                u += weak * (log_low - lcon[r, k]) / (log_low - log_min)
            if clip[r, k] and _unclipped_near(pos, clip, count, r, k, sat_near):
                # A clipped peak is a highlight only against a line-shaped
                # rival nearby; alone it is the line (a saturated one).
                u += sat_cost
            unary[k] = u
        gaps = gap * (r - 1)          # gap rows up to row r-1, from row 0
        for k in range(n):
            # Out of a gap: never on the line before (all r rows gaps) ...
            best = gap * r + entry
            brow = -1
            bk = -1
            # ... lost anywhere (the jump's cap) ...
            if best_row >= 0 and best_mem + cap + gaps + entry < best:
                best = best_mem + cap + gaps + entry
                brow, bk = best_row, best_k
            # ... lost long ago (the line may resume anywhere) ...
            if old_row >= 0 and old_mem + long_cost + gaps + entry < best:
                best = old_mem + long_cost + gaps + entry
                brow, bk = old_row, old_k
            # ... or back from a place nearby.
            p = pos[r, k]
            if reach_from[p] >= 0:
                qr, kr = reach_from[p] // kmax, reach_from[p] % kmax
                t = reach[p] + gaps + entry \
                    + w_step_cost * _excess(lwid[r, k] - lwid[qr, kr], w_step) \
                    + c_step_cost * _excess(lcon[r, k] - lcon[qr, kr], c_step)
                if t < best:
                    best = t
                    brow, bk = qr, kr
            # From a candidate of the row before.
            if r > 0:
                for j in range(count[r - 1]):
                    d = pos[r, k] - pos[r - 1, j]
                    step = _jump(d, free, a2, knee, cap)
                    if step > 0 and after[r - 1, j] <= overlap and before[r, k] <= overlap:
                        # The line ends at the old place just as it begins
                        # at the new one, the two lit together on at most
                        # ``overlap`` rows (the line's width across a
                        # height step seen at a slant): a step, not a switch
                        # to another track (where both stay lit).
                        step *= handover
                    t = cost[r - 1, j] + step
                    if abs(d) > other:
                        t += w_step_cost * _excess(lwid[r, k] - lwid[r - 1, j], w_step) \
                            + c_step_cost * _excess(lcon[r, k] - lcon[r - 1, j], c_step)
                    if t < best:
                        best = t
                        brow, bk = r - 1, j
            cost[r, k] = best + unary[k]
            from_row[r, k] = brow
            from_k[r, k] = bk
    # The cheapest end: on a candidate of the last row, or in a gap after
    # the last stretch (or never on the line at all).
    last = rows - 1
    best = gap * rows
    end_row, end_k = -1, -1
    for q in range(max(rows - 2, 0), rows):
        for j in range(count[q]):
            t = cost[q, j] + gap * (last - q)
            if t < best:
                best, end_row, end_k = t, q, j
    if best_row >= 0 and best_mem + gap * last < best:
        best, end_row, end_k = best_mem + gap * last, best_row, best_k
    for r in range(rows):
        choice[r] = -1
    r, k = end_row, end_k
    while r >= 0:
        choice[r] = k
        r, k = from_row[r, k], from_k[r, k]
    return best


# -- 3. refinement -----------------------------------------------------------------------------
@njit(cache=True, nogil=True, fastmath=_FAST)
def _expected_columns(choice, pos):
    """Where the line is expected on every row: the path's column, and off
    the path the column of the path rows around it (linear between them)."""
    rows = choice.shape[0]
    out = np.full(rows, -1.0)
    last = -1
    for r in range(rows):
        if choice[r] >= 0:
            out[r] = pos[r, choice[r]]
            if last >= 0 and r - last > 1:
                a = out[last]
                for q in range(last + 1, r):
                    out[q] = a + (out[r] - a) * (q - last) / (r - last)
            elif last < 0:
                for q in range(r):
                    out[q] = out[r]
            last = r
    if last >= 0:
        for q in range(last + 1, rows):
            out[q] = out[last]
    return out


@njit(**_ROW)
def _held(s, col, a, b, low_con):
    """Whether the smoothed row at ``col`` stands ``low_con`` above the
    darkest pixel of the smoothed span [a, b) around it: the line's place is
    covered by a bright highlight (the line may be under it), not dark (a
    hole)."""
    lo = 1e30
    for j in range(a, b):
        lo = min(lo, s[j])
    return s[col] - lo >= low_con


@njit(**_ROW)
def _may_hold(row, col, a, b, hk, low_con):
    """Whether ``_held`` can be true at ``col`` of the span [a, b), from the
    raw pixels alone (row in 8-bit grey units, loaded over [a - hk, b + hk)).
    A smoothed pixel is a weighted mean of the raw ones within ``hk`` of
    it, the weights positive and summing to 1: the smoothed row at ``col``
    stands no more above the smoothed span's darkest pixel than the
    brightest raw pixel near ``col`` above the darkest one under the span
    (the margin covers the rounding of the weights and of the sums). A dark
    gap (a hole) is thus told without smoothing its span."""
    n = row.shape[0]
    lo = row[max(a - hk, 0)]
    for j in range(max(a - hk, 0), min(b + hk, n)):
        lo = min(lo, row[j])
    hi = row[max(col - hk, 0)]
    for j in range(max(col - hk, 0), min(col + hk + 1, n)):
        hi = max(hi, row[j])
    return (hi - lo) * 1.0001 + 0.01 >= low_con


@njit(**_ROW)
def _centre(row, s, r, pos, con, wid, sh, count, k, line_w, half, fit_extra, bg_inner,
            bg_outer, merge, tol, diffuse, sat, iters, balance, faint, kern, a_s, b_s, acc):
    """The subpixel centre of candidate k of a row (the thesis's cases 2
    and 6 on it): (centre, amplitude, sigma, flags); centre NaN if none.
    Only a clipped top and a failed fit read the smoothed row, which is
    then made over [a_s, b_s) (``_smooth_span``): most rows need none."""
    cols = row.shape[0]
    if sh[k]:
        # A shoulder on a flank (``_flank_shoulders``): its centre is the
        # peak of its concavity (a parabola through the three pixels around
        # it), which a linear slope under it does not move. The flank's own
        # curvature does, by tenths of a px: HELD.
        _smooth_span(row, kern, a_s, b_s, s, acc)
        p0 = int(pos[k])
        dm = _d2(s, p0 - 1)
        d0 = _d2(s, p0)
        dp = _d2(s, p0 + 1)
        den = dm - 2.0 * d0 + dp
        c = p0 + (0.5 * (dm - dp) / den if den < 0.0 else 0.0)
        return c, con[k], max(wid[k] / 2.3548, 0.5), HELD
    f = 0
    c0 = float(pos[k])
    fit_half = half
    if wid[k] > diffuse * line_w:
        # Case 6 with the two peaks merged by smoothing: a flat top.
        f |= DOUBLE
        fit_half = half + 1
    # Case 6: a second narrow peak close by. As bright (a diffused line's
    # two halves) -> fit both as one line; much brighter or dimmer but not
    # faint -> a highlight merged with the line, which pulls the centre:
    # HELD (the other camera repairs the row).
    for q in range(count):
        if q != k and not sh[q] and abs(pos[q] - pos[k]) <= merge \
                and wid[q] <= tol * line_w * 1.5:
            ratio = con[q] / con[k]
            if 1.0 / balance <= ratio <= balance:
                c0 = 0.5 * (pos[q] + pos[k])
                fit_half = half + int(abs(pos[q] - pos[k]) // 2 + 1)
                f |= DOUBLE
                break
            if ratio >= faint:
                f |= HELD
    # A peak beyond the merge distance (not a diffused line's other half)
    # but inside the fit's window, about as bright as this one or brighter
    # (within ``balance``: a highlight or a glint beside the line, clipped
    # or not): the fit reaches over its flank and is pulled toward it
    # (tenths of a px), or fails and a centroid over the window lands
    # between the two. The centre is then taken from this peak's top alone,
    # above the valley between the two, and the row is HELD (the other
    # camera repairs it). A fainter one (a ghost) pulls the fit by a few
    # hundredths of a px, as the thesis's fit has it.
    near = -1
    # The window the fit below reaches over (wider for a flat top).
    reach = (max(fit_half, half + 2) if f & DOUBLE else fit_half) + fit_extra
    for q in range(count):
        dq = abs(pos[q] - pos[k])
        if q != k and not sh[q] and merge < dq <= reach and con[q] * balance >= con[k]:
            if near < 0 or dq < abs(pos[near] - pos[k]):
                near = q
    s0 = max(line_w / 2.3548, 0.5)
    top = 0.0
    for i in range(max(int(c0) - 1, 0), min(int(c0) + 2, cols)):
        top = max(top, row[i])
    if near >= 0 and top < sat:
        _smooth_span(row, kern, a_s, b_s, s, acc)
        p0 = int(pos[k])
        step = 1 if pos[near] > p0 else -1
        valley = s[p0]
        for j in range(p0, int(pos[near]) + step, step):
            valley = min(valley, s[j])
        bg = _local_bg(s, p0, bg_inner, bg_outer)
        c = centroid(row, c0, max(int(np.ceil(0.5 * line_w)), 1), max(valley, bg))
        return c, s[p0] - bg, line_w / 2.3548, f | HELD
    if top >= sat:
        # A clipped top: centred from its plateau and flanks.
        _smooth_span(row, kern, a_s, b_s, s, acc)
        bg = _local_bg(s, int(c0), bg_inner, bg_outer)
        c = clipped_centre_guided(row, s, c0, bg, 3 * half)
        a = top
        sg = line_w / 2.3548
        f = (f | SATURATED) & ~DOUBLE
    elif f & DOUBLE:
        # One Gaussian over both peaks (a window two px wider) is their
        # average; rows flipping between the two would read as a bump.
        c, a, sg, b = fit_gaussian(row, c0, max(fit_half, half + 2) + fit_extra, s0, sat, iters)
    else:
        c, a, sg, b = fit_gaussian(row, c0, fit_half + fit_extra, s0, sat, iters)
    if not np.isfinite(c):
        if top < sat:
            _smooth_span(row, kern, a_s, b_s, s, acc)
        bg = _local_bg(s, int(c0), bg_inner, bg_outer)
        c = centroid(row, c0, fit_half, bg)
        a = s[int(c0)] - bg
        sg = line_w / 2.3548
    return c, a, sg, f


@njit(**_ROW)
def _doubt(row, c, amp, line_w):
    """How far the fitted centre ``c`` lies from the centroid of the peak's
    top half (px). On a clean line both are its centre; stray light under
    the line (a highlight's flank, a merged peak) pulls the two apart."""
    cols = row.shape[0]
    ic = min(max(int(np.rint(c)), 1), cols - 2)
    top = max(row[ic - 1], max(row[ic], row[ic + 1]))
    level = top - 0.5 * amp
    hw = max(int(np.ceil(0.5 * line_w)), 1)
    t = centroid(row, c, hw, level)
    return abs(c - t) if np.isfinite(t) else np.inf


@njit(cache=True, nogil=True, fastmath=_FAST)
def _refine(img, scale, kern, choice, pos, con, wid, count, sh, line_w, half, fit_extra,
            bg_inner, bg_outer, merge, tol, diffuse, sat, iters, low_con, window, reach,
            balance, faint, centre, peak, width, flg, doubt, off_path=True):
    """Step 3: centres and flags of every row from the path (without
    ``off_path``, rows off it are HOLE without the HELD test)."""
    cols = img.shape[1]
    _refine_rows(img, scale, kern, choice, pos, con, wid, count, sh, line_w, half, fit_extra,
                 bg_inner, bg_outer, merge, tol, diffuse, sat, iters, low_con, window, reach,
                 balance, faint, centre, peak, width, flg, doubt, off_path,
                 _expected_columns(choice, pos), np.zeros(cols, np.float32),
                 np.zeros(cols, np.float32), np.zeros(cols))


@njit(**_ROW)
def _refine_rows(img, scale, kern, choice, pos, con, wid, count, sh, line_w, half, fit_extra,
                 bg_inner, bg_outer, merge, tol, diffuse, sat, iters, low_con, window, reach,
                 balance, faint, centre, peak, width, flg, doubt, off_path, expect, row, s,
                 acc):
    """``_refine``'s loop over the rows, in the buffers it is given (row,
    smoothed row, sums) and with the path's expected columns. Compiled
    without numba's reference counts (``_nrt=False``: it makes no array),
    as the kernels it calls for each row are: each array passed or viewed
    would otherwise cost two atomic operations a row."""
    rows, cols = img.shape
    hk = len(kern) // 2
    prev = -1.0
    for r in range(rows):
        k = choice[r]
        if k < 0 and not off_path:
            centre[r] = np.nan
            flg[r] = HOLE
            continue
        # Only the columns the checks read are loaded (and smoothed where read).
        col = int(expect[r]) if expect[r] >= 0 else cols // 2
        span = (reach if k < 0 else 3 * half + bg_outer + fit_extra) + 2
        a = max(col - span, 0)
        b = min(col + span + 1, cols)
        _load_span(img, r, scale, a - hk, b + hk, row)
        if k < 0:
            centre[r] = np.nan
            flg[r] = HOLE
            if expect[r] >= 0 and _may_hold(row, col, a, b, hk, low_con):
                _smooth_span(row, kern, a, b, s, acc)
                if _held(s, col, a, b, low_con):
                    flg[r] = HELD
            continue
        c, amp, sg, f = _centre(row, s, r, pos[r], con[r], wid[r], sh[r], count[r], k, line_w,
                                half,
                                fit_extra, bg_inner, bg_outer, merge, tol, diffuse, sat, iters,
                                balance, faint, kern, a, b, acc)
        if not np.isfinite(c):
            centre[r] = np.nan
            flg[r] = HOLE
            continue
        if con[r, k] < low_con:
            f |= LOW_CONTRAST
        if prev >= 0 and abs(pos[r, k] - prev) > window:
            f |= WIDENED
        prev = pos[r, k]
        centre[r] = c
        peak[r] = amp
        width[r] = sg
        flg[r] = f
        doubt[r] = _doubt(row, c, amp, line_w)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _plateau_widths(wid, clip, count, wide):
    """A clipped candidate whose smoothed FWHM reads (nearly) nil is a
    plateau at least as wide as the background ring on one side (its half
    height is never passed there, ``_half_width``): it is given ``wide``
    (px, the ring's full span), so that the path weighs it as the broad
    highlight it is and not as the narrowest peak of all."""
    for r in range(wid.shape[0]):
        for k in range(count[r]):
            if clip[r, k] and wid[r, k] < 0.5:
                wid[r, k] = wide


@njit(cache=True, nogil=True, fastmath=_FAST)
def _top_widths(img, scale, kern, pos, wid, clip, sh, count, wide, outer):
    """The candidates' widths as the path's width term reads them: a
    candidate wider than ``wide`` (px) that is not clipped nor a shoulder is
    measured again by its top, the span over which it falls by a quarter of
    its height, as the FWHM of a Gaussian of that top (``TOP_TO_FWHM``), if
    that is narrower. A line on a broad highlight is a narrow peak on a
    wide pedestal: its half height, against the pedestal's flanks, takes in
    the pedestal and reads it as wide as a broad highlight, which its top
    is not; a broad highlight's top is as broad as the rest of it."""
    rows, cols = img.shape
    out = wid.copy()
    hk = len(kern) // 2
    row = np.zeros(cols, np.float32)
    s = np.zeros(cols, np.float32)
    acc = np.zeros(cols)
    for r in range(rows):
        for k in range(count[r]):
            if wid[r, k] <= wide or clip[r, k] or sh[r, k]:
                continue
            p = pos[r, k]
            a = max(p - outer, 0)
            b = min(p + outer + 1, cols)
            _load_span(img, r, scale, a - hk, b + hk, row)
            _smooth_span(row, kern, a, b, s, acc)
            top = 2.0 * TOP_TO_FWHM * min(_top_half_width(s, p, -1, outer, 0.75),
                                          _top_half_width(s, p, 1, outer, 0.75))
            if top < out[r, k]:
                out[r, k] = top
    return out


@njit(cache=True, nogil=True, fastmath=_FAST)
def _log_of(x, count, floor):
    """``log(max(x, floor))`` of each row's candidates (0 beyond ``count``):
    the path reads no others, and most rows have one of ``max_candidates``."""
    out = np.zeros(x.shape)
    for r in range(x.shape[0]):
        for k in range(count[r]):
            out[r, k] = np.log(max(np.float64(x[r, k]), floor))
    return out


@njit(cache=True, nogil=True, fastmath=_FAST)
def _unflagged_widths(centre, width, flg):
    """The fitted sigmas of the rows with a centre and no flag, in row
    order: ``(ws, n)``, the first ``n`` of ``ws`` filled. (``_clip_fits``
    takes their upper middle, ``_splits`` their median: the two differ on
    even counts, and unifying them would change detections.)"""
    rows = centre.shape[0]
    ws = np.empty(rows)
    n = 0
    for r in range(rows):
        if flg[r] == 0 and np.isfinite(centre[r]):
            ws[n] = width[r]
            n += 1
    return ws, n


@njit(cache=True, nogil=True, fastmath=_FAST)
def _middle(x, n):
    """``np.sort(x[:n])[n // 2]`` (x finite) by selection, not a sort: the
    same element, in a tenth of the time."""
    return np.partition(x[:n], n // 2)[n // 2]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _extract(img, scale, kern, min_peak, probe, half, bgw, sat, kmax, costs, merge, tol, diffuse,
             iters, low_con, window, reach, span_ratio, balance, faint, clip_fit, unclipped_share,
             centre, peak, width, flg, info, second, alt_centre, alt_peak, alt_width, alt_flg,
             doubt, alt_doubt, sh_reach, sh_rise, split):
    """The three steps on one image; ``info`` gets the line's smoothed FWHM
    (px) and the path's first row. With ``second``, the ``alt_`` arrays get
    the second track (``_off_track``). ``split`` (2, rows) gets the two
    components of rows that may be two peaks (``_splits``)."""
    rows, cols = img.shape
    pos, con, wid, clip, count, sh = _candidates(img, scale, kern, min_peak, probe, half,
                                                 half + bgw, sat, kmax, sh_reach, sh_rise)
    _plateau_widths(wid, clip, count, 2.0 * (half + bgw))
    lcon = _log_of(con, count, 1e-3)
    lwid = _log_of(wid, count, 0.3)
    choice = np.full(rows, -1, np.int64)
    # A first path without the width term gives the line's width ...
    _path(pos, lcon, lwid, clip, count, cols, 0.0, 0.0, False, costs, choice)
    ws = np.empty(rows, np.float32)
    cs = np.empty(rows, np.float32)
    n = 0
    on = 0
    for r in range(rows):
        if choice[r] >= 0:
            on += 1
            if not clip[r, choice[r]] and not sh[r, choice[r]]:
                ws[n] = wid[r, choice[r]]
                cs[n] = con[r, choice[r]]
                n += 1
    # The fit window follows the width of the line where it is not clipped
    # (a clipped top's half height is wider than the line's) ...
    fit_w = _middle(ws, n) if n >= 3 else 0.0
    if n < 3 or n < unclipped_share * on:
        # ... but where the path is clipped on nearly all its rows, a
        # saturated line is the line, and its own width and contrast are the
        # line's for the path. The few rows where it is not clipped are its
        # dim ends or whatever the path crossed: a narrow, dim reference from
        # them would make the width and brightness terms push the path off
        # the line into a gap. (Where a good share of the path is unclipped,
        # that is the line, and a clipped highlight over the rest must stay
        # a highlight.)
        n = 0
        for r in range(rows):
            if choice[r] >= 0:
                ws[n] = wid[r, choice[r]]
                cs[n] = con[r, choice[r]]
                n += 1
        if n < 3:
            for r in range(rows):
                centre[r] = np.nan
                flg[r] = HOLE
            return
    line_w = _middle(ws, n)
    line_c = _middle(cs, n)
    if fit_w <= 0.0:
        fit_w = line_w
    # ... then the path is found again with them, the width term reading a
    # wide candidate's top (a line on a broad highlight is not that wide).
    tops = _top_widths(img, scale, kern, pos, wid, clip, sh, count, np.exp(costs[5]) * line_w,
                       half + bgw)
    lwid = _log_of(tops, count, 0.3)
    _path(pos, lcon, lwid, clip, count, cols, np.log(line_w), np.log(line_c), True, costs,
          choice)
    info[0] = fit_w
    for r in range(rows):
        if choice[r] >= 0:
            info[1] = r
            break
    # A wide line (a photograph, a defocused rig) needs a wider fit window.
    half = max(half, int(np.ceil(0.85 * fit_w)))
    # The Gaussian fit reaches this much farther than the search's half.
    fit_extra = max(half, int(np.ceil(span_ratio * fit_w))) - half
    _refine(img, scale, kern, choice, pos, con, wid, count, sh, fit_w, half, fit_extra, half,
            half + bgw, merge, tol, diffuse, sat, iters, low_con, window, reach,
            balance, faint, centre, peak, width, flg, doubt)
    # A line on a broad highlight (a path row whose top is narrower than its
    # half height): the highlight's curved flanks under it pull the fit by
    # tenths of a px, so the row is HELD (the other camera repairs it), as
    # a merged highlight's.
    for r in range(rows):
        if choice[r] >= 0 and tops[r, choice[r]] < wid[r, choice[r]] \
                and np.isfinite(centre[r]):
            flg[r] |= HELD
    s_line = _clip_fits(img, scale, centre, peak, width, flg, sat, clip_fit, -1.0)
    _clip_chain(centre, flg, clip_fit[2], clip_fit[3])
    _splits(img, scale, centre, width, flg, diffuse, half + 2 + fit_extra, sat, iters, split)
    if second:
        # The second track: the cheapest path over the candidates the first
        # one leaves (none within a line width of it), on the same costs.
        pos2, con2, wid2, clip2, count2, sh2 = _off_track(pos, con, wid, clip, count, sh,
                                                          choice, line_w)
        _path(pos2, _log_of(con2, count2, 1e-3), _log_of(wid2, count2, 0.3), clip2,
              count2, cols, np.log(line_w), np.log(line_c), True, costs, choice)
        _refine(img, scale, kern, choice, pos2, con2, wid2, count2, sh2, fit_w, half, fit_extra,
                half, half + bgw, merge, tol, diffuse, sat, iters, low_con, window, reach,
                balance, faint, alt_centre, alt_peak, alt_width, alt_flg, alt_doubt, False)
        _clip_fits(img, scale, alt_centre, alt_peak, alt_width, alt_flg, sat, clip_fit, s_line)
        _clip_chain(alt_centre, alt_flg, clip_fit[2], clip_fit[3])


@njit(cache=True, nogil=True, fastmath=_FAST)
def _clip_fits(img, scale, centre, peak, width, flg, sat, clip_fit, s_line):
    """The line's own clipped tops: every SATURATED row (a clipped top on
    the path, no other flag but LOW_CONTRAST or WIDENED) whose plateau
    ``fit_clipped_line`` centres as a Gaussian of the line's sigma on its
    flanks gets that centre, the fit's amplitude and the line's sigma, and
    is ``_CLIP_FIT`` instead (``_clip_chain`` decides whether it is trusted).
    The line's sigma is ``s_line`` if positive, else the median fitted
    sigma of the rows with no flag (returned; 0 where fewer than 3 or
    ``clip_fit[0]`` is 0, and nothing is done)."""
    rows, cols = img.shape
    if clip_fit[0] <= 0.0:
        return 0.0
    if s_line <= 0.0:
        ws, n = _unflagged_widths(centre, width, flg)
        if n < 3:
            return 0.0
        s_line = _middle(ws, n)
    buf = np.empty(cols, np.float32)
    for r in range(rows):
        c = centre[r]
        if not np.isfinite(c) or flg[r] & ~np.uint16(LOW_CONTRAST | WIDENED) != SATURATED:
            continue
        i = int(np.rint(c))
        span = int(np.ceil(clip_fit[0] * s_line + 3.0 * s_line)) + 3
        a = max(i - span, 0)
        b = min(i + span + 1, cols)
        for j in range(a, b):
            buf[j] = img[r, j] * scale
        # The row's span [a, b) only: a wider plateau or window is no fit.
        cf, af, _ = fit_clipped_line(buf[a:b], c - a, s_line, sat, clip_fit[0] * s_line,
                                     clip_fit[1])
        if np.isfinite(cf):
            centre[r] = cf + a
            peak[r] = af
            width[r] = s_line
            flg[r] = (flg[r] & ~np.uint16(SATURATED)) | _CLIP_FIT
    return s_line


@njit(cache=True, nogil=True, fastmath=_FAST)
def _clip_chain(centre, flg, tol, gap):
    """Rows whose clipped top ``fit_clipped_line`` centred (``_CLIP_FIT``)
    are trusted where they continue the line: from a trusted row (a centre,
    no HELD, SATURATED or HOLE) a chain of such rows, each within ``tol`` px
    of the chain's last row and at most ``gap`` rows after it, grown
    downwards and then upwards. The others are SATURATED again (their
    centre kept: the path's candidate, clipped, is a highlight as likely as
    the line). ``_CLIP_FIT`` is cleared everywhere."""
    rows = centre.shape[0]
    ok = np.zeros(rows, np.bool_)
    for direction in (1, -1):
        last_r = -1
        last_c = 0.0
        for i in range(rows):
            r = i if direction == 1 else rows - 1 - i
            c = centre[r]
            if not np.isfinite(c):
                continue
            if flg[r] & _CLIP_FIT:
                if last_r >= 0 and abs(r - last_r) <= gap and abs(c - last_c) <= tol:
                    ok[r] = True
                    last_r = r
                    last_c = c
            elif flg[r] & (HELD | SATURATED | HOLE) == 0:
                last_r = r
                last_c = c
    for r in range(rows):
        if flg[r] & _CLIP_FIT:
            flg[r] &= ~np.uint16(_CLIP_FIT)
            if not ok[r]:
                flg[r] |= SATURATED


@njit(cache=True, nogil=True, fastmath=_FAST)
def _splits(img, scale, centre, width, flg, diffuse, half, sat, iters, split):
    """The thesis's case 6 left open: a row fitted over two close peaks as
    one (DOUBLE), or whose fitted Gaussian is more than ``diffuse`` times
    as wide as the line's (the median over the rows without a flag), is a
    diffused line (its centre the average of the two, as fitted) or the
    line beside a narrow highlight (its centre one of the two). The row
    alone cannot tell; the other camera can, on the laser plane
    (``stages.frame.profile.choose_tracks``). ``split[:, r]`` gets the two
    components of two Gaussians of the line's width fitted over ``half``
    px (``fit_two_gaussians``), NaN on other rows, clipped ones and HELD
    ones (which the route does not trust anyway)."""
    rows, cols = img.shape
    split[:, :] = np.nan
    ws, n = _unflagged_widths(centre, width, flg)
    if n < 3:
        return
    s0 = np.median(ws[:n])
    buf = np.empty(cols)
    for r in range(rows):
        c = centre[r]
        if not np.isfinite(c) or flg[r] & (SATURATED | HELD | HOLE):
            continue
        if not (flg[r] & DOUBLE or width[r] > diffuse * s0):
            continue
        a = max(int(c) - half - 1, 0)
        b = min(int(c) + half + 2, cols)
        for i in range(a, b):
            buf[i] = img[r, i] * scale
        c1, c2 = fit_two_gaussians(buf, c, half, s0, sat, iters)
        if np.isfinite(c1) and np.isfinite(c2):
            split[0, r] = c1
            split[1, r] = c2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _off_track(pos, con, wid, clip, count, sh, choice, apart):
    """The candidates of every row but those within ``apart`` px of the
    path's (all of a row's where the path is in a gap)."""
    rows, kmax = pos.shape
    pos2 = np.zeros_like(pos)
    con2 = np.zeros_like(con)
    wid2 = np.zeros_like(wid)
    clip2 = np.zeros_like(clip)
    sh2 = np.zeros_like(sh)
    count2 = np.zeros_like(count)
    for r in range(rows):
        m = 0
        for k in range(count[r]):
            if choice[r] >= 0 and abs(pos[r, k] - pos[r, choice[r]]) <= apart:
                continue
            pos2[r, m] = pos[r, k]
            con2[r, m] = con[r, k]
            wid2[r, m] = wid[r, k]
            clip2[r, m] = clip[r, k]
            sh2[r, m] = sh[r, k]
            m += 1
        count2[r] = m
    return pos2, con2, wid2, clip2, count2, sh2


def _costs(p: ClassicalParams) -> np.ndarray:
    """The path's cost parameters in the order ``_path`` reads them."""
    return np.array([p.gap_cost, p.step_free_px, 0.0, p.jump_cost_per_px2, p.jump_cap,
                     np.log(p.width_free_ratio), p.width_cost, np.log(p.width_step_ratio),
                     p.width_step_cost, np.log(p.contrast_step_ratio), p.contrast_step_cost,
                     p.weak_cost, p.saturated_cost, np.log(p.min_peak_grey),
                     np.log(p.low_contrast_grey), np.log(p.bright_free_ratio), p.bright_cost,
                     p.entry_cost, p.jump_knee_px, p.step_free_widths, p.handover_factor,
                     p.reacquire_rows, p.reacquire_cost, p.saturated_near_px,
                     p.handover_widths],
                    np.float64)


def detect_line(image: np.ndarray, params: ClassicalParams = ClassicalParams()) -> LineDetection:
    """Detect the laser centre in every row of one camera's image.

    Parameters
    ----------
    image:
        (rows, cols) uint8 or uint16 frame, as stored (raw, not rectified);
        other dtypes are taken as grey levels in 8-bit units.
    params:
        Detector parameters.

    Returns
    -------
    LineDetection
        Centres in px (stored-image columns), NaN where there is no line.
    """
    if image.ndim != 2:
        raise ValueError(f"expected a single-channel image, got shape {image.shape}")
    scale = 255.0 / 65535.0 if image.dtype == np.uint16 else 1.0
    if image.dtype not in (np.uint8, np.uint16):
        # Grey levels in 8-bit units at 1/256 of a level (no NaN, clipped).
        grey = np.nan_to_num(np.asarray(image, np.float64), nan=0.0, posinf=255.0, neginf=0.0)
        image = np.clip(np.rint(grey * 256.0), 0, 65535).astype(np.uint16)
        scale = 1.0 / 256.0
    image = np.ascontiguousarray(image)
    rows = image.shape[0]
    centre = np.full(rows, np.nan)
    peak = np.zeros(rows)
    width = np.zeros(rows)
    flg = np.zeros(rows, np.uint16)
    info = np.array([np.nan, -1.0])
    second = params.second_track
    alt = (np.full(rows, np.nan), np.zeros(rows), np.zeros(rows), np.full(rows, HOLE, np.uint16))
    doubt = np.full(rows, np.nan)
    alt_doubt = np.full(rows, np.nan)
    split = np.full((2, rows), np.nan)
    if image.shape[1] >= 8:
        kern = tuple(np.float32(w) for w in gaussian_kernel(params.smooth_sigma_px))
        _extract(image, np.float32(scale), kern,
                 params.min_peak_grey, params.probe_px, params.fit_half_px, params.background_px,
                 params.saturation_grey, params.max_candidates, _costs(params),
                 params.double_merge_px, params.width_tolerance, params.diffuse_ratio,
                 params.fit_iterations, params.low_contrast_grey, params.window_px,
                 params.held_reach_px, params.fit_span, params.double_balance,
                 params.merged_ratio,
                 (params.clip_fit_sigmas, params.clip_fit_rms_grey, params.clip_chain_px,
                  float(params.clip_chain_rows)),
                 params.unclipped_share, centre, peak, width, flg, info,
                 second, *alt, doubt,
                 alt_doubt, params.shoulder_reach_px, params.shoulder_rise_grey, split)
    else:
        flg[:] = HOLE
    det = LineDetection(centre, peak, width, flg, float(info[0]), int(info[1]), doubt=doubt,
                        split=split)
    if second:
        det.alternative = LineDetection(*alt, float(info[0]), int(info[1]), doubt=alt_doubt)
    return det
