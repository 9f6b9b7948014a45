"""Point rectification of the simulated demo rig and the resampling of a
rectified polyline at integer rows."""
from __future__ import annotations

import numpy as np
import pytest

from stages.camera import project
from stages.frame.detect import flags as F
from stages.geometry import turntable_frame, world_to_camera
from stages.frame.rectify import rectified_rows, rectify_points, stereo_rectification
from stages.render.presets import preset
from stages.render.rig import rig_calibration

#: Stored-image windows of a scan (px on the full sensor), as the demo's renderer places them.
WINDOWS = {"left": (615, 0), "right": (272, 0)}


@pytest.fixture(scope="module")
def calib():
    return rig_calibration(preset("demo"))


@pytest.fixture(scope="module", params=[WINDOWS, {"left": (0, 0), "right": (0, 0)}],
                ids=["windowed", "full-sensor"])
def rect(request, calib):
    return stereo_rectification(calib, request.param)


def drum_points(calib) -> np.ndarray:
    """Points (n, 3) in the left camera frame (mm) over the drum's near side,
    all of which both cameras see."""
    rho, phi, z = np.meshgrid(np.linspace(235.0, 260.0, 3), np.linspace(-0.25, 0.25, 7),
                              np.linspace(-5.0, 255.0, 9), indexing="ij")
    p = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1).reshape(-1, 3)
    return world_to_camera(p, *turntable_frame(calib))


def stored(uv: np.ndarray, rect, camera: str) -> tuple[np.ndarray, np.ndarray]:
    x0, y0 = rect.windows[camera]
    return uv[:, 0] - x0, uv[:, 1] - y0


def test_rectification_of_the_rig(rect, calib):
    assert rect.rows == calib.image_size[1]
    np.testing.assert_allclose(rect.baseline_mm, np.linalg.norm(calib.T), rtol=1e-9)
    # Zero disparity at infinity: the same principal point and focal length.
    np.testing.assert_allclose(rect.P1[:, :3], rect.P2[:, :3], atol=1e-9)


def test_a_point_lands_on_the_same_rectified_row_in_both_cameras(rect, calib):
    x_left = drum_points(calib)
    x_right = x_left @ calib.R.T + calib.T
    uv_l = project(x_left, calib.left.K, calib.left.dist)
    uv_r = project(x_right, calib.right.K, calib.right.dist)
    w, h = calib.image_size
    inside = np.all((uv_l >= 0) & (uv_l < [w, h]) & (uv_r >= 0) & (uv_r < [w, h]), axis=1)
    assert inside.mean() > 0.9
    ul, vl = rectify_points(rect, "left", *stored(uv_l[inside], rect, "left"))
    ur, vr = rectify_points(rect, "right", *stored(uv_r[inside], rect, "right"))
    assert np.abs(vl - vr).max() < 1e-3
    assert np.all(ul - ur > 0)
    # And where the rectified pinhole projects the point, to far below that.
    xr = x_left[inside] @ rect.R1.T
    img = xr @ rect.P1[:, :3].T
    np.testing.assert_allclose(ul, img[:, 0] / img[:, 2], atol=1e-6)
    np.testing.assert_allclose(vl, img[:, 1] / img[:, 2], atol=1e-6)
    # The rectified disparity is f B / Z.
    np.testing.assert_allclose(ul - ur, rect.focal_px * rect.baseline_mm / xr[:, 2], atol=1e-5)


def test_nan_columns_stay_nan(rect):
    cols = np.array([10.0, np.nan, 30.0])
    rows = np.array([100.0, 101.0, 102.0])
    u, v = rectify_points(rect, "left", cols, rows)
    assert np.isnan(u[1]) and np.isnan(v[1])
    assert np.all(np.isfinite(u[[0, 2]])) and np.all(np.isfinite(v[[0, 2]]))
    u, v = rectify_points(rect, "right", np.full(3, np.nan), rows)
    assert np.all(np.isnan(u)) and np.all(np.isnan(v))


# -- rectified_rows -----------------------------------------------------------------------------
N_ROWS = 80


def polyline(n: int = 60, scale: float = 0.97, offset: float = 3.3):
    """A straight rectified polyline: stored row i at rectified v = offset +
    scale i (rows a little closer than one apart, as rectification makes
    them), column u = 100 + 0.4 v."""
    v = offset + scale * np.arange(n, dtype=np.float64)
    u = 100.0 + 0.4 * v
    return u, v, np.zeros(n, np.uint16)


def line_u(t):
    return 100.0 + 0.4 * np.asarray(t, float)


def test_rectified_rows_interpolate_a_straight_line_exactly():
    u, v, flags = polyline()
    out_u, out_f = rectified_rows(u, v, flags, N_ROWS)
    t = np.arange(N_ROWS)
    inside = (t >= v[0]) & (t <= v[-1])
    assert np.all(np.isfinite(out_u[inside]))
    assert np.all(np.isnan(out_u[~inside]))
    np.testing.assert_allclose(out_u[inside], line_u(t[inside]), atol=1e-9)
    assert np.all(out_f == 0)


def test_rectified_rows_accept_unsorted_rows():
    # A rectification that turns row order around (v decreasing with i).
    u, v, flags = polyline(scale=-0.97, offset=70.3)
    out_u, _ = rectified_rows(u, v, flags, N_ROWS)
    t = np.arange(N_ROWS)
    inside = (t >= v.min()) & (t <= v.max())
    np.testing.assert_allclose(out_u[inside], line_u(t[inside]), atol=1e-9)
    assert np.all(np.isnan(out_u[~inside]))


def test_rectified_rows_leave_a_gap_across_missing_rows():
    u, v, flags = polyline()
    u[20:23] = np.nan                  # three stored rows without a line
    flags[20:23] = F.HOLE
    out_u, out_f = rectified_rows(u, v, flags, N_ROWS)
    t = np.arange(N_ROWS)
    gap = (t > v[19]) & (t < v[23])
    assert gap.sum() >= 3
    assert np.all(np.isnan(out_u[gap]))
    # A gap row carries the flags of its nearest stored row.
    nearest = np.abs(t[gap][:, None] - v[None, :]).argmin(axis=1)
    np.testing.assert_array_equal(out_f[gap] & F.HOLE, np.where(np.isin(nearest, [20, 21, 22]), F.HOLE, 0))
    assert np.any(out_f[gap] & F.HOLE)
    ok = (t >= v[0]) & (t <= v[-1]) & ~gap
    np.testing.assert_allclose(out_u[ok], line_u(t[ok]), atol=1e-9)
    assert np.all(out_f[ok] == 0)


@pytest.mark.parametrize("step, gap_expected", [(5.0, True), (1.6, True), (1.0, False)])
def test_rectified_rows_do_not_bridge_a_jump(step, gap_expected):
    u, v, flags = polyline()
    u[30:] += step                     # a height jump between stored rows 29 and 30
    out_u, _ = rectified_rows(u, v, flags, N_ROWS, max_step_px=1.5)
    t = np.arange(N_ROWS)
    across = (t > v[29]) & (t < v[30])
    assert across.sum() == 1
    if gap_expected:
        assert np.all(np.isnan(out_u[across]))
    else:
        tt = t[across]
        frac = (tt - v[29]) / (v[30] - v[29])
        np.testing.assert_allclose(out_u[across], line_u(tt) + frac * step, atol=1e-9)
    before = (t >= v[0]) & (t <= v[29])
    after = (t >= v[30]) & (t <= v[-1])
    np.testing.assert_allclose(out_u[before], line_u(t[before]), atol=1e-9)
    np.testing.assert_allclose(out_u[after], line_u(t[after]) + step, atol=1e-9)


def test_rectified_rows_carry_the_flags_of_the_bracketing_rows():
    u, v, flags = polyline()
    flags[40] = F.LOW_CONTRAST
    out_u, out_f = rectified_rows(u, v, flags, N_ROWS)
    t = np.arange(N_ROWS)
    touched = ((t > v[39]) & (t < v[41])) & np.isfinite(out_u)
    assert touched.any()
    assert np.all(out_f[touched] & F.LOW_CONTRAST)
    far = (np.abs(t - v[40]) > 2) & np.isfinite(out_u)
    assert np.all(out_f[far] == 0)


def test_rectified_rows_with_fewer_than_two_points():
    u = np.full(10, np.nan)
    u[4] = 50.0
    flags = np.full(10, F.HOLE, np.uint16)
    flags[4] = 0
    out_u, out_f = rectified_rows(u, np.arange(10.0), flags, 12)
    assert np.all(np.isnan(out_u))
    assert np.all(out_f == F.HOLE)
