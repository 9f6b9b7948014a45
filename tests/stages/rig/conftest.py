"""What the rig's tests share: a small simulated rig (640x480), its pixel
rays, and chessboard pairs rendered and detected from eight stereo poses."""
from __future__ import annotations

from dataclasses import replace

import pytest

from stages.render.boards import pixel_rays, render_board, stereo_board_poses
from stages.render.presets import DEMO
from stages.render.rig import rig_calibration
from stages.rig.boards import detect_board, parse_board

#: A small rig: 640x480 sensors, the demo rig's distortion and baseline.
SMALL = replace(DEMO, image_size=(640, 480), focal_px=560.0)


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


@pytest.fixture(scope="module")
def chess_pairs(calib, rays):
    board = parse_board("chessboard:9x6:30")
    poses = stereo_board_poses(calib, board, 8, (550.0, 800.0), seed=1)
    pairs = []
    for i, pose in enumerate(poses):
        left, right = render_pair(calib, rays, board, pose, 10 * i)
        pairs.append((detect_board(left, board), detect_board(right, board), pose))
    return board, pairs
