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


def nanmedian_axis(values: np.ndarray, axis: int, keepdims: bool = False) -> np.ndarray:
    """``np.nanmedian(values, axis)`` of a 2D array by one sort (NaN sorts
    last), without numpy's per-slice Python loop over arrays that hold NaN
    (which dominates on a part's map, where every slice has some); NaN
    where a slice has no finite value."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected a 2D array, got shape {v.shape}")
    s = np.sort(v, axis=axis)
    n = np.isfinite(v).sum(axis=axis, keepdims=True)
    lo = np.clip((n - 1) // 2, 0, None)
    hi = np.clip(n // 2, 0, None)
    med = 0.5 * (np.take_along_axis(s, lo, axis) + np.take_along_axis(s, hi, axis))
    med = np.where(n > 0, med, np.nan)
    return med if keepdims else np.squeeze(med, axis=axis)
