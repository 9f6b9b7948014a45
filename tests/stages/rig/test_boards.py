"""Board specs and detection (stages.rig.boards), against renders of the
simulated rig (small, 640x480): sub-pixel corners, circles and ChArUco,
labels whatever the board's turn, 16-bit images."""
from __future__ import annotations

import numpy as np
import pytest

from stages.camera import project
from stages.render.boards import BoardLook, render_board, stereo_board_poses
from stages.rig.boards import BoardSpec, board_points, detect_board, parse_board


def truth_rms(det, pose, K, dist) -> float:
    R, t = pose
    uv = project(det.object_points @ R.T + t, K, dist)
    return float(np.sqrt(np.mean(np.sum((uv - det.image_points) ** 2, axis=1))))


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
