"""Mono and stereo calibration of the rig from detected boards.

Mono calibration with rejection of outlier views, then the stereo pair's
relative pose and its epipolar error. Conventions are OpenCV's (pinhole
``K``, distortion ``k1 k2 p1 p2 [k3 [k4 k5 k6]]``, ``X_right = R @ X_left +
T``); lengths in mm, image coordinates in px.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from schemas.calibration import Camera, StereoCalibration, Turntable

#: The thesis's limit on the calibration's reprojection error (L1029), px.
THESIS_MAX_RMS_PX = 0.5

# -- calibration ------------------------------------------------------------------------------

@dataclass(frozen=True)
class CalibrationParams:
    """How the cameras are calibrated and which views are dropped.

    Attributes
    ----------
    dist_coeffs:
        Distortion model: 4 (``k1 k2 p1 p2``), 5 (``... k3``) or 8 (rational).
    max_rms_px:
        The verdict's limit on the final reprojection error (px); the
        thesis's 0.5 px by default.
    reject_factor:
        A view whose RMS exceeds this many times the median view RMS ...
    reject_floor_px:
        ... and this floor (px) is an outlier and dropped, worst first.
    min_views:
        Views never dropped below this number.
    min_points:
        Fewest points a view must have to be used.
    refine_jointly:
        After the stereo extrinsics are found with fixed intrinsics, refine
        intrinsics and extrinsics together.
    iterations, epsilon:
        Levenberg-Marquardt stopping rule of OpenCV's solvers.
    undistort_iterations, undistort_epsilon_px:
        Stopping rule of point undistortion (epipolar error).
    """

    dist_coeffs: int = 5
    max_rms_px: float = THESIS_MAX_RMS_PX
    reject_factor: float = 2.0
    reject_floor_px: float = 0.25
    min_views: int = 5
    min_points: int = 6
    refine_jointly: bool = True
    iterations: int = 100
    epsilon: float = 1e-9
    undistort_iterations: int = 50
    undistort_epsilon_px: float = 1e-9


def _flags(params: CalibrationParams) -> int:
    if params.dist_coeffs == 4:
        return cv2.CALIB_FIX_K3
    if params.dist_coeffs == 5:
        return 0
    if params.dist_coeffs == 8:
        return cv2.CALIB_RATIONAL_MODEL
    raise ValueError(f"dist_coeffs must be 4, 5 or 8, got {params.dist_coeffs}")


def _criteria(params: CalibrationParams) -> tuple:
    return (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon)


def _dist_out(dist: np.ndarray, params: CalibrationParams) -> np.ndarray:
    d = np.asarray(dist, np.float64).ravel()
    n = 4 if params.dist_coeffs == 4 else params.dist_coeffs
    return d[:n] if d.size >= n else np.pad(d, (0, n - d.size))


def worst_outlier(errors: np.ndarray, n_used: int, params: CalibrationParams) -> int | None:
    """The position of the view to drop next, or None.

    Parameters
    ----------
    errors:
        (n,) RMS reprojection error of each used view (px).
    n_used:
        Views in use.
    params:
        ``reject_factor``, ``reject_floor_px`` and ``min_views``.
    """
    if n_used <= params.min_views or len(errors) == 0:
        return None
    worst = int(np.argmax(errors))
    limit = max(params.reject_factor * float(np.median(errors)), params.reject_floor_px)
    return worst if errors[worst] > limit else None


@dataclass(eq=False)
class MonoCalibration:
    """One camera's calibration from board views.

    Attributes
    ----------
    K, dist:
        Intrinsics (px) and distortion (OpenCV order).
    rms_px:
        RMS reprojection error over all points of the used views (px).
    used:
        Indices (into the views given) of the views kept.
    per_view_px:
        (len(used),) RMS of each kept view (px).
    rejected:
        (index, RMS px at the time it was dropped) of each dropped view.
    rvecs, tvecs:
        Board poses of the used views (Rodrigues, mm).
    """

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    used: list[int]
    per_view_px: np.ndarray
    rejected: list[tuple[int, float]]
    rvecs: list[np.ndarray] = field(default_factory=list)
    tvecs: list[np.ndarray] = field(default_factory=list)


def calibrate_mono(object_points: list[np.ndarray], image_points: list[np.ndarray],
                   image_size: tuple[int, int],
                   params: CalibrationParams = CalibrationParams()) -> MonoCalibration:
    """Calibrate one camera, dropping outlier views one at a time.

    Parameters
    ----------
    object_points:
        Per view, (n_i, 3) board points (mm).
    image_points:
        Per view, (n_i, 2) detected points (px).
    image_size:
        (width, height) px.
    params:
        Distortion model and rejection rule.

    Raises
    ------
    ValueError
        Fewer than ``min_views`` views with ``min_points`` points each.
    """
    usable = [i for i, p in enumerate(image_points) if len(p) >= params.min_points]
    if len(usable) < params.min_views:
        raise ValueError(f"{len(usable)} usable board views; at least {params.min_views} are needed")
    used, rejected = list(usable), []
    while True:
        obj = [np.asarray(object_points[i], np.float32).reshape(-1, 1, 3) for i in used]
        img = [np.asarray(image_points[i], np.float32).reshape(-1, 1, 2) for i in used]
        rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
            obj, img, tuple(image_size), None, None, flags=_flags(params),
            criteria=_criteria(params))
        per_view = np.asarray(per_view, np.float64).ravel()
        drop = worst_outlier(per_view, len(used), params)
        if drop is None:
            return MonoCalibration(np.asarray(K, np.float64), _dist_out(dist, params), float(rms),
                                   used, per_view, rejected, list(rvecs), list(tvecs))
        rejected.append((used[drop], float(per_view[drop])))
        del used[drop]


@dataclass(eq=False)
class StereoResult:
    """A stereo calibration from board views of both cameras.

    Attributes
    ----------
    left, right:
        The cameras' intrinsics after the stereo fit.
    R, T:
        ``X_right = R @ X_left + T`` (T in mm).
    rms_px:
        RMS reprojection error over both cameras and all used views (px).
    used:
        Indices (into the pairs given) of the pairs kept.
    per_view_px:
        (len(used), 2) RMS of each kept pair, left and right (px).
    rejected:
        (index, RMS px) of each dropped pair, with the reason in ``reasons``.
    reasons:
        Pair index -> why it was not used.
    epipolar_rms_px, epipolar_mean_px:
        Distance of undistorted points to their conjugate epipolar lines,
        both ways, over the kept pairs (px).
    mono_left, mono_right:
        The mono calibrations the stereo fit started from.
    """

    left: Camera
    right: Camera
    R: np.ndarray
    T: np.ndarray
    rms_px: float
    used: list[int]
    per_view_px: np.ndarray
    rejected: list[tuple[int, float]]
    reasons: dict[int, str]
    epipolar_rms_px: float
    epipolar_mean_px: float
    mono_left: MonoCalibration
    mono_right: MonoCalibration

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))

    def passed(self, max_rms_px: float = THESIS_MAX_RMS_PX) -> bool:
        """The verdict: the final RMS within the limit (px)."""
        return self.rms_px <= max_rms_px


def undistort(points: np.ndarray, camera: Camera,
              params: CalibrationParams = CalibrationParams()) -> np.ndarray:
    """Distorted pixels (n, 2) -> ideal pinhole pixels (n, 2) of the same ``K``."""
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, params.undistort_iterations,
            params.undistort_epsilon_px)
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, camera.K, camera.dist, None, camera.K, criteria=crit)
    return out.reshape(-1, 2)


def epipolar_distances(left_points: np.ndarray, right_points: np.ndarray, left: Camera,
                       right: Camera, R: np.ndarray, T: np.ndarray,
                       params: CalibrationParams = CalibrationParams()) -> np.ndarray:
    """Symmetric epipolar distances of conjugate points (px).

    Returns
    -------
    numpy.ndarray
        (2 n,): each right point's distance to the epipolar line of its left
        point, then each left point's to that of its right point, measured
        in the undistorted images.
    """
    xl = undistort(left_points, left, params)
    xr = undistort(right_points, right, params)
    tx = np.array([[0, -T[2], T[1]], [T[2], 0, -T[0]], [-T[1], T[0], 0]])
    F = np.linalg.inv(right.K).T @ tx @ R @ np.linalg.inv(left.K)
    hl = np.column_stack([xl, np.ones(len(xl))])
    hr = np.column_stack([xr, np.ones(len(xr))])
    lines_r = hl @ F.T
    lines_l = hr @ F
    alg = np.abs(np.sum(hr * lines_r, axis=1))
    return np.concatenate([alg / np.hypot(lines_r[:, 0], lines_r[:, 1]),
                           alg / np.hypot(lines_l[:, 0], lines_l[:, 1])])


def calibrate_stereo(pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                     image_size: tuple[int, int],
                     params: CalibrationParams = CalibrationParams(),
                     left_views: list[tuple[np.ndarray, np.ndarray]] | None = None,
                     right_views: list[tuple[np.ndarray, np.ndarray]] | None = None) -> StereoResult:
    """Mono calibration of each camera, then the stereo pose, then (optionally)
    a joint refinement; outlier pairs are dropped at each step.

    Parameters
    ----------
    pairs:
        Per pair, ``(object_points (n, 3) mm, left (n, 2) px, right (n, 2) px)``
        of the points both cameras saw (``common_points``). An empty entry
        (n = 0) stands for a pair the board was not found in.
    image_size:
        (width, height) px, the same for both cameras.
    params:
        Model and rejection rule.
    left_views, right_views:
        Extra single-camera views ``(object_points, image_points)`` for the
        mono calibrations (boards seen by one camera only); by default the
        pairs' own views.

    Raises
    ------
    ValueError
        Too few usable pairs.
    """
    reasons: dict[int, str] = {}
    good = []
    for i, (obj, _, _) in enumerate(pairs):
        if len(obj) < params.min_points:
            reasons[i] = "board not found in both images" if len(obj) == 0 else \
                f"only {len(obj)} points seen by both cameras"
        else:
            good.append(i)
    if len(good) < params.min_views:
        raise ValueError(f"{len(good)} usable board pairs; at least {params.min_views} are needed")
    lv = [(pairs[i][0], pairs[i][1]) for i in good] + list(left_views or [])
    rv = [(pairs[i][0], pairs[i][2]) for i in good] + list(right_views or [])
    mono_l = calibrate_mono([v[0] for v in lv], [v[1] for v in lv], image_size, params)
    mono_r = calibrate_mono([v[0] for v in rv], [v[1] for v in rv], image_size, params)
    for m, side in ((mono_l, "left"), (mono_r, "right")):
        for pos, rms in m.rejected:
            if pos < len(good):
                reasons.setdefault(good[pos], f"outlier in the {side} mono calibration "
                                              f"({rms:.3f} px)")
    used = [i for i in good if i not in reasons]
    if len(used) < params.min_views:
        raise ValueError(f"{len(used)} board pairs left after rejecting outliers; "
                         f"at least {params.min_views} are needed")
    rejected: list[tuple[int, float]] = []
    crit = _criteria(params)
    flags_base = _flags(params)

    def solve(ids: list[int], k1, d1, k2, d2, joint: bool):
        obj = [np.asarray(pairs[i][0], np.float32).reshape(-1, 1, 3) for i in ids]
        il = [np.asarray(pairs[i][1], np.float32).reshape(-1, 1, 2) for i in ids]
        ir = [np.asarray(pairs[i][2], np.float32).reshape(-1, 1, 2) for i in ids]
        flags = flags_base | (cv2.CALIB_USE_INTRINSIC_GUESS if joint else cv2.CALIB_FIX_INTRINSIC)
        out = cv2.stereoCalibrateExtended(obj, il, ir, k1.copy(), d1.copy(), k2.copy(), d2.copy(),
                                          tuple(image_size), None, None, flags=flags,
                                          criteria=crit)
        rms, k1, d1, k2, d2, R, T = out[:7]
        per_view = np.asarray(out[-1], np.float64).reshape(len(ids), 2)
        return float(rms), k1, d1, k2, d2, R, np.asarray(T, np.float64).ravel(), per_view

    k1, d1, k2, d2 = mono_l.K, mono_l.dist, mono_r.K, mono_r.dist
    for joint in ((False, True) if params.refine_jointly else (False,)):
        while True:
            rms, nk1, nd1, nk2, nd2, R, T, per_view = solve(used, k1, d1, k2, d2, joint)
            pair_rms = np.sqrt((per_view ** 2).mean(axis=1))
            drop = worst_outlier(pair_rms, len(used), params)
            if drop is None:
                break
            rejected.append((used[drop], float(pair_rms[drop])))
            reasons[used[drop]] = f"outlier in the stereo calibration ({pair_rms[drop]:.3f} px)"
            del used[drop]
        k1, d1, k2, d2 = nk1, nd1, nk2, nd2
    left = Camera(np.asarray(k1, np.float64), _dist_out(d1, params))
    right = Camera(np.asarray(k2, np.float64), _dist_out(d2, params))
    R = np.asarray(R, np.float64)
    d = epipolar_distances(np.concatenate([pairs[i][1] for i in used]),
                           np.concatenate([pairs[i][2] for i in used]), left, right, R, T, params)
    return StereoResult(left, right, R, T, rms, list(used), per_view, rejected, reasons,
                        float(np.sqrt(np.mean(d ** 2))), float(np.mean(d)), mono_l, mono_r)


def stereo_calibration(result: StereoResult, image_size: tuple[int, int],
                       turntable: Turntable, extra: dict | None = None) -> StereoCalibration:
    """The ``stereolaser.calibration/1`` object of a stereo result and a turntable."""
    return StereoCalibration(tuple(int(v) for v in image_size), result.left, result.right,
                             result.R, result.T, turntable, float(result.rms_px), dict(extra or {}))
