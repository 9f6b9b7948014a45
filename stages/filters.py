"""Small 1D filters with NaN gaps, in numba (numpy's nanmedian over a sliding
window is the slowest step of a frame otherwise)."""
from __future__ import annotations

import numpy as np
from stages.jit import njit  # numba's, compiled on first call


@njit(cache=True, nogil=True)
def _running_nanmedian(values, half, out):
    # A sorted buffer of the window's finite values, slid one sample at a
    # time. Where one value comes in as another goes out, the buffer is the
    # one an insertion (after its equals) and then a removal (of the first
    # equal) would leave, made by shifting only the values between the two
    # places: about a third of the window on a random signal, where the
    # two steps apart shift about all of it.
    n = values.shape[0]
    buf = np.empty(2 * half + 2)
    m = 0
    for j in range(min(half, n)):
        m = _insert(buf, m, values[j])
    for i in range(n):
        j_in = i + half
        j_out = i - half - 1
        v_in = values[j_in] if j_in < n else np.nan
        v_out = values[j_out] if j_out >= 0 else np.nan
        if v_in == v_in and v_out == v_out:
            _replace(buf, m, v_out, v_in)
        else:
            m = _insert(buf, m, v_in)
            m = _remove(buf, m, v_out)
        if m == 0:
            out[i] = np.nan
        elif m % 2 == 1:
            out[i] = buf[m // 2]
        else:
            out[i] = 0.5 * (buf[m // 2 - 1] + buf[m // 2])


@njit(cache=True, nogil=True, inline="always")
def _lower_bound(buf, m, v):
    """The first index of ``buf[:m]`` (sorted) with ``buf[idx] >= v``: how
    many are less, counted without a branch (a bisection's branches are
    mispredicted half the time, which costs more than the count, which the
    compiler vectorises)."""
    c = 0
    for k in range(m):
        c += buf[k] < v
    return c


@njit(cache=True, nogil=True, inline="always")
def _replace(buf, m, v_out, v_in):
    """``_remove(buf, _insert(buf, m, v_in), v_out)`` (both finite, ``v_out``
    in the buffer), the count unchanged: the first value equal to
    ``v_out`` goes, ``v_in`` comes in after its equals among the rest."""
    # ``_lower_bound`` of v_out and ``_upper_bound`` of v_in in one pass.
    ko = 0
    ki = 0
    for k in range(m):
        x = buf[k]
        ko += x < v_out
        ki += x <= v_in
    if ki > ko:
        # In after the removed place: the values between move down one.
        for k in range(ko, ki - 1):
            buf[k] = buf[k + 1]
        buf[ki - 1] = v_in
    else:
        # In before it: the values between move up one.
        for t in range(ko - ki):
            buf[ko - t] = buf[ko - t - 1]
        buf[ki] = v_in


@njit(cache=True, nogil=True, inline="always")
def _insert(buf, m, v):
    if v != v:  # NaN: not part of the window's values
        return m
    k = m
    while k > 0 and buf[k - 1] > v:
        buf[k] = buf[k - 1]
        k -= 1
    buf[k] = v
    return m + 1


@njit(cache=True, nogil=True, inline="always")
def _remove(buf, m, v):
    if v != v:
        return m
    lo = _lower_bound(buf, m, v)
    for k in range(lo, m - 1):
        buf[k] = buf[k + 1]
    return m - 1


def running_nanmedian(values: np.ndarray, half: int) -> np.ndarray:
    """Median of the finite values within +-``half`` samples of each one
    (NaN where there are none); same as ``np.nanmedian`` over a sliding
    window, edges included."""
    out = np.empty(values.shape[0])
    _running_nanmedian(np.ascontiguousarray(values, dtype=np.float64), int(half), out)
    return out


@njit(cache=True, nogil=True)
def _running_nanmedian_rows(values, half, out):
    for r in range(values.shape[0]):
        _running_nanmedian(values[r], half, out[r])


def running_nanmedian_rows(values: np.ndarray, half: int) -> np.ndarray:
    """``running_nanmedian`` along the last axis of a 2D array, row by row."""
    v = np.ascontiguousarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected a 2D array, got shape {v.shape}")
    out = np.empty(v.shape)
    _running_nanmedian_rows(v, int(half), out)
    return out


@njit(cache=True, nogil=True)
def _select(buf, m, k):
    """Puts the ``k``-th smallest of ``buf[:m]`` at ``buf[k]``, the smaller
    ones before it and the larger after (Hoare's selection, in place)."""
    lo, hi = 0, m - 1
    while lo < hi:
        a, b, c = buf[lo], buf[(lo + hi) // 2], buf[hi]
        pivot = max(min(a, b), min(max(a, b), c))  # median of three
        i, j = lo, hi
        while i <= j:
            while buf[i] < pivot:
                i += 1
            while buf[j] > pivot:
                j -= 1
            if i <= j:
                buf[i], buf[j] = buf[j], buf[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return


@njit(cache=True, nogil=True)
def _nanmedian_rows(v, out):
    # Per row: its non-NaN values (infinities included, sorting where
    # np.sort puts them), the two middle ones of the finite count found by
    # selection, not a sort: the same values, in linear time.
    buf = np.empty(v.shape[1])
    for r in range(v.shape[0]):
        m = 0
        n = 0
        for j in range(v.shape[1]):
            x = v[r, j]
            if x == x:
                buf[m] = x
                m += 1
                if np.isfinite(x):
                    n += 1
        if n == 0:
            out[r] = np.nan
            continue
        lo, hi = (n - 1) // 2, n // 2
        _select(buf, m, lo)
        low = buf[lo]
        if hi == lo:
            out[r] = 0.5 * (low + low)
        else:
            high = buf[hi]  # the smallest of those after the lower middle
            for j in range(hi + 1, m):
                if buf[j] < high:
                    high = buf[j]
            out[r] = 0.5 * (low + high)


def nanmedian_axis(values: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """``np.nanmedian(values, axis)`` of a 2D array, slice by slice in numba
    by selection (numpy's nanmedian loops in Python over slices that hold
    NaN, which on a part's map is every one, and a sort of the whole map
    costs more than the medians); NaN where a slice has no finite value."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected a 2D array, got shape {v.shape}")
    if axis not in (0, 1, -1, -2):
        raise ValueError(f"axis must be 0 or 1 for a 2D array, got {axis}")
    along_rows = axis in (1, -1)
    rows = np.ascontiguousarray(v if along_rows else v.T)
    med = np.empty(rows.shape[0])
    _nanmedian_rows(rows, med)
    if keepdims:
        return med[:, None] if along_rows else med[None, :]
    return med
