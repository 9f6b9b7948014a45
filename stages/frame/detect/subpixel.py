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
def _solve_into(a, b, x):
    """Solve the small system ``a x = b`` in place (Gaussian elimination with
    partial pivoting; ``a`` and ``b`` are overwritten). False if singular."""
    n = b.shape[0]
    for i in range(n):
        p = i
        for r in range(i + 1, n):
            if abs(a[r, i]) > abs(a[p, i]):
                p = r
        if abs(a[p, i]) < 1e-12:
            return False
        if p != i:
            for c in range(n):
                t = a[i, c]
                a[i, c] = a[p, c]
                a[p, c] = t
            t = b[i]
            b[i] = b[p]
            b[p] = t
        for r in range(i + 1, n):
            f = a[r, i] / a[i, i]
            for c in range(i, n):
                a[r, c] -= f * a[i, c]
            b[r] -= f * b[i]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for c in range(i + 1, n):
            acc -= a[i, c] * x[c]
        x[i] = acc / a[i, i]
    return True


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
    m = np.empty((5, 5))
    v = np.empty(5)
    step = np.empty(5)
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
        m[0, 0] = s00 * d
        m[1, 1] = s11 * d
        m[2, 2] = s22 * d
        m[3, 3] = s33 * d
        m[4, 4] = s44 * d
        m[0, 1] = m[1, 0] = s01
        m[0, 2] = m[2, 0] = s02
        m[0, 3] = m[3, 0] = s03
        m[0, 4] = m[4, 0] = s04
        m[1, 2] = m[2, 1] = s12
        m[1, 3] = m[3, 1] = s13
        m[1, 4] = m[4, 1] = s14
        m[2, 3] = m[3, 2] = s23
        m[2, 4] = m[4, 2] = s24
        m[3, 4] = m[4, 3] = s34
        v[0] = r0
        v[1] = r1
        v[2] = r2
        v[3] = r3
        v[4] = r4
        if not _solve_into(m, v, step) or not np.isfinite(step[1]):
            return np.nan, 0.0, 0.0, 0.0
        a += step[0]
        c += step[1]
        s += step[2]
        b += step[3]
        g += step[4]
        if s < 0.3 or s > half or a <= 0 or abs(c - c0) > half:
            return np.nan, 0.0, 0.0, 0.0
        # Converged when the centre, width and amplitude all stand still: on
        # a row symmetric about the start the centre never moves at all.
        if abs(step[1]) < 1e-4 and abs(step[2]) < 1e-3 and abs(step[0]) < 1e-3 * a:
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
    for j in range(max(i - 2, 0), min(i + 3, n)):
        if row[j] > top:
            top = row[j]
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
    return sx / sw
