"""A cloud thinned to one point per voxel: the mean of the points inside.

The same voxels and means as open3d's ``PointCloud.voxel_down_sample``
(the grid starts half a voxel below the cloud's lower bound, each voxel's
points are summed in input order and divided by their count, in float64),
compiled, so that ``stereolaser run`` needs no open3d and its import. The
order of the thinned points is fixed and documented here (each voxel where
its first point comes in the input), where open3d's follows its hash map.
"""
from __future__ import annotations

import numpy as np

from stages.jit import njit

#: Largest number of voxels of the cloud's bounding box whose flat index is
#: kept in an int64 (a finer voxel over a larger cloud is refused).
MAX_GRID_VOXELS = 2 ** 62


@njit(cache=True, nogil=True)
def _bounds(p, lo, hi):
    """The cloud's lower and upper bound per axis; False if a point is not
    finite."""
    for j in range(3):
        lo[j] = np.inf
        hi[j] = -np.inf
    for i in range(p.shape[0]):
        for j in range(3):
            v = p[i, j]
            if not np.isfinite(v):
                return False
            if v < lo[j]:
                lo[j] = v
            if v > hi[j]:
                hi[j] = v
    return True


@njit(cache=True, nogil=True)
def _voxel_keys(p, lo, voxel, n_y, n_z, keys):
    """Each point's flat voxel index; returns how many runs of equal
    consecutive keys there are (the profiles come row by row, so neighbours
    mostly share a voxel)."""
    runs = 0
    prev = np.int64(-1)
    for i in range(p.shape[0]):
        ix = np.int64(np.floor((p[i, 0] - lo[0]) / voxel))
        iy = np.int64(np.floor((p[i, 1] - lo[1]) / voxel))
        iz = np.int64(np.floor((p[i, 2] - lo[2]) / voxel))
        k = (ix * n_y + iy) * n_z + iz
        keys[i] = k
        if k != prev:
            runs += 1
            prev = k
    return runs


@njit(cache=True, nogil=True)
def _voxel_means(p, keys, table_bits, sums, counts):
    """Group the points by key in an open-addressing table (voxel ids in
    order of first appearance) and sum each voxel's points in input order;
    returns the number of voxels. ``sums``/``counts`` hold one row per voxel."""
    size = np.int64(1) << table_bits
    mask = size - 1
    slot_key = np.full(size, np.int64(-1))
    slot_id = np.empty(size, np.int64)
    n_vox = 0
    i = 0
    n = p.shape[0]
    while i < n:
        k = keys[i]
        h = (np.uint64(k) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - table_bits)
        s = np.int64(h)
        while slot_key[s] != -1 and slot_key[s] != k:
            s = (s + 1) & mask
        if slot_key[s] == -1:
            slot_key[s] = k
            slot_id[s] = n_vox
            n_vox += 1
        v = slot_id[s]
        while i < n and keys[i] == k:
            sums[v, 0] += p[i, 0]
            sums[v, 1] += p[i, 1]
            sums[v, 2] += p[i, 2]
            counts[v] += 1
            i += 1
    return n_vox


def voxel_thin(points: np.ndarray, voxel_mm: float) -> np.ndarray:
    """One point per occupied voxel of edge ``voxel_mm``: the mean of the
    cloud's points inside it.

    Parameters
    ----------
    points:
        (n, 3) finite points (mm).
    voxel_mm:
        Voxel edge (mm), > 0.

    Returns
    -------
    (m, 3) float64 voxel means (mm), in the order in which each voxel's
    first point comes in ``points``.
    """
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if not voxel_mm > 0:
        raise ValueError(f"voxel_mm must be > 0, got {voxel_mm}")
    if p.shape[0] == 0:
        return np.zeros((0, 3))
    lo, hi = np.empty(3), np.empty(3)
    if not _bounds(p, lo, hi):
        raise ValueError("voxel_thin needs finite points")
    lo = lo - voxel_mm * 0.5
    n_dim = np.floor((hi - lo) / voxel_mm).astype(np.int64) + 1
    if float(np.prod(n_dim.astype(np.float64))) >= MAX_GRID_VOXELS:
        raise ValueError(f"a {voxel_mm} mm voxel is too fine for a cloud of "
                         f"{np.ptp(p, axis=0)} mm")
    keys = np.empty(p.shape[0], np.int64)
    runs = _voxel_keys(p, lo, float(voxel_mm), np.int64(n_dim[1]), np.int64(n_dim[2]), keys)
    bits = max(4, int(np.ceil(np.log2(2 * runs + 1))))  # at most half full
    sums = np.zeros((runs, 3))
    counts = np.zeros(runs, np.int64)
    m = _voxel_means(p, keys, bits, sums, counts)
    return sums[:m] / counts[:m, None]
