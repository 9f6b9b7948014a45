"""Small 1D filters with NaN gaps, in numba (numpy's nanmedian over a sliding
window is the slowest step of a frame otherwise)."""
from __future__ import annotations

import numpy as np
from stages.jit import njit  # numba's, compiled on first call


@njit(cache=True, nogil=True)
def _running_nanmedian(values, half, out):
    # A sorted buffer of the window's finite values, slid one sample at a
    # time: the outgoing value is found by bisection and taken out, the
    # incoming one put in, O(window) per sample instead of a fresh sort.
    n = values.shape[0]
    buf = np.empty(2 * half + 2)
    m = 0
    for j in range(min(half, n)):
        m = _insert(buf, m, values[j])
    for i in range(n):
        j_in = i + half
        if j_in < n:
            m = _insert(buf, m, values[j_in])
        j_out = i - half - 1
        if j_out >= 0:
            m = _remove(buf, m, values[j_out])
        if m == 0:
            out[i] = np.nan
        elif m % 2 == 1:
            out[i] = buf[m // 2]
        else:
            out[i] = 0.5 * (buf[m // 2 - 1] + buf[m // 2])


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
    lo, hi = 0, m
    while lo < hi:  # first index with buf[idx] >= v
        mid = (lo + hi) // 2
        if buf[mid] < v:
            lo = mid + 1
        else:
            hi = mid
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
