"""The turntable's rotation axis and table plane from board poses.

A board on the turntable seen at several encoder angles: its poses are
fitted jointly as one rigid rotation about an axis (lengths in mm, angles in
rad, the left camera's frame).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from schemas.calibration import Turntable
from stages.rig.boards import Detection

# -- turntable --------------------------------------------------------------------------------

@dataclass(frozen=True)
class TurntableParams:
    """How the turntable axis is fitted from board views.

    Attributes
    ----------
    board_thickness_mm:
        Height of the board's printed face above the table top (mm).
    min_views:
        Fewest views (encoder angles) used.
    min_span_deg:
        Least range of table angles the views must cover (deg).
    angle_tolerance_deg:
        Largest disagreement between an encoder angle and the angle the board
        poses show (deg) before the encoder angles are refused.
    min_points:
        Fewest board points a view must have.
    """

    board_thickness_mm: float = 0.0
    min_views: int = 3
    min_span_deg: float = 20.0
    angle_tolerance_deg: float = 2.0
    min_points: int = 6


@dataclass(eq=False)
class TurntableFit:
    """The turntable found from board views.

    Attributes
    ----------
    turntable:
        ``origin`` (mm, on the axis in the table-top plane) and unit ``axis``
        (up), in the camera's frame.
    residual_px:
        RMS image residual of the rigid-rotation model over all views (px).
    residual_mm:
        RMS distance between each view's own board points (from its pose)
        and the model's (mm).
    per_view_px:
        (n,) RMS image residual of each view (px).
    angles_rad:
        (n,) table angle of each view relative to the first, as fitted (rad,
        counter-clockwise seen from above).
    encoder_angles:
        Whether the angles were fixed to the encoder's.
    board_tilt_deg:
        Angle between the board's normal and the axis (deg): 0 for a board
        lying flat.
    radius_mm:
        Distance of the board's centre from the axis (mm).
    """

    turntable: Turntable
    residual_px: float
    residual_mm: float
    per_view_px: np.ndarray
    angles_rad: np.ndarray
    encoder_angles: bool
    board_tilt_deg: float
    radius_mm: float


def _rodrigues(v: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(v, np.float64).reshape(3, 1))[0]


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return _rodrigues(np.asarray(axis, np.float64) * angle)


def _perpendicular_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    seed = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, seed)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def _initial_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis direction and a point on it from board points (views, n, 3) in the
    camera frame: each board point runs on a circle about the axis."""
    centred = points - points.mean(axis=0, keepdims=True)
    scatter = np.einsum("vni,vnj->ij", centred, centred)
    a = np.linalg.eigh(scatter)[1][:, 0]
    if a @ -points.mean(axis=(0, 1)) < 0:
        a = -a  # up is toward the cameras, which look down on the table
    e1, e2 = _perpendicular_basis(a)
    q = np.stack([points @ e1, points @ e2], axis=-1)           # (views, n, 2)
    views, n = q.shape[:2]
    # |q - c|^2 = r_j^2, linear in (c, r_j^2 - |c|^2) with c shared.
    A = np.zeros((views * n, 2 + n))
    A[:, :2] = 2 * q.reshape(-1, 2)
    A[np.arange(views * n), 2 + np.tile(np.arange(n), views)] = 1.0
    b = (q ** 2).sum(axis=-1).reshape(-1)
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    height = float((points @ a).mean())
    return a, sol[0] * e1 + sol[1] * e2 + height * a


def _signed_angle(r_rel: np.ndarray, a: np.ndarray) -> float:
    v = cv2.Rodrigues(r_rel)[0].ravel()
    return float(np.linalg.norm(v) * np.sign(v @ a)) if np.linalg.norm(v) > 0 else 0.0


def fit_turntable(detections: list[Detection], K: np.ndarray, dist: np.ndarray,
                  angles_rad: np.ndarray | None = None,
                  params: TurntableParams = TurntableParams()) -> TurntableFit:
    """Fit the rotation axis and table plane from views of a board lying on
    the turntable at several table angles, seen by one calibrated camera.

    The model: the board is rigid on the table, so its pose at view k is the
    pose at the first view turned by ``phi_k`` about the axis. Board pose,
    axis direction, a point on the axis (and the angles, when no encoder
    angles are given) are fitted to all image points at once.

    Parameters
    ----------
    detections:
        The board found in each view.
    K, dist:
        The camera's intrinsics (px) and distortion.
    angles_rad:
        (n,) encoder angle of each view (rad, counter-clockwise seen from
        above), or None to fit them.
    params:
        Board thickness and acceptance rules.

    Raises
    ------
    ValueError
        Too few views, too small a range of angles, or encoder angles that
        the board poses contradict (wrong direction or pulses per turn).
    """
    views = [d for d in detections if d is not None and len(d) >= params.min_points]
    if len(views) != len(detections):
        raise ValueError("every turntable view needs a detected board")
    if len(views) < params.min_views:
        raise ValueError(f"{len(views)} turntable views; at least {params.min_views} are needed")
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64)
    # Only the points every view shows enter the circle fit of the start values.
    shared = views[0].ids
    for d in views[1:]:
        shared = np.intersect1d(shared, d.ids)
    poses = []
    for d in views:
        ok, rv, tv = cv2.solvePnP(d.object_points, d.image_points, K, dist,
                                  flags=cv2.SOLVEPNP_IPPE)
        ok, rv, tv = cv2.solvePnP(d.object_points, d.image_points, K, dist, rv, tv,
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        poses.append((_rodrigues(rv), tv.ravel()))
    if len(shared) < 3:
        raise ValueError("the turntable views share fewer than 3 board points")
    table = _point_table(views)
    pts = np.stack([(table[shared] @ r.T) + t for r, t in poses])
    a0, c0 = _initial_axis(pts)
    free = [_signed_angle(r @ poses[0][0].T, a0) for r, _ in poses]
    free = np.unwrap(np.asarray(free))
    encoder = angles_rad is not None
    if encoder:
        enc = np.asarray(angles_rad, np.float64) - float(angles_rad[0])
        wrapped = np.angle(np.exp(1j * (free - enc)))
        if np.degrees(np.abs(wrapped).max()) > params.angle_tolerance_deg:
            raise ValueError(
                f"encoder angles disagree with the board poses by up to "
                f"{np.degrees(np.abs(wrapped).max()):.1f} deg; check the turning direction and "
                "pulses per revolution")
        phi0 = enc
    else:
        phi0 = free
    span = np.degrees(np.ptp(phi0))
    if span < params.min_span_deg:
        raise ValueError(f"the turntable views span {span:.1f} deg of rotation; at least "
                         f"{params.min_span_deg:g} deg are needed")
    e1, e2 = _perpendicular_basis(a0)
    r0, t0 = poses[0]
    x0 = np.concatenate([[0.0, 0.0], [0.0, 0.0], cv2.Rodrigues(r0)[0].ravel(), t0,
                         [] if encoder else phi0[1:]])

    def unpack(x):
        a = a0 + x[0] * e1 + x[1] * e2
        a = a / np.linalg.norm(a)
        c = c0 + x[2] * e1 + x[3] * e2
        phis = phi0 if encoder else np.concatenate([[0.0], x[10:]])
        return a, c, _rodrigues(x[4:7]), x[7:10], phis

    def model_points(x):
        a, c, rb, tb, phis = unpack(x)
        out = []
        for d, phi in zip(views, phis):
            rot = _axis_rotation(a, phi)
            out.append((d.object_points @ rb.T + tb - c) @ rot.T + c)
        return out

    def residuals(x):
        res = []
        for d, p in zip(views, model_points(x)):
            uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)
            res.append((uv.reshape(-1, 2) - d.image_points).ravel())
        return np.concatenate(res)

    from scipy.optimize import least_squares  # here: importing scipy costs a second at start-up

    sol = least_squares(residuals, x0, method="lm", x_scale="jac")
    a, c, rb, tb, phis = unpack(sol.x)
    res = residuals(sol.x).reshape(-1, 2)
    counts = np.cumsum([0] + [len(d) for d in views])
    per_view = np.array([np.sqrt(np.mean(np.sum(res[counts[i]:counts[i + 1]] ** 2, axis=1)))
                         for i in range(len(views))])
    model = model_points(sol.x)
    own = [d.object_points @ r.T + t for d, (r, t) in zip(views, poses)]
    residual_mm = float(np.sqrt(np.mean(np.concatenate(
        [np.sum((m - o) ** 2, axis=1) for m, o in zip(model, own)]))))
    all_model = np.concatenate(model)
    normal = rb[:, 2]
    tilt = float(np.degrees(np.arccos(min(1.0, abs(float(normal @ a))))))
    face = float(((all_model - c) @ a).mean())
    origin = c + a * (face - params.board_thickness_mm)
    centres = np.stack([m.mean(axis=0) - c for m in model])
    radius = float(np.linalg.norm(centres - np.outer(centres @ a, a), axis=1).mean())
    return TurntableFit(Turntable(origin, a), float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))),
                        residual_mm, per_view, np.asarray(phis, np.float64), encoder, tilt, radius)


def _point_table(views: list[Detection]) -> np.ndarray:
    """Board point (mm) by id, for every id the views hold."""
    n = max(int(d.ids.max()) for d in views) + 1
    out = np.zeros((n, 3))
    for d in views:
        out[d.ids] = d.object_points
    return out
