"""A part registered against its product's golden reference.

A part that sits 0.3 mm higher or 0.02 deg tilted on the table is not a
defect, so its cloud is moved onto the golden before deviations are taken.
The drum is nearly a surface of revolution: free ICP would slide the part
around the axis into whatever dimple lattice matches best. The encoder
already knows the angle, so the coarse pose is the identity in the part frame
and the fine fit estimates only tilt (about X and Y) and shift
(``dof="tilt_shift"``, point-to-plane Gauss-Newton with Tukey weights on
the golden's normals; the part's cloud thinned by ``stages.part.voxels``,
so that inspecting a part needs no open3d). ``dof="full"`` runs open3d's 6-dof
point-to-plane ICP with a Tukey kernel and refuses a turn about the axis
beyond ``max_rz_deg``. A fit that fails acceptance raises
:class:`RegistrationError` with the reason instead of returning a bad pose.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from stages.part.unwrap import binned_median
from stages.part.voxels import voxel_thin


class RegistrationError(RuntimeError):
    """A registration refused: the message says which check failed."""


@dataclass(frozen=True)
class RegisterParams:
    """Fine registration and its acceptance.

    Attributes
    ----------
    voxel_mm:
        Voxel size the part cloud is thinned to before fitting (mm): one
        mean per voxel (``stages.part.voxels.voxel_thin``), in the order in
        which the voxels first come among the part's points.
    fit_points:
        At most this many of the thinned points, evenly strided, drive the
        tilt-and-shift steps (five unknowns need no more); all of them are
        scored.
    schedule:
        ((max correspondence distance mm, Tukey scale mm, iterations), ...)
        run in order, coarse to fine.
    dof:
        ``"tilt_shift"`` (rotation about z fixed to the encoder's) or
        ``"full"`` (open3d 6-dof ICP; the turn about z is reported and bounded).
    max_rz_deg:
        Largest accepted turn about the axis with ``dof="full"`` (deg).
    neighbour_mm:
        A part point scores only if a golden point lies within this (mm);
        at least the thinning voxel, so sparse frames still find one.
    inlier_mm:
        ... and its distance to the golden's tangent plane is below this (mm).
    min_fitness:
        Smallest accepted fraction of part points that score.
    max_rmse_mm:
        Largest accepted RMS point-to-plane distance of the scoring points (mm).
    max_tilt_deg, max_shift_mm:
        Largest accepted tilt (deg) and shift (mm): more is a mis-seated part
        or a wrong product, not a placement to correct.
    min_conditioning:
        Smallest accepted ratio of the smallest to the largest eigenvalue of
        the (scaled) normal equations: below it the fit is degenerate.
    tol:
        Stop a stage when an update moves points by less than this (mm).
    """

    voxel_mm: float = 1.0
    fit_points: int = 120_000
    schedule: tuple[tuple[float, float, int], ...] = ((2.0, 0.5, 10), (1.0, 0.2, 10), (0.5, 0.12, 15))
    dof: str = "tilt_shift"
    max_rz_deg: float = 0.2
    neighbour_mm: float = 3.0
    inlier_mm: float = 0.3
    min_fitness: float = 0.9
    max_rmse_mm: float = 0.07
    max_tilt_deg: float = 0.5
    max_shift_mm: float = 3.0
    min_conditioning: float = 1e-6
    tol: float = 1e-5


@dataclass(frozen=True)
class GoldenParams:
    """How a golden reference is built.

    Attributes
    ----------
    voxel_mm:
        Voxel size of the golden cloud (mm).
    normal_radius_mm:
        Neighbourhood radius for normals (mm); larger than the arc between
        frames so that a neighbourhood is not one profile line.
    normal_max_nn:
        Most neighbours used for a normal.
    z_step_mm:
        Height of a range-image bin (mm).
    z_range:
        (z_min, z_max) of the range image (mm).
    """

    voxel_mm: float = 1.0
    normal_radius_mm: float = 10.0
    normal_max_nn: int = 200
    z_step_mm: float = 1.0
    z_range: tuple[float, float] = (-5.0, 265.0)


@dataclass(frozen=True)
class Registration:
    """Part -> golden rigid transform and its scores.

    Attributes
    ----------
    transform:
        (4, 4) homogeneous transform taking part-frame points (mm) to the
        golden's frame.
    fitness:
        Fraction of (thinned) part points with a golden neighbour within
        ``neighbour_mm`` and within ``inlier_mm`` of its tangent plane.
    inlier_rmse_mm:
        RMS point-to-plane distance of those inliers (mm).
    rotation_z_deg:
        Turn about the axis (deg), zero with ``dof="tilt_shift"``.
    tilt_deg:
        Angle between the part's axis and the golden's (deg).
    shift_mm:
        (3,) translation (mm).
    iterations:
        Gauss-Newton / ICP iterations run, all stages.
    """

    transform: np.ndarray
    fitness: float
    inlier_rmse_mm: float
    rotation_z_deg: float
    tilt_deg: float
    shift_mm: np.ndarray
    iterations: int

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Part-frame points (..., 3) mm into the golden frame."""
        return apply_transform(self.transform, points)


@dataclass(frozen=True)
class GoldenReference:
    """A product's golden part.

    Attributes
    ----------
    points, normals:
        (n, 3) float32 thinned cloud (mm) and outward unit normals.
    radius:
        (n_angle, n_z) float32 median radius (mm) per (part angle bin, z bin);
        angle bin ``i`` is centred at ``i * angle_step_rad``; NaN unscanned.
    angle_step_rad:
        Angle bin width (rad), the encoder's step.
    z0_mm, z_step_mm:
        Lower edge of the first z bin and bin height (mm).
    holes:
        (n, 3) the golden's own holes measured on its points (part-frame
        angle deg, height mm, diameter mm; ``stages.part.inspect.measure_holes``),
        or None (a golden that records none): then they are found on
        ``radius`` alone.
    """

    points: np.ndarray
    normals: np.ndarray
    radius: np.ndarray
    angle_step_rad: float
    z0_mm: float
    z_step_mm: float
    holes: np.ndarray | None = None

    @property
    def angle_rad(self) -> np.ndarray:
        return np.arange(self.radius.shape[0]) * self.angle_step_rad

    @property
    def z_mm(self) -> np.ndarray:
        return self.z0_mm + (np.arange(self.radius.shape[1]) + 0.5) * self.z_step_mm

    @cached_property
    def arc_mm(self) -> float:
        """An angle bin's length along the circumference at the median radius (mm).

        Computed once per reference (a nanmedian of the whole radius map, a
        few tens of ms: an inspection asks for it a handful of times); the
        arrays of a reference are not changed after it is made."""
        return float(np.nanmedian(self.radius)) * self.angle_step_rad

    def grid_ids(self, points: np.ndarray, frame_ids: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Flat (angle, z) bin id of each point (n, 3) mm and a mask of those
        inside the grid.

        With ``frame_ids`` (n,) (the index of the profile each point came
        from, in encoder order), profiles are stacked by frame as the thesis
        unwraps: all the points of a profile go to one angle bin, and
        consecutive profiles to consecutive bins (``frame_bins``). Binned by
        each point's own angle instead, a part sitting about half a step off
        the golden's grid sends a profile nudged by vibration or a slanting
        line into its neighbour's bin: one bin gets two profiles over a
        stretch of heights and the next none, a gap that reads as a hole.
        """
        return self.grid_ids_polar(np.arctan2(points[:, 1], points[:, 0]), points[:, 2],
                                   frame_ids)

    def grid_ids_polar(self, theta: np.ndarray, z: np.ndarray,
                       frame_ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``grid_ids`` of points given by their angle (rad) and height (mm)."""
        n_a, n_z = self.radius.shape
        if frame_ids is not None and np.size(frame_ids):
            frame_ids = np.asarray(frame_ids, dtype=np.int64)
            a = frame_bins(theta, frame_ids, self.angle_step_rad, n_a)[frame_ids]
        else:
            a = np.rint(theta / self.angle_step_rad).astype(np.int64) % n_a
        j = np.floor((z - self.z0_mm) / self.z_step_mm).astype(np.int64)
        inside = (j >= 0) & (j < n_z)
        return a * n_z + np.clip(j, 0, n_z - 1), inside

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for storage (``storage`` decides where they go)."""
        out = {"points": self.points, "normals": self.normals, "radius": self.radius,
               "grid": np.array([self.angle_step_rad, self.z0_mm, self.z_step_mm])}
        if self.holes is not None:
            out["holes"] = np.asarray(self.holes, np.float64).reshape(-1, 3)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "GoldenReference":
        step, z0, dz = (float(v) for v in np.asarray(arrays["grid"]))
        holes = arrays.get("holes")
        return cls(np.asarray(arrays["points"], np.float32), np.asarray(arrays["normals"], np.float32),
                   np.asarray(arrays["radius"], np.float32), step, z0, dz,
                   None if holes is None else np.asarray(holes, np.float64).reshape(-1, 3))


def frame_bins(theta: np.ndarray, frame_ids: np.ndarray, step_rad: float, n_bins: int
               ) -> np.ndarray:
    """The angle bin of each profile (indexed by frame id).

    Each profile's circular mean angle, in bins, is ``u_k``. When the frames
    advance by one bin each (the part was scanned with the golden's encoder
    step, either direction), bin ``k`` is ``s * k + c`` with ``s`` = +-1 and
    ``c`` the median offset, rounded once for all: consecutive profiles land
    in consecutive bins whatever their jitter. Otherwise (another step, a
    gap in the frames) each profile goes to the bin nearest its own angle.
    Frames without points get bin 0 (no point refers to them).
    """
    n_f = int(frame_ids.max()) + 1
    s_sum = np.bincount(frame_ids, np.sin(theta), n_f)
    c_sum = np.bincount(frame_ids, np.cos(theta), n_f)
    has = (s_sum != 0) | (c_sum != 0)
    u = np.arctan2(s_sum, c_sum) / step_rad
    nearest = np.rint(u).astype(np.int64) % n_bins
    k = np.flatnonzero(has)
    if k.size < 3:
        return nearest
    du = np.diff(u[k]) / np.diff(k)
    du = (du + n_bins / 2) % n_bins - n_bins / 2  # the turn's seam
    sign = float(np.sign(np.median(du)))
    if sign == 0 or np.median(np.abs(du - sign)) > 0.3:
        return nearest
    off = (u[k] - sign * k + n_bins / 2) % n_bins - n_bins / 2
    ref = float(np.median(off))
    off = (off - ref + n_bins / 2) % n_bins - n_bins / 2 + ref  # unwrap around the median
    c = float(np.median(off))
    if np.max(np.abs(off - c)) > 0.5:  # not one rigid stack: a frame slipped
        return nearest
    shift = int(np.floor(c + 0.5))  # once, not per frame (rint rounds halves to even)
    return (int(sign) * np.arange(n_f, dtype=np.int64) + shift) % n_bins


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``transform`` (4, 4) applied to points (..., 3) mm (NaN stays NaN)."""
    p = np.asarray(points, dtype=np.float64)
    return p @ transform[:3, :3].T + transform[:3, 3]


def _o3d():
    """open3d, imported where a cloud is first thinned or fitted: its import
    is most of a second, which a caller can spend while it does other work
    (``flows.part`` imports it beside the frames)."""
    import open3d

    return open3d


def _pcd(points: np.ndarray) -> "open3d.geometry.PointCloud":
    o3d = _o3d()
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def _finite(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    # A part's points come finite (``part_points``): one reduction over the
    # whole array says so (numpy's reduction over the short axis of each
    # row costs some 50 ms on a part).
    if np.isfinite(p).all():
        return p
    return p[np.isfinite(p).all(axis=1)]


def _outward_normals(pcd: "open3d.geometry.PointCloud", params: GoldenParams) -> np.ndarray:
    o3d = _o3d()
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(params.normal_radius_mm,
                                                              params.normal_max_nn))
    n = np.asarray(pcd.normals)
    p = np.asarray(pcd.points)
    flip = n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1] < 0
    n[flip] *= -1
    pcd.normals = o3d.utility.Vector3dVector(n)
    return n


def _golden_from_points(points: np.ndarray, angle_step_rad: float,
                        params: GoldenParams,
                        frame_ids: np.ndarray | None = None) -> GoldenReference:
    pcd = _pcd(points).voxel_down_sample(params.voxel_mm)
    normals = _outward_normals(pcd, params)
    n_a = int(round(2 * np.pi / angle_step_rad))
    z0, z1 = params.z_range
    n_z = int(np.ceil((z1 - z0) / params.z_step_mm - 1e-9))
    empty = np.full((n_a, n_z), np.nan, np.float32)
    g = GoldenReference(np.asarray(pcd.points, np.float32), normals.astype(np.float32), empty,
                        2 * np.pi / n_a, float(z0), float(params.z_step_mm))
    ids, inside = g.grid_ids(points, frame_ids)
    radius = binned_median(ids[inside], np.hypot(points[inside, 0], points[inside, 1]), n_a * n_z)
    return GoldenReference(g.points, g.normals, radius.reshape(n_a, n_z).astype(np.float32),
                           g.angle_step_rad, g.z0_mm, g.z_step_mm)


def build_golden(clouds: Sequence[np.ndarray], angle_step_rad: float,
                 params: GoldenParams = GoldenParams(),
                 register_params: RegisterParams = RegisterParams()) -> GoldenReference:
    """A golden reference from one or more known-good part-frame clouds.

    Parameters
    ----------
    clouds:
        Part-frame points of each good scan, (n_i, 3) or (frames, rows, 3) mm,
        NaN allowed (see :func:`stages.part.merge.to_part_frame`).
    angle_step_rad:
        The encoder's step (rad): angle bins are centred on frame angles.
    params, register_params:
        How the reference is built, and how the second and later scans are
        registered onto the first before all are merged.

    Returns
    -------
    GoldenReference
    """
    if not clouds:
        raise ValueError("build_golden needs at least one cloud")
    first, first_ids = finite_with_frames(clouds[0])
    golden = _golden_from_points(first, angle_step_rad, params, first_ids)
    merged, ids = [first], [first_ids]
    offset = 0 if first_ids is None else int(first_ids.max()) + 1
    for i, cloud in enumerate(clouds[1:], start=1):
        pts, fid = finite_with_frames(cloud)
        try:
            reg = register(pts, golden, register_params)
        except RegistrationError as e:
            raise RegistrationError(f"golden scan {i} does not register onto scan 0: {e}") from e
        merged.append(reg.apply(pts))
        ids.append(None if fid is None else fid + offset)
        offset += 0 if fid is None else int(fid.max()) + 1
    if len(merged) == 1:
        return golden
    all_ids = None if any(f is None for f in ids) else np.concatenate(ids)
    return _golden_from_points(np.concatenate(merged), angle_step_rad, params, all_ids)


def finite_with_frames(cloud: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """The finite points of a cloud, (n, 3) float64, and for a (frames, rows,
    3) cloud the frame each came from (None for an (n, 3) one)."""
    c = np.asarray(cloud, dtype=np.float64)
    if c.ndim == 3:
        flat = c.reshape(-1, 3)
        ok = np.isfinite(flat).all(axis=1)
        frames = np.repeat(np.arange(c.shape[0], dtype=np.int64), c.shape[1])
        return flat[ok], frames[ok]
    return _finite(c), None


def _tilt_shift_step(src: np.ndarray, tree: cKDTree, g_pts: np.ndarray, g_nrm: np.ndarray,
                     max_corr: float, k: float) -> tuple[np.ndarray, float, int]:
    """One Tukey-weighted point-to-plane Gauss-Newton step with rotation about
    z held at zero; returns the update (4, 4), its smallest/largest scaled
    eigenvalue ratio and the number of correspondences."""
    d, idx = tree.query(src, distance_upper_bound=max_corr, workers=-1)
    ok = np.isfinite(d)
    p, q, n = src[ok], g_pts[idx[ok]], g_nrm[idx[ok]]
    if len(p) < 10:
        return np.eye(4), 0.0, int(len(p))
    r = np.einsum("ij,ij->i", p - q, n)
    w = np.where(np.abs(r) < k, (1 - (r / k) ** 2) ** 2, 0.0)
    # Lever arms from the cloud's centre keep tilt and shift apart numerically.
    c = p.mean(axis=0)
    pxn = np.cross(p - c, n)
    jac = np.column_stack([pxn[:, 0], pxn[:, 1], n])
    scale = np.linalg.norm(jac, axis=0) / np.sqrt(len(jac)) + 1e-12
    js = jac / scale
    a = js.T @ (js * w[:, None])
    b = -js.T @ (w * r)
    ev = np.linalg.eigvalsh(a)
    cond = float(ev[0] / ev[-1]) if ev[-1] > 0 else 0.0
    x = np.linalg.lstsq(a, b, rcond=None)[0] / scale
    rot = Rotation.from_rotvec([x[0], x[1], 0.0]).as_matrix()
    step = np.eye(4)
    step[:3, :3] = rot
    step[:3, 3] = c - rot @ c + x[2:]
    return step, cond, int(len(p))


def _decompose(t: np.ndarray) -> tuple[float, float, np.ndarray]:
    r = t[:3, :3]
    rz = float(np.degrees(np.arctan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1])))
    tilt = float(np.degrees(np.arccos(np.clip(r[2, 2], -1.0, 1.0))))
    return rz, tilt, t[:3, 3].copy()


def register(points: np.ndarray, golden: GoldenReference,
             params: RegisterParams = RegisterParams(),
             init: np.ndarray | None = None) -> Registration:
    """Register a part's part-frame cloud onto its golden reference.

    Parameters
    ----------
    points:
        Part-frame points (n, 3) or (frames, rows, 3) mm, NaN allowed.
    golden:
        The product's golden reference.
    params:
        Fit and acceptance parameters.
    init:
        (4, 4) coarse pose; the encoder's (identity) if None.

    Returns
    -------
    Registration

    Raises
    ------
    RegistrationError
        When the fit is degenerate or fails a check on fitness, inlier RMS,
        tilt, shift or (``dof="full"``) the turn about the axis.
    """
    if params.dof not in ("tilt_shift", "full"):
        raise ValueError(f"dof must be 'tilt_shift' or 'full', got {params.dof!r}")
    # The voxels and means of open3d's thinning, compiled (no open3d in `run`).
    src = voxel_thin(_finite(points), params.voxel_mm)
    if len(src) < 100:
        raise RegistrationError(f"only {len(src)} part points after thinning to {params.voxel_mm} mm")
    g_pts = golden.points.astype(np.float64)
    g_nrm = golden.normals.astype(np.float64)
    t = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    iterations = 0
    tree = None  # the golden's KD-tree, built once for the fit and the score
    if params.dof == "tilt_shift":
        tree = cKDTree(g_pts)
        fit = src[::max(1, -(-len(src) // max(params.fit_points, 100)))]
        for max_corr, k, n_iter in params.schedule:
            for _ in range(n_iter):
                step, cond, n_corr = _tilt_shift_step(apply_transform(t, fit), tree, g_pts, g_nrm,
                                                      max_corr, k)
                iterations += 1
                if n_corr < 10:
                    raise RegistrationError(f"{n_corr} correspondences within {max_corr} mm: "
                                            "the part is not near its golden")
                if cond < params.min_conditioning:
                    raise RegistrationError(f"degenerate fit (conditioning {cond:.2e} < "
                                            f"{params.min_conditioning:.0e}): the surface does "
                                            "not fix tilt and shift")
                t = step @ t
                moved = np.abs(apply_transform(step, fit[::50]) - fit[::50]).max()
                if moved < params.tol:
                    break
    else:
        o3d = _o3d()
        target = _pcd(g_pts)
        target.normals = o3d.utility.Vector3dVector(g_nrm)
        source = _pcd(src)
        for max_corr, k, n_iter in params.schedule:
            est = o3d.pipelines.registration.TransformationEstimationPointToPlane(
                o3d.pipelines.registration.TukeyLoss(k=k))
            res = o3d.pipelines.registration.registration_icp(
                source, target, max_corr, t, est,
                o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=n_iter))
            t = np.asarray(res.transformation).copy()
            iterations += n_iter
    fitness, rmse = _score(apply_transform(t, src), g_pts, g_nrm, params, tree)
    rz, tilt, shift = _decompose(t)
    reg = Registration(t, fitness, rmse, rz, tilt, shift, iterations)
    _accept(reg, params)
    return reg


def _score(src: np.ndarray, g_pts: np.ndarray, g_nrm: np.ndarray,
           params: RegisterParams, tree: cKDTree | None = None) -> tuple[float, float]:
    tree = cKDTree(g_pts) if tree is None else tree
    d, idx = tree.query(src, distance_upper_bound=params.neighbour_mm, workers=-1)
    near = np.isfinite(d)
    r = np.einsum("ij,ij->i", src[near] - g_pts[idx[near]], g_nrm[idx[near]])
    r = r[np.abs(r) < params.inlier_mm]
    fitness = len(r) / max(len(src), 1)
    return float(fitness), float(np.sqrt(np.mean(r ** 2))) if len(r) else float("inf")


def _accept(reg: Registration, params: RegisterParams) -> None:
    checks = [
        (abs(reg.rotation_z_deg) <= params.max_rz_deg,
         f"turn about the axis {reg.rotation_z_deg:.3f} deg > {params.max_rz_deg} deg "
         "(the fit slid along the drum's symmetry)"),
        (reg.fitness >= params.min_fitness,
         f"fitness {reg.fitness:.3f} < {params.min_fitness} (part points without a golden neighbour)"),
        (reg.inlier_rmse_mm <= params.max_rmse_mm,
         f"inlier RMS {reg.inlier_rmse_mm:.3f} mm > {params.max_rmse_mm} mm"),
        (reg.tilt_deg <= params.max_tilt_deg, f"tilt {reg.tilt_deg:.3f} deg > {params.max_tilt_deg} deg"),
        (float(np.linalg.norm(reg.shift_mm)) <= params.max_shift_mm,
         f"shift {np.linalg.norm(reg.shift_mm):.3f} mm > {params.max_shift_mm} mm"),
    ]
    for ok, reason in checks:
        if not ok:
            raise RegistrationError(f"registration refused: {reason}")
