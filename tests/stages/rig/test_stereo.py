"""Mono and stereo calibration with outlier rejection (stages.rig.stereo),
on chessboard pairs of the simulated rig and OpenCV's real stereo
chessboard sample."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from stages.camera import project
from stages.rig.boards import common_points, detect_board, parse_board
from stages.rig.stereo import (CalibrationParams, calibrate_mono, calibrate_stereo,
                               epipolar_distances, worst_outlier)

DATA = Path("/work/shared/data/opencv-stereo-chessboard")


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
