"""Signed deviation (mm, positive outward) of a registered part from its golden.

Two views of the same thing: on the golden's (angle, z) grid, the part's
median radius per bin minus the golden's (a map for finding defects); and per
point, the distance to the golden surface along the golden's outward normal
(cKDTree, batched queries).
"""
from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
from stages.jit import njit  # numba's, compiled on first call
from scipy.spatial import cKDTree

from stages.part.register import GoldenReference, apply_transform, frame_bins
from stages.part.unwrap import RangeImage, binned_median


@dataclass(frozen=True)
class DeviationMap:
    """Deviation on the golden's grid.

    Attributes
    ----------
    dev_mm:
        (n_angle, n_z) float32 part radius minus golden radius (mm, positive
        outward), NaN where either is missing.
    angle_rad:
        (n_angle,) part-frame angle of each row (rad).
    z_mm:
        (n_z,) bin centre heights (mm).
    """

    dev_mm: np.ndarray
    angle_rad: np.ndarray
    z_mm: np.ndarray

    def rms_mm(self) -> float:
        """RMS of the finite deviations (mm)."""
        d = self.dev_mm[np.isfinite(self.dev_mm)]
        return float(np.sqrt(np.mean(d.astype(np.float64) ** 2))) if d.size else float("nan")


@dataclass(frozen=True)
class PointDeviationParams:
    """Point-to-surface deviation.

    Attributes
    ----------
    neighbours:
        Golden points whose tangent planes are averaged per part point.
    max_distance_mm:
        Part points farther than this from every golden point give NaN (mm).
    batch:
        Points per KD-tree query batch (bounds memory).
    """

    neighbours: int = 3
    max_distance_mm: float = 3.0
    batch: int = 200_000


def grid_radius(points: np.ndarray, golden: GoldenReference,
                transform: np.ndarray | None = None) -> np.ndarray:
    """Median radius (mm) of part points per golden (angle, z) bin.

    Parameters
    ----------
    points:
        Part-frame points (..., 3) mm, NaN allowed.
    golden:
        The reference whose grid is used.
    transform:
        (4, 4) part -> golden transform (``Registration.transform``); none if None.

    Returns
    -------
    (n_angle, n_z) float32, NaN for empty bins.
    """
    _, ids, rho = _on_grid(points, golden, transform)
    n_a, n_z = golden.radius.shape
    return binned_median(ids, rho, n_a * n_z).reshape(n_a, n_z).astype(np.float32)


@njit(cache=True, nogil=True)
def _polar(p, t, theta, rho, z):
    """Each point moved by ``t`` (4, 4): its angle, radius and height (one
    pass, no (n, 3) temporary)."""
    for i in range(p.shape[0]):
        x, y, w = p[i, 0], p[i, 1], p[i, 2]
        xx = t[0, 0] * x + t[0, 1] * y + t[0, 2] * w + t[0, 3]
        yy = t[1, 0] * x + t[1, 1] * y + t[1, 2] * w + t[1, 3]
        z[i] = t[2, 0] * x + t[2, 1] * y + t[2, 2] * w + t[2, 3]
        theta[i] = np.arctan2(yy, xx)
        rho[i] = np.hypot(xx, yy)


@njit(cache=True, nogil=True)
def _interp_dev(ids, z, rho, g, z0, dz, out):
    """Each point's radius less the golden's, interpolated linearly in z
    between bin centres of its angle bin; next to an empty golden bin (a
    hole's edge) the bin itself."""
    n_z = g.shape[1]
    for i in range(ids.shape[0]):
        a = ids[i] // n_z
        zi = (z[i] - z0) / dz - 0.5
        j0 = int(np.floor(zi))
        j0 = min(max(j0, 0), n_z - 2)
        frac = min(max(zi - j0, 0.0), 1.0)
        g0 = g[a, j0]
        g1 = g[a, j0 + 1]
        if np.isfinite(g0) and np.isfinite(g1):
            ref = g0 * (1 - frac) + g1 * frac
        elif frac < 0.5:
            ref = g0
        else:
            ref = g1
        out[i] = rho[i] - ref


@njit(cache=True, nogil=True)
def _frame_grid(z, rho, frame_bin, frame_ids, z0, dz, n_z, ids_out, pos_out):
    """The points on the grid, in order: height bin ``floor((z - z0) /
    dz)`` inside ``[0, n_z)``, angle bin their profile's; their flat bin id
    and position among the inputs, and their height and radius moved to
    the front of ``z`` and ``rho`` in place (``grid_ids_polar`` and its mask
    applied, in one pass: point ``i`` goes to place ``n <= i``, after every
    read of the places before it). Returns how many."""
    n = 0
    for i in range(z.shape[0]):
        zi = z[i]
        j = np.int64(np.floor((zi - z0) / dz))
        if j < 0 or j >= n_z:
            continue
        z[n] = zi
        ids_out[n] = frame_bin[frame_ids[i]] * n_z + j
        rho[n] = rho[i]
        pos_out[n] = i
        n += 1
    return n


@njit(cache=True, nogil=True)
def _finite_rows(p, out):
    for i in range(p.shape[0]):
        ok = True
        for c in range(p.shape[1]):
            if not np.isfinite(p[i, c]):
                ok = False
                break
        out[i] = ok


def finite_rows(p: np.ndarray) -> np.ndarray:
    """``np.isfinite(p).all(axis=1)`` of a 2D array in one compiled pass (no
    (n, 3) bool temporary; numpy's reduction over a short axis is slow)."""
    p = np.asarray(p)
    if p.ndim != 2:
        raise ValueError(f"expected a 2D array, got shape {p.shape}")
    out = np.empty(p.shape[0], np.bool_)
    _finite_rows(p, out)
    return out


def _on_grid(points: np.ndarray, golden: GoldenReference, transform: np.ndarray | None,
             frame_ids: np.ndarray | None = None, with_index: bool = False):
    """The heights, bin ids and radii of the finite points that fall on the
    golden's grid once moved into its frame (``frame_ids``: see
    ``GoldenReference.grid_ids``); with ``with_index`` also the indices of
    those points among ``points``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ok = finite_rows(p)
    every = bool(ok.all())
    index = None  # the points' indices among ``points``: all of them when every
    if not every:
        p = p[ok]
        if frame_ids is not None:
            frame_ids = np.asarray(frame_ids).reshape(-1)[ok]
        if with_index:
            index = np.flatnonzero(ok)
    n = p.shape[0]
    theta, rho, z = np.empty(n), np.empty(n), np.empty(n)
    t = np.eye(4) if transform is None else np.asarray(transform, dtype=np.float64)
    _polar(np.ascontiguousarray(p), np.ascontiguousarray(t), theta, rho, z)
    if frame_ids is None or not np.size(frame_ids):
        ids, inside = golden.grid_ids_polar(theta, z, frame_ids)
        if with_index:
            kept = np.flatnonzero(inside)
            return z[inside], ids[inside], rho[inside], (kept if every else index[kept])
        return z[inside], ids[inside], rho[inside]
    # Profiles stacked by frame (``GoldenReference.grid_ids_polar``), the
    # per-point part of it compiled: no temporaries of the points' size
    # (the points on the grid are moved to the front of ``z`` and ``rho``).
    frame_ids = np.ascontiguousarray(frame_ids, dtype=np.int64)
    n_a, n_z = golden.radius.shape
    bins = frame_bins(theta, frame_ids, golden.angle_step_rad, n_a)
    del theta
    ids_out, pos = np.empty(n, np.int64), np.empty(n, np.int64)
    m = _frame_grid(z, rho, bins, frame_ids, float(golden.z0_mm), float(golden.z_step_mm),
                    int(n_z), ids_out, pos)
    out = (z[:m], ids_out[:m], rho[:m])
    if with_index:
        return out + ((pos[:m] if every else index[pos[:m]]),)
    return out


@dataclass(frozen=True)
class GridPoints:
    """A registered part's points on the golden's grid, one entry per point:
    what the maps are medians of, kept for the measurements that need more
    than a bin's resolution (hole edges, a scratch's groove).

    Attributes
    ----------
    z_mm:
        (n,) height in the golden's frame (mm).
    ids:
        (n,) flat (angle, z) bin id (``GoldenReference.grid_ids``).
    rho_mm:
        (n,) radius (mm).
    dev_mm:
        (n,) radius less the golden's, interpolated along z (mm, NaN next to
        an empty golden bin on both sides).
    n_z:
        Height bins of the grid.
    carried:
        (n,) a per-point value handed to ``grid_points`` (``carry``), kept
        for the points that stayed; None if none was.
    """

    z_mm: np.ndarray
    ids: np.ndarray
    rho_mm: np.ndarray
    dev_mm: np.ndarray
    n_z: int
    carried: np.ndarray | None = None

    @property
    def angle_bin(self) -> np.ndarray:
        return self.ids // self.n_z

    def by_angle(self, n_angle: int) -> tuple[np.ndarray, np.ndarray]:
        """``(order, starts)``: the points of angle bin ``a`` are
        ``order[starts[a]:starts[a + 1]]``."""
        a = self.angle_bin
        # Profiles are stacked by frame, so the bins come nearly sorted (one
        # run per turn's seam): a stable sort is close to linear here.
        order = np.argsort(a, kind="stable")
        starts = np.searchsorted(a[order], np.arange(n_angle + 1))
        return order, starts


def grid_points(points: np.ndarray, golden: GoldenReference,
                transform: np.ndarray | None = None,
                frame_ids: np.ndarray | None = None,
                carry: np.ndarray | None = None) -> GridPoints:
    """The points moved into the golden's frame and put on its grid (see
    ``grid_maps``), with each one's deviation; ``carry`` (n,) is a value per
    input point kept alongside (``GridPoints.carried``)."""
    z, ids, rho, kept = _on_grid(points, golden, transform, frame_ids, with_index=True)
    dev = np.empty(ids.shape[0])
    _interp_dev(ids, z, rho, golden.radius.astype(np.float64), float(golden.z0_mm),
                float(golden.z_step_mm), dev)
    carried = None if carry is None else np.asarray(carry).reshape(-1)[kept]
    return GridPoints(z, ids, rho, dev, int(golden.radius.shape[1]), carried)


def maps_from_points(gp: GridPoints, golden: GoldenReference, pool: Executor | None = None
                     ) -> tuple["DeviationMap", np.ndarray]:
    """The deviation map and the radius map (bin medians) of ``grid_points``;
    with ``pool`` the radius map is made on one of its threads beside the
    deviation map (the same maps)."""
    n_a, n_z = golden.radius.shape

    def radius_map() -> np.ndarray:
        return binned_median(gp.ids, gp.rho_mm, n_a * n_z).reshape(n_a, n_z).astype(np.float32)

    radius = pool.submit(radius_map) if pool is not None else radius_map()
    ok = np.isfinite(gp.dev_mm)
    dev = binned_median(gp.ids[ok], gp.dev_mm[ok], n_a * n_z).reshape(n_a, n_z)
    if pool is not None:
        radius = radius.result()
    return DeviationMap(dev.astype(np.float32), golden.angle_rad, golden.z_mm), radius


def grid_maps(points: np.ndarray, golden: GoldenReference,
              transform: np.ndarray | None = None,
              frame_ids: np.ndarray | None = None) -> tuple["DeviationMap", np.ndarray]:
    """``grid_deviation_interpolated`` and ``grid_radius`` of the same points,
    transforming and binning them once; with ``frame_ids`` (the profile of
    each point) a profile's points share one angle bin."""
    return maps_from_points(grid_points(points, golden, transform, frame_ids), golden)


def grid_deviation(points: np.ndarray, golden: GoldenReference,
                   transform: np.ndarray | None = None) -> DeviationMap:
    """Part radius minus golden radius on the golden's grid (mm, + outward).

    Parameters are those of :func:`grid_radius`.
    """
    dev = grid_radius(points, golden, transform) - golden.radius
    return DeviationMap(dev.astype(np.float32), golden.angle_rad, golden.z_mm)


def resample_range_image(image: RangeImage, golden: GoldenReference) -> np.ndarray:
    """A part's range image on the golden's (angle, z) grid (mm).

    Each frame goes to the angle bin nearest its part angle (a later frame in
    the same bin wins); heights are interpolated linearly between the image's
    bin centres (NaN outside or next to an empty bin). No registration is
    applied: for a registered part use :func:`grid_radius`.
    """
    n_a, n_z = golden.radius.shape
    out = np.full((n_a, n_z), np.nan, np.float32)
    zi = (golden.z_mm - image.z_mm[0]) / image.z_step_mm
    j0 = np.floor(zi).astype(np.int64)
    frac = zi - j0
    ok = (j0 >= 0) & (j0 + 1 < image.z_mm.size)
    j0c = np.clip(j0, 0, max(image.z_mm.size - 2, 0))
    r = image.radius.astype(np.float64)
    r1 = r[:, np.minimum(j0c + 1, image.z_mm.size - 1)]
    # On a shared bin centre take the bin itself, so an empty neighbour does not blank it.
    interp = np.where(frac < 1e-6, r[:, j0c], r[:, j0c] * (1 - frac) + r1 * frac)
    interp[:, ~ok] = np.nan
    rows = np.rint(image.angle_rad / golden.angle_step_rad).astype(np.int64) % n_a
    out[rows] = interp
    return out


def point_deviation(points: np.ndarray, golden: GoldenReference,
                    transform: np.ndarray | None = None,
                    params: PointDeviationParams = PointDeviationParams()) -> np.ndarray:
    """Signed distance (mm, + outward) of each point to the golden surface.

    Parameters
    ----------
    points:
        Part-frame points (n, 3) mm; NaN rows give NaN.
    golden:
        The reference: its thinned cloud and outward normals.
    transform:
        (4, 4) part -> golden transform; none if None.
    params:
        Neighbourhood and batching.

    Returns
    -------
    (n,) float64 signed distances along the golden normals, averaged over the
    ``neighbours`` nearest golden points; NaN when the nearest is farther than
    ``max_distance_mm``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if transform is not None:
        p = apply_transform(transform, p)
    out = np.full(len(p), np.nan)
    ok = np.flatnonzero(np.isfinite(p).all(axis=1))
    g = golden.points.astype(np.float64)
    nrm = golden.normals.astype(np.float64)
    tree = cKDTree(g)
    k = max(1, int(params.neighbours))
    for s in range(0, len(ok), params.batch):
        sel = ok[s:s + params.batch]
        q = p[sel]
        d, idx = tree.query(q, k=k, workers=-1)
        d, idx = d.reshape(len(q), k), idx.reshape(len(q), k)
        signed = np.einsum("nkj,nkj->nk", q[:, None, :] - g[idx], nrm[idx])
        near = d[:, 0] <= params.max_distance_mm
        out[sel[near]] = signed[near].mean(axis=1)
    return out


def grid_deviation_interpolated(points: np.ndarray, golden: GoldenReference,
                                transform: np.ndarray | None = None) -> DeviationMap:
    """Part minus golden on the golden's grid, each point against the golden
    radius interpolated at its own height (mm, + outward).

    Binning radii first (:func:`grid_deviation`) compares two medians taken
    at different heights inside a bin; on a sloped surface (a dimple's wall)
    that alone differs by slope x offset. Here the deviation is formed per
    point and then binned, so it does not.
    """
    return maps_from_points(grid_points(points, golden, transform), golden)[0]
