"""Board specs, detection, mono/stereo calibration, outlier rejection and the
turntable fit, against renders of the simulated rig (small, 640x480) and
OpenCV's real stereo chessboard sample."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from stages.rig.boards import BoardSpec, board_points, common_points, detect_board, parse_board
from stages.rig.stereo import (CalibrationParams, calibrate_mono, calibrate_stereo, epipolar_distances,
                               worst_outlier)
from stages.rig.turntable import TurntableParams, fit_turntable
from stages.camera import project
from stages.render.boards import (BoardLook, aim_pitch_deg, pitched, pixel_rays, render_board,
                                  stereo_board_poses, turntable_board_poses)
from stages.render.presets import DEMO
from stages.render.rig import rig_calibration

DATA = Path("/work/shared/data/opencv-stereo-chessboard")
#: A small rig: 640x480 sensors, the demo rig's distortion and baseline.
SMALL = replace(DEMO, image_size=(640, 480), focal_px=560.0)
#: The same cameras higher over the table, tilted down to look at it.
TABLE_RIG = replace(SMALL, axis_distance_mm=500.0, table_below_mm=350.0)


@pytest.fixture(scope="module")
def calib():
    return rig_calibration(SMALL)


@pytest.fixture(scope="module")
def rays(calib):
    return (pixel_rays(calib.left.K, calib.left.dist, calib.image_size),
            pixel_rays(calib.right.K, calib.right.dist, calib.image_size))


def render_pair(calib, rays, board, pose, seed):
    R, t = pose
    left = render_board(board, calib.left.K, calib.left.dist, calib.image_size, pose, seed=seed,
                        rays=rays[0])
    right = render_board(board, calib.right.K, calib.right.dist, calib.image_size,
                         (calib.R @ R, calib.R @ t + calib.T), seed=seed + 1, rays=rays[1])
    return left, right


def truth_rms(det, pose, K, dist) -> float:
    R, t = pose
    uv = project(det.object_points @ R.T + t, K, dist)
    return float(np.sqrt(np.mean(np.sum((uv - det.image_points) ** 2, axis=1))))


@pytest.fixture(scope="module")
def chess_pairs(calib, rays):
    board = parse_board("chessboard:9x6:30")
    poses = stereo_board_poses(calib, board, 8, (550.0, 800.0), seed=1)
    pairs = []
    for i, pose in enumerate(poses):
        left, right = render_pair(calib, rays, board, pose, 10 * i)
        pairs.append((detect_board(left, board), detect_board(right, board), pose))
    return board, pairs


# -- board specs ------------------------------------------------------------------------------

def test_parse_board_kinds():
    assert parse_board("chessboard:9x6:25") == BoardSpec("chessboard", 9, 6, 25.0)
    assert parse_board("circles:4x11:20").kind == "circles"
    ch = parse_board("charuco:7x5:40:30")
    assert (ch.cols, ch.rows, ch.pitch_mm, ch.marker_mm, ch.dictionary) == \
        (7, 5, 40.0, 30.0, "DICT_5X5_100")
    assert parse_board("charuco:7x5:40:30:4x4_50").dictionary == "DICT_4X4_50"
    assert parse_board(" Chessboard:9x6:2.5 ").text == "chessboard:9x6:2.5"


@pytest.mark.parametrize("text, words", [
    ("chess:9x6:25", "unknown kind"),
    ("chessboard:9x6", "expected KIND"),
    ("chessboard:9x6:-1", "positive"),
    ("chessboard:9x6:abc", "not a number"),
    ("chessboard:1x6:25", "at least"),
    ("charuco:7x5:40", "MARKER_MM"),
    ("charuco:7x5:40:45", "smaller than the square"),
    ("charuco:7x5:40:30:NOPE", "no ArUco dictionary"),
    ("circles:4x11:20:3", "only"),
])
def test_parse_board_refuses(text, words):
    with pytest.raises(ValueError, match=words):
        parse_board(text)


def test_board_points_layouts():
    np.testing.assert_allclose(board_points(BoardSpec("chessboard", 3, 2, 10.0))[:, :2],
                               [[0, 0], [10, 0], [20, 0], [0, 10], [10, 10], [20, 10]])
    # The asymmetric grid: odd rows shifted by one unit, circles 2 units apart.
    np.testing.assert_allclose(board_points(BoardSpec("circles", 2, 3, 5.0))[:, :2],
                               [[0, 0], [10, 0], [5, 5], [15, 5], [0, 10], [10, 10]])
    assert len(board_points(parse_board("charuco:7x5:40:30"))) == 24


# -- detection --------------------------------------------------------------------------------

def test_chessboard_detection_is_subpixel(calib, chess_pairs):
    board, pairs = chess_pairs
    for dl, dr, pose in pairs:
        assert dl is not None and dr is not None
        assert len(dl) == board.n_points
        assert truth_rms(dl, pose, calib.left.K, calib.left.dist) < 0.08


@pytest.mark.parametrize("spec", ["circles:4x11:20", "charuco:7x5:40:30"])
def test_circle_and_charuco_detection(calib, rays, spec):
    board = parse_board(spec)
    poses = stereo_board_poses(calib, board, 3, (550.0, 700.0), seed=4, max_tilt_deg=30)
    for i, pose in enumerate(poses):
        image = render_board(board, calib.left.K, calib.left.dist, calib.image_size, pose,
                             seed=i, rays=rays[0])
        det = detect_board(image, board)
        assert det is not None and len(det) >= 8
        assert truth_rms(det, pose, calib.left.K, calib.left.dist) < 0.15


def test_labels_follow_the_board_whatever_its_turn(calib, rays):
    """The first corner is always the board's own, also upside down."""
    board = parse_board("chessboard:9x6:30")
    poses = stereo_board_poses(calib, board, 6, (600.0, 800.0), seed=7, max_roll_deg=180)
    for i, pose in enumerate(poses):
        image = render_board(board, calib.left.K, calib.left.dist, calib.image_size, pose,
                             seed=i, rays=rays[0])
        assert truth_rms(detect_board(image, board), pose, calib.left.K, calib.left.dist) < 0.1


def test_no_board_gives_none():
    blank = np.full((480, 640), 90, np.uint8)
    assert detect_board(blank, parse_board("chessboard:9x6:30")) is None
    assert detect_board(blank, parse_board("circles:4x11:20")) is None


def test_sixteen_bit_images(calib, rays):
    board = parse_board("chessboard:9x6:30")
    pose = stereo_board_poses(calib, board, 1, (600.0, 700.0), seed=2)[0]
    image = render_board(board, calib.left.K, calib.left.dist, calib.image_size, pose,
                         look=BoardLook(bit_depth=16), rays=rays[0])
    assert image.dtype == np.uint16
    assert truth_rms(detect_board(image, board), pose, calib.left.K, calib.left.dist) < 0.08


# -- calibration ------------------------------------------------------------------------------

def test_worst_outlier_rule():
    p = CalibrationParams(reject_factor=2.0, reject_floor_px=0.25, min_views=3)
    assert worst_outlier(np.array([0.1, 0.1, 0.12, 0.5]), 4, p) == 3
    assert worst_outlier(np.array([0.1, 0.1, 0.12, 0.2]), 4, p) is None    # under the floor
    assert worst_outlier(np.array([0.1, 0.1, 0.9]), 3, p) is None          # min_views


def test_stereo_calibration_recovers_the_rig(calib, chess_pairs):
    _, pairs = chess_pairs
    res = calibrate_stereo([common_points(dl, dr) for dl, dr, _ in pairs], calib.image_size)
    assert res.used == list(range(len(pairs))) and not res.reasons
    assert res.rms_px < 0.1 and res.passed()
    assert res.epipolar_rms_px < 0.1
    np.testing.assert_allclose(res.left.K[0, 0], calib.left.K[0, 0], rtol=3e-3)
    np.testing.assert_allclose(res.left.K[:2, 2], calib.left.K[:2, 2], atol=2.0)
    np.testing.assert_allclose(res.right.K[0, 0], calib.right.K[0, 0], rtol=3e-3)
    assert abs(res.baseline_mm - calib.baseline_mm) < 0.5
    angle = np.degrees(np.arccos((np.trace(res.R @ calib.R.T) - 1) / 2))
    assert angle < 0.15


def test_outlier_view_is_rejected(calib, chess_pairs):
    _, pairs = chess_pairs
    views = [common_points(dl, dr) for dl, dr, _ in pairs]
    obj, left, right = views[3]
    shaken = left + np.random.default_rng(0).normal(0, 2.0, left.shape)
    views[3] = (obj, shaken, right)
    res = calibrate_stereo(views, calib.image_size)
    assert 3 not in res.used
    assert "outlier" in res.reasons[3]
    assert res.rms_px < 0.1


def test_missing_pairs_are_reasons_not_errors(calib, chess_pairs):
    _, pairs = chess_pairs
    views = [common_points(dl, dr) for dl, dr, _ in pairs]
    views.append((np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2))))
    res = calibrate_stereo(views, calib.image_size)
    assert res.reasons == {len(views) - 1: "board not found in both images"}


def test_too_few_views_refused(calib, chess_pairs):
    _, pairs = chess_pairs
    views = [common_points(dl, dr) for dl, dr, _ in pairs[:3]]
    with pytest.raises(ValueError, match="at least 5"):
        calibrate_stereo(views, calib.image_size)
    with pytest.raises(ValueError, match="at least"):
        calibrate_mono([v[0] for v in views], [v[1] for v in views], calib.image_size)


def test_epipolar_distance_of_exact_points_is_zero(calib):
    pts = np.array([[0.0, 0.0, 600.0], [50.0, -30.0, 700.0], [-80.0, 40.0, 900.0]])
    left = project(pts, calib.left.K, calib.left.dist)
    right = project(pts @ calib.R.T + calib.T, calib.right.K, calib.right.dist)
    d = epipolar_distances(left, right, calib.left, calib.right, calib.R, calib.T)
    assert d.max() < 1e-6
    d = epipolar_distances(left, right + [0.0, 1.0], calib.left, calib.right, calib.R, calib.T)
    assert 0.9 < d[:3].min() and d[:3].max() < 1.1


# -- the turntable ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def table_views():
    rig_cal = rig_calibration(TABLE_RIG)
    cal = pitched(rig_cal, aim_pitch_deg(rig_cal))
    board = parse_board("chessboard:9x6:25")
    angles = np.radians(np.arange(0.0, 360.0, 45.0))
    poses = turntable_board_poses(cal, board, angles, offset_mm=(30.0, 10.0), thickness_mm=2.0)
    rays = pixel_rays(cal.left.K, cal.left.dist, cal.image_size)
    dets = [detect_board(render_board(board, cal.left.K, cal.left.dist, cal.image_size, p,
                                      seed=i, rays=rays), board) for i, p in enumerate(poses)]
    return cal, angles, dets


def test_turntable_axis_and_plane(table_views):
    cal, angles, dets = table_views
    assert all(d is not None for d in dets)
    fit = fit_turntable(dets, cal.left.K, cal.left.dist, angles,
                        TurntableParams(board_thickness_mm=2.0))
    axis_err = np.degrees(np.arccos(min(1.0, fit.turntable.axis @ cal.turntable.axis)))
    assert axis_err < 0.05
    assert np.linalg.norm(fit.turntable.origin - cal.turntable.origin) < 0.2
    assert fit.residual_px < 0.1 and fit.residual_mm < 0.2
    assert fit.board_tilt_deg < 0.05
    assert abs(fit.radius_mm - np.hypot(30.0, 10.0)) < 0.2
    np.testing.assert_allclose(fit.angles_rad, angles)


def test_turntable_angles_fitted_without_encoder(table_views):
    cal, angles, dets = table_views
    fit = fit_turntable(dets, cal.left.K, cal.left.dist, None,
                        TurntableParams(board_thickness_mm=2.0))
    assert not fit.encoder_angles
    np.testing.assert_allclose(np.degrees(fit.angles_rad), np.degrees(angles), atol=0.05)
    assert np.linalg.norm(fit.turntable.origin - cal.turntable.origin) < 0.2


def test_turntable_refuses_wrong_direction_and_small_span(table_views):
    cal, angles, dets = table_views
    with pytest.raises(ValueError, match="direction"):
        fit_turntable(dets, cal.left.K, cal.left.dist, -angles)
    with pytest.raises(ValueError, match="span"):
        fit_turntable(dets[:1] * 3, cal.left.K, cal.left.dist, None,
                      TurntableParams(min_views=3))
    with pytest.raises(ValueError, match="at least 3"):
        fit_turntable(dets[:2], cal.left.K, cal.left.dist, angles[:2])


# -- real data --------------------------------------------------------------------------------

@pytest.mark.skipif(not DATA.is_dir(), reason="OpenCV's stereo sample is not at hand")
def test_opencv_stereo_sample():
    board = parse_board("chessboard:9x6:1")
    views = []
    for n in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14):
        dl = detect_board(cv2.imread(str(DATA / f"left{n:02d}.jpg"), cv2.IMREAD_GRAYSCALE), board)
        dr = detect_board(cv2.imread(str(DATA / f"right{n:02d}.jpg"), cv2.IMREAD_GRAYSCALE), board)
        assert dl is not None and dr is not None
        views.append(common_points(dl, dr))
    res = calibrate_stereo(views, (640, 480))
    # OpenCV's sample reaches about 0.6 px with fixed 11 px refinement windows and
    # shared focal lengths; per-camera models and board-sized windows do better.
    assert res.rms_px < 0.5
    assert abs(res.baseline_mm - 3.3) < 0.1
    assert res.mono_left.rms_px < 0.45 and res.mono_right.rms_px < 0.5
    assert len(res.used) >= 11
    assert res.epipolar_rms_px < 0.5
