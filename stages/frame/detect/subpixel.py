"""Subpixel centre of a laser profile: a least-squares Gaussian on raw pixels.

A Gauss-Newton fit of ``b + g (x - c0) + A exp(-(x - c)^2 / (2 s^2))`` on the
unsmoothed
pixels near a peak (the slope ``g`` absorbs a background gradient, which
would otherwise pull the centre) reaches the noise limit of the centre (the Cramer-Rao bound
for white noise is ``sigma_n / A * sqrt(2 s / sqrt(pi))`` px), where a wide
centroid is several times noisier and a 3-point log-parabola is biased by the
pixel phase. Saturated pixels carry no shape and are left out of the fit.
"""
from __future__ import annotations

import numpy as np
from stages.jit import njit  # numba's, compiled on first call

# Reassociation and contraction only: NaN and infinity checks stay valid.
_FAST = {"reassoc", "contract", "arcp"}


@njit(cache=True, nogil=True, fastmath=_FAST)
def _solve_sym5(m00, m01, m02, m03, m04, m11, m12, m13, m14, m22, m23, m24, m33, m34, m44,
                v0, v1, v2, v3, v4):
    """Solve the symmetric positive definite 5x5 system ``M x = v`` (the
    upper triangle of ``M`` given) by its LDL^T factors, all in scalars: no
    array is made and no pivot searched (the normal equations of a
    least-squares fit need none). Returns ``(ok, x0, ..., x4)``; ``ok`` is
    False if a pivot is not positive (the system is singular)."""
    tiny = 1e-12
    d0 = m00
    if not d0 > tiny:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    l10 = m01 / d0
    l20 = m02 / d0
    l30 = m03 / d0
    l40 = m04 / d0
    d1 = m11 - l10 * m01
    if not d1 > tiny:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    u21 = m12 - l20 * m01
    u31 = m13 - l30 * m01
    u41 = m14 - l40 * m01
    l21 = u21 / d1
    l31 = u31 / d1
    l41 = u41 / d1
    d2 = m22 - l20 * m02 - l21 * u21
    if not d2 > tiny:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    u32 = m23 - l30 * m02 - l31 * u21
    u42 = m24 - l40 * m02 - l41 * u21
    l32 = u32 / d2
    l42 = u42 / d2
    d3 = m33 - l30 * m03 - l31 * u31 - l32 * u32
    if not d3 > tiny:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    u43 = m34 - l40 * m03 - l41 * u31 - l42 * u32
    l43 = u43 / d3
    d4 = m44 - l40 * m04 - l41 * u41 - l42 * u42 - l43 * u43
    if not d4 > tiny:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    z0 = v0
    z1 = v1 - l10 * z0
    z2 = v2 - l20 * z0 - l21 * z1
    z3 = v3 - l30 * z0 - l31 * z1 - l32 * z2
    z4 = v4 - l40 * z0 - l41 * z1 - l42 * z2 - l43 * z3
    x4 = z4 / d4
    x3 = z3 / d3 - l43 * x4
    x2 = z2 / d2 - l32 * x3 - l42 * x4
    x1 = z1 / d1 - l21 * x2 - l31 * x3 - l41 * x4
    x0 = z0 / d0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4
    return True, x0, x1, x2, x3, x4


@njit(cache=True, nogil=True, fastmath=_FAST)
def fit_gaussian(row, c0, half, s0, saturation, iterations):
    """Fit a Gaussian to ``row`` around ``c0`` (px).

    Returns ``(centre, amplitude, sigma, background)``; the centre is NaN when
    the fit fails (then callers fall back to :func:`centroid`).
    """
    n = row.shape[0]
    # Symmetric about the pixel nearest the start: where the row is not the
    # model (a double peak, a highlight's flank) a window reaching a pixel
    # farther on one side pulls the centre that way.
    lo = int(np.rint(c0)) - half
    hi = int(np.rint(c0)) + half
    if lo < 0:
        lo = 0
    if hi > n - 1:
        hi = n - 1
    if hi - lo < 4:
        return np.nan, 0.0, 0.0, 0.0
    b = min(row[lo], row[hi])
    a = -1.0
    for i in range(lo, hi + 1):
        if row[i] - b > a:
            a = row[i] - b
    c = c0
    s = s0
    g = 0.0
    for _ in range(iterations):
        # The normal equations J^T J step = J^T r of the five parameters
        # (amplitude, centre, sigma, background, slope), accumulated as
        # scalars: the matrix is symmetric and the background's derivative 1.
        s00 = s01 = s02 = s03 = s04 = 0.0
        s11 = s12 = s13 = s14 = 0.0
        s22 = s23 = s24 = 0.0
        s33 = s34 = s44 = 0.0
        r0 = r1 = r2 = r3 = r4 = 0.0
        used = 0
        inv_s2 = 1.0 / (s * s)
        # exp(-dx^2 / 2s^2) from pixel to pixel by two running factors
        # (dx grows by 1 a pixel): three exponentials a pass, not one a pixel.
        dx0 = lo - c
        e_next = np.exp(-0.5 * dx0 * dx0 * inv_s2)
        q = np.exp(-(dx0 + 0.5) * inv_s2)
        qq = np.exp(-inv_s2)
        for i in range(lo, hi + 1):
            e = e_next
            e_next = e * q
            q *= qq
            y = row[i]
            if y >= saturation:
                continue
            dx = i - c
            p4 = i - c0
            p1 = a * e * dx * inv_s2
            p2 = p1 * dx / s
            r = y - (b + g * p4 + a * e)
            s00 += e * e
            s01 += e * p1
            s02 += e * p2
            s03 += e
            s04 += e * p4
            s11 += p1 * p1
            s12 += p1 * p2
            s13 += p1
            s14 += p1 * p4
            s22 += p2 * p2
            s23 += p2
            s24 += p2 * p4
            s33 += 1.0
            s34 += p4
            s44 += p4 * p4
            r0 += e * r
            r1 += p1 * r
            r2 += p2 * r
            r3 += r
            r4 += p4 * r
            used += 1
        if used < 6:
            return np.nan, 0.0, 0.0, 0.0
        d = 1.0 + 1e-6
        ok, t0, t1, t2, t3, t4 = _solve_sym5(s00 * d, s01, s02, s03, s04, s11 * d, s12, s13, s14,
                                             s22 * d, s23, s24, s33 * d, s34, s44 * d,
                                             r0, r1, r2, r3, r4)
        if not ok or not np.isfinite(t1):
            return np.nan, 0.0, 0.0, 0.0
        a += t0
        c += t1
        s += t2
        b += t3
        g += t4
        if s < 0.3 or s > half or a <= 0 or abs(c - c0) > half:
            return np.nan, 0.0, 0.0, 0.0
        # Converged when the centre, width and amplitude all stand still: on
        # a row symmetric about the start the centre never moves at all.
        if abs(t1) < 1e-4 and abs(t2) < 1e-3 and abs(t0) < 1e-3 * a:
            break
    return c, a, s, b


@njit(cache=True, nogil=True, fastmath=_FAST)
def centroid(row, c0, half, background):
    """Background-subtracted grey centroid in a window of ``2 half + 1`` px
    that is re-centred on its own estimate, with fractional end weights so
    that the window stays symmetric about it (no pull toward the start)."""
    n = row.shape[0]
    c = c0
    for _ in range(4):
        lo_edge = c - half - 0.5
        hi_edge = c + half + 0.5
        lo = max(int(np.floor(lo_edge + 0.5)), 0)
        hi = min(int(np.floor(hi_edge + 0.5)), n - 1)
        sw = 0.0
        sx = 0.0
        for i in range(lo, hi + 1):
            w = row[i] - background
            if w <= 0:
                continue
            # Weight by the part of pixel [i-0.5, i+0.5] inside the window.
            cover = min(i + 0.5, hi_edge) - max(i - 0.5, lo_edge)
            if cover <= 0:
                continue
            if cover > 1.0:
                cover = 1.0
            sw += w * cover
            sx += w * cover * i
        if sw <= 0:
            return np.nan
        new = sx / sw
        if abs(new - c) < 1e-4:
            return new
        c = new
    return c


@njit(cache=True, nogil=True, fastmath=_FAST)
def clipped_centre(row, c0, background, max_extent):
    """``clipped_centre_guided`` with the row as its own guide."""
    return clipped_centre_guided(row, row, c0, background, max_extent)


@njit(cache=True, nogil=True, fastmath=_FAST)
def clipped_centre_guided(row, guide, c0, background, max_extent):
    """Centre of a clipped (saturated) peak (px): the grey centroid of the
    part of the profile above half its height over the background, the
    clipped top included. The clipped top alone (its plateau) says little
    about the centre; the flanks below the clip say the rest, as far as they
    keep falling (a rise beyond noise is a neighbouring feature, not the line).

    Parameters
    ----------
    row:
        Raw grey values.
    guide:
        The same row smoothed, on which "keeps falling" is judged (speckle
        on a real line's flank is no rise).
    c0:
        A column inside the plateau.
    background:
        The local background level (grey).
    max_extent:
        How far (px) from ``c0`` the profile may reach.
    """
    n = row.shape[0]
    i = int(np.rint(c0))
    if i < 0 or i >= n:
        return np.nan
    top = row[i]
    itop = i
    for j in range(max(i - 2, 0), min(i + 3, n)):
        if row[j] > top:
            top = row[j]
            itop = j
    level = background + 0.5 * (top - background)
    if not top > background:
        return np.nan
    # A flank falls away from the top: where the profile rises again by more
    # than noise (``rise``) above the lowest value passed, a neighbour begins
    # (a broad highlight beside the line), which must not pull the centre.
    rise = max(4.0, 0.05 * (top - background))
    lo = i
    floor = guide[i]
    while lo > 0 and row[lo - 1] > level and guide[lo - 1] <= floor + rise and \
            i - lo < max_extent:
        lo -= 1
        floor = min(floor, guide[lo])
    hi = i
    floor = guide[i]
    while hi < n - 1 and row[hi + 1] > level and guide[hi + 1] <= floor + rise and \
            hi - i < max_extent:
        hi += 1
        floor = min(floor, guide[hi])
    sw = 0.0
    sx = 0.0
    for j in range(lo, hi + 1):
        w = row[j] - level
        if w > 0:
            sw += w
            sx += w * j
    # The two pixels that straddle the level on each side, by their share.
    if sw <= 0:
        return np.nan
    c = sx / sw
    # A broad highlight under the line keeps one flank above the level far
    # out: the centroid slides toward it (2-3 px seen, the line's own top a
    # plateau of 3-5 px). The plateau's edges, where the flanks cross the
    # clip, are then the line's own. Where one flank reaches more than
    # FLANK_ASYM_PX farther from its edge than the other and the centroid
    # strays more than PLATEAU_TRUST_PX from the plateau's middle, the middle
    # is the centre. A symmetric line (however noisy its wide clipped top, as
    # a Bayer sensor's) keeps the centroid, which averages over its flanks.
    m, x_lo, x_hi = plateau_middle(row, itop, top - max(2.0, 0.02 * (top - background)))
    if (np.isfinite(m) and abs(m - c) > PLATEAU_TRUST_PX
            and abs((x_lo - lo) - (hi - x_hi)) > FLANK_ASYM_PX):
        return m
    return c


#: How far (px) a clipped peak's centroid over its flanks may stray from its
#: plateau's middle before the flanks count as pulled (``clipped_centre_guided``):
#: on a symmetric line the two agree to tenths of a pixel.
PLATEAU_TRUST_PX = 0.5
#: How much farther (px) one flank of a clipped peak may reach above half its
#: height than the other before it counts as a highlight's, not the line's:
#: a line's two flanks differ by the pixel grid's quantisation, about 1 px.
FLANK_ASYM_PX = 2.0


@njit(cache=True, nogil=True, fastmath=_FAST)
def plateau_middle(row, i, top):
    """The clipped plateau through column ``i`` (the pixels at ``top`` or
    above: the clip level less the noise of a clipped top, JPEG's included):
    (middle, left edge, right edge) in px, each edge placed where its flank,
    extended by its last two pixels' slope, meets that level; NaNs if ``i``
    is not on the plateau or a flank does not fall."""
    n = row.shape[0]
    if row[i] < top:
        return np.nan, np.nan, np.nan
    lo = i
    while lo > 0 and row[lo - 1] >= top:
        lo -= 1
    hi = i
    while hi < n - 1 and row[hi + 1] >= top:
        hi += 1
    if lo < 2 or hi > n - 3:
        return np.nan, np.nan, np.nan
    # left edge: between lo - 1 (below the clip) and lo
    d = row[lo - 1] - row[lo - 2]
    if d <= 0:
        return np.nan, np.nan, np.nan
    x_lo = (lo - 1) + min(max((top - row[lo - 1]) / d, 0.0), 1.0)
    d = row[hi + 1] - row[hi + 2]
    if d <= 0:
        return np.nan, np.nan, np.nan
    x_hi = (hi + 1) - min(max((top - row[hi + 1]) / d, 0.0), 1.0)
    return 0.5 * (x_lo + x_hi), x_lo, x_hi


@njit(cache=True, nogil=True, fastmath=_FAST)
def fit_two_gaussians(row, c0, half, s0, saturation, iterations):
    """Two Gaussians of one known width ``s0`` (px) on a flat background,
    fitted to ``row`` over ``c0 +- half``: ``b + a1 g(x - c1) + a2 g(x - c2)``.

    A peak wider than the line or with two tops (DOUBLE) is either a
    diffused line, whose centre is the average of the two, or the line
    beside a narrow highlight, whose centre is one of them; the row alone
    cannot tell, the other camera can (``stages.frame.profile``). Both
    components are given, the lower column first.

    Returns ``(c1, c2)``, NaN where the fit fails (singular, a component
    gone negative or out of the window).
    """
    n = row.shape[0]
    lo = max(int(np.rint(c0)) - half, 0)
    hi = min(int(np.rint(c0)) + half, n - 1)
    if hi - lo < 5 or not s0 > 0.3:
        return np.nan, np.nan
    b = min(row[lo], row[hi])
    c1 = c0 - s0
    c2 = c0 + s0
    i1 = min(max(int(np.rint(c1)), lo), hi)
    i2 = min(max(int(np.rint(c2)), lo), hi)
    a1 = max(row[i1] - b, 1.0)
    a2 = max(row[i2] - b, 1.0)
    inv_s2 = 1.0 / (s0 * s0)
    for _ in range(iterations):
        # Normal equations of (a1, c1, a2, c2, b), as scalars.
        m00 = m01 = m02 = m03 = m04 = 0.0
        m11 = m12 = m13 = m14 = 0.0
        m22 = m23 = m24 = 0.0
        m33 = m34 = m44 = 0.0
        v0 = v1 = v2 = v3 = v4 = 0.0
        used = 0
        # Each exp(-dx^2 / 2s^2) from pixel to pixel by two running factors
        # (as in ``fit_gaussian``): three exponentials a component a pass.
        x1 = lo - c1
        x2 = lo - c2
        n1 = np.exp(-0.5 * x1 * x1 * inv_s2)
        n2 = np.exp(-0.5 * x2 * x2 * inv_s2)
        q1 = np.exp(-(x1 + 0.5) * inv_s2)
        q2 = np.exp(-(x2 + 0.5) * inv_s2)
        qq = np.exp(-inv_s2)
        for i in range(lo, hi + 1):
            e1 = n1
            e2 = n2
            n1 = e1 * q1
            n2 = e2 * q2
            q1 *= qq
            q2 *= qq
            y = row[i]
            if y >= saturation:
                continue
            d1 = i - c1
            d2 = i - c2
            p1 = a1 * e1 * d1 * inv_s2
            p3 = a2 * e2 * d2 * inv_s2
            r = y - (b + a1 * e1 + a2 * e2)
            m00 += e1 * e1
            m01 += e1 * p1
            m02 += e1 * e2
            m03 += e1 * p3
            m04 += e1
            m11 += p1 * p1
            m12 += p1 * e2
            m13 += p1 * p3
            m14 += p1
            m22 += e2 * e2
            m23 += e2 * p3
            m24 += e2
            m33 += p3 * p3
            m34 += p3
            m44 += 1.0
            v0 += e1 * r
            v1 += p1 * r
            v2 += e2 * r
            v3 += p3 * r
            v4 += r
            used += 1
        if used < 7:
            return np.nan, np.nan
        d = 1.0 + 1e-3
        ok, t0, t1, t2, t3, t4 = _solve_sym5(m00 * d, m01, m02, m03, m04, m11 * d, m12, m13, m14,
                                             m22 * d, m23, m24, m33 * d, m34, m44 * d,
                                             v0, v1, v2, v3, v4)
        if not ok or not (np.isfinite(t1) and np.isfinite(t3)):
            return np.nan, np.nan
        # Steps of the centres are capped at a sigma: two overlapping
        # components trade places wildly on the first steps otherwise.
        t1 = min(max(t1, -s0), s0)
        t3 = min(max(t3, -s0), s0)
        a1 += t0
        c1 += t1
        a2 += t2
        c2 += t3
        b += t4
        if a1 <= 0 or a2 <= 0 or c1 < lo or c1 > hi or c2 < lo or c2 > hi:
            return np.nan, np.nan
        if abs(t1) < 1e-4 and abs(t3) < 1e-4:
            break
    if c1 > c2:
        return c2, c1
    return c1, c2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _clipped_sse(row, a, b, saturation, c, s0, m):
    """``fit_clipped_line``'s linear least squares at one centre ``c``:
    ``b0 + b1 (x - m) + A g(x - c)`` (g a Gaussian of sigma ``s0``) on the
    unclipped pixels of [a, b]. Returns (sse, A, b0, b1, points); sse inf
    where singular."""
    inv = 0.5 / (s0 * s0)
    # Normal equations of (A, b0, b1) as scalars.
    sgg = sg1 = sgx = s11 = s1x = sxx = 0.0
    ty_g = ty_1 = ty_x = tyy = 0.0
    k = 0
    for i in range(a, b + 1):
        y = row[i]
        if y >= saturation:
            continue
        dx = i - c
        g = np.exp(-dx * dx * inv)
        x = i - m
        sgg += g * g
        sg1 += g
        sgx += g * x
        s11 += 1.0
        s1x += x
        sxx += x * x
        ty_g += g * y
        ty_1 += y
        ty_x += x * y
        tyy += y * y
        k += 1
    # Cramer's rule on the symmetric 3x3 system.
    d0 = s11 * sxx - s1x * s1x
    d1 = sg1 * sxx - s1x * sgx
    d2 = sg1 * s1x - s11 * sgx
    det = sgg * d0 - sg1 * d1 + sgx * d2
    if not abs(det) > 1e-9 * (sgg * s11 * sxx + 1e-12):
        return np.inf, 0.0, 0.0, 0.0, k
    A = (ty_g * d0 - sg1 * (ty_1 * sxx - s1x * ty_x) + sgx * (ty_1 * s1x - s11 * ty_x)) / det
    b0 = (sgg * (ty_1 * sxx - s1x * ty_x) - ty_g * d1 + sgx * (sg1 * ty_x - sgx * ty_1)) / det
    b1 = (sgg * (s11 * ty_x - s1x * ty_1) - sg1 * (sg1 * ty_x - sgx * ty_1) + ty_g * d2) / det
    sse = tyy - A * ty_g - b0 * ty_1 - b1 * ty_x
    return max(sse, 0.0), A, b0, b1, k


@njit(cache=True, nogil=True, fastmath=_FAST)
def fit_clipped_line(row, c0, s0, saturation, max_plateau, max_rms):
    """The centre of a clipped peak as the line's own (px), where its
    unclipped flanks say so: a Gaussian of the line's sigma ``s0`` (px) on
    a linear background, fitted to the pixels around the plateau through
    ``c0`` that are below ``saturation``, its centre searched over the
    plateau (and a px beyond) for the least squares, and the model required
    to reach the clip at its centre, to within ``max_rms`` grey.

    A line whose top is clipped because a highlight merged with it adds its
    light under the line: the centroid of the clipped profile slides toward
    the highlight, and the plateau's middle with it where the highlight's
    slope is steep. A line of known width has only its centre to place,
    and the flanks' shape below the clip places it: a slope under it (the
    highlight's flank) is the background's. Where the plateau is wider than
    ``max_plateau`` px, the line is buried in the highlight (its own shape
    is gone); where the fit leaves more than ``max_rms`` grey of residual,
    the profile is not one line on a smooth background (two peaks, a
    highlight's top, a textured wall): both are no centre (NaN), and the
    caller keeps the row as clipped.

    Returns ``(centre, amplitude, rms)``; the centre NaN where not trusted.
    """
    n = row.shape[0]
    i = int(np.rint(c0))
    if i < 0 or i >= n or row[i] < saturation:
        # c0 next to the plateau (a smoothed maximum): the clipped pixel near it.
        best = -1
        for j in range(max(i - 2, 0), min(i + 3, n)):
            if row[j] >= saturation and (best < 0 or abs(j - c0) < abs(best - c0)):
                best = j
        if best < 0:
            return np.nan, 0.0, np.inf
        i = best
    # (No farther than a plateau too wide: the row may be loaded only near c0.)
    lo = i
    while lo > 0 and row[lo - 1] >= saturation and i - lo <= max_plateau:
        lo -= 1
    hi = i
    while hi < n - 1 and row[hi + 1] >= saturation and hi - i <= max_plateau:
        hi += 1
    if hi - lo + 1 > max_plateau or not s0 > 0.3:
        return np.nan, 0.0, np.inf
    m = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo) + 2.5 * s0
    a = int(np.floor(m - half))
    b = int(np.ceil(m + half))
    if a < 0 or b > n - 1:
        return np.nan, 0.0, np.inf
    # Pixels below the clip on each side: both flanks must be seen.
    left = 0
    for j in range(a, lo):
        if row[j] < saturation:
            left += 1
    right = 0
    for j in range(hi + 1, b + 1):
        if row[j] < saturation:
            right += 1
    if left < 2 or right < 2:
        return np.nan, 0.0, np.inf
    step = 0.1
    steps = int(np.rint((hi - lo + 2.0) / step))
    best_e = np.inf
    best_t = -1
    e_prev = np.inf
    e_prev2 = np.inf
    e_at = np.inf
    e_next = np.inf
    A_best = 0.0
    k_best = 0
    for t in range(steps + 1):
        c = lo - 1.0 + t * step
        e, A, b0, b1, k = _clipped_sse(row, a, b, saturation, c, s0, m)
        # The model must be a peak that reaches the clip at its centre, to
        # within the residual a fit may leave: a line whose top is just over
        # the clip (a plateau of a px) fits its noisy flanks a few grey
        # short of it as often as over it.
        if not (A > 0.0 and A + b0 + b1 * (c - m) >= saturation - max_rms):
            e = np.inf
        if e < best_e:
            best_e, best_t, A_best, k_best = e, t, A, k
            e_at = e
            e_prev = e_prev2
            e_next = np.inf
        elif t == best_t + 1:
            e_next = e
        e_prev2 = e
    if best_t < 0 or k_best < 6:
        return np.nan, 0.0, np.inf
    c = lo - 1.0 + best_t * step
    # The least squares' parabola through the grid's three best points.
    if np.isfinite(e_prev) and np.isfinite(e_next):
        den = e_prev - 2.0 * e_at + e_next
        if den > 0.0:
            c += step * min(max(0.5 * (e_prev - e_next) / den, -0.5), 0.5)
    rms = np.sqrt(best_e / max(k_best - 4, 1))
    if rms > max_rms or best_t == 0 or best_t == steps:
        return np.nan, A_best, rms
    return c, A_best, rms
