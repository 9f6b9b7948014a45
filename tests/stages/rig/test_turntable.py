"""The turntable fit (stages.rig.turntable): axis, plane and angles from a
board turned on the table, seen by the simulated rig from above."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stages.render.boards import (aim_pitch_deg, pitched, pixel_rays, render_board,
                                  turntable_board_poses)
from stages.render.presets import DEMO
from stages.render.rig import rig_calibration
from stages.rig.boards import detect_board, parse_board
from stages.rig.turntable import TurntableParams, fit_turntable

#: conftest's small rig (640x480 sensors, the demo rig's distortion and
#: baseline) higher over the table, tilted down to look at it.
TABLE_RIG = replace(DEMO, image_size=(640, 480), focal_px=560.0, axis_distance_mm=500.0,
                    table_below_mm=350.0)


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
