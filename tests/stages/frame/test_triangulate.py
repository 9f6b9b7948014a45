"""Stereo and laser-plane triangulation on the demo rig, and the robust plane fit."""
from __future__ import annotations

import numpy as np
import pytest

from stages.camera import project
from stages.geometry import turntable_frame, world_to_camera
from stages.frame.laserplane import fit_plane, plane_normal, plane_residual
from stages.frame.rectify import rectified_rows, rectify_points, stereo_rectification
from stages.render.presets import preset
from stages.render.rig import rig_calibration
from stages.frame.triangulate import ray_plane_points, stereo_points, to_world

WINDOWS = {"left": (615, 0), "right": (272, 0)}


@pytest.fixture(scope="module")
def rig():
    calib = rig_calibration(preset("demo"))
    return calib, stereo_rectification(calib, WINDOWS), turntable_frame(calib)


def rectified_projection(rect, x_rect: np.ndarray, P: np.ndarray) -> np.ndarray:
    h = np.concatenate([x_rect, np.ones((x_rect.shape[0], 1))], axis=1) @ P.T
    return h[:, :2] / h[:, 2:3]


def known_points(rect, world, n_rows: int):
    """Turntable-frame points (mm) on and near the drum, one per rectified row
    (each moved along the rectified y so that it projects exactly onto its
    integer row), with their exact rectified columns in both cameras."""
    r_cw, t_cw = world
    rows = np.arange(100, n_rows - 100, 37)
    z_world = np.linspace(5.0, 245.0, rows.size)
    rho = 247.5 + 3.0 * np.sin(np.arange(rows.size))
    phi = np.linspace(-0.05, 0.05, rows.size)
    p0 = np.stack([rho * np.cos(phi), rho * np.sin(phi), z_world], axis=-1)
    x_rect = world_to_camera(p0, r_cw, t_cw) @ rect.R1.T
    f, cy = rect.P1[1, 1], rect.P1[1, 2]
    x_rect[:, 1] = (rows - cy) * x_rect[:, 2] / f
    truth = to_world(rect, x_rect, r_cw, t_cw)
    u_l = np.full(n_rows, np.nan)
    u_r = np.full(n_rows, np.nan)
    uv_l = rectified_projection(rect, x_rect, rect.P1)
    uv_r = rectified_projection(rect, x_rect, rect.P2)
    np.testing.assert_allclose(uv_l[:, 1], rows, atol=1e-9)
    np.testing.assert_allclose(uv_r[:, 1], rows, atol=1e-9)
    u_l[rows], u_r[rows] = uv_l[:, 0], uv_r[:, 0]
    return rows, x_rect, truth, u_l, u_r


def test_stereo_points_recover_a_known_point(rig):
    calib, rect, world = rig
    rows, x_rect, truth, u_l, u_r = known_points(rect, world, rect.rows)
    xyz = stereo_points(rect, u_l, u_r)
    assert xyz.shape == (rect.rows, 3)
    np.testing.assert_allclose(xyz[rows], x_rect, atol=1e-6)
    others = np.setdiff1d(np.arange(rect.rows), rows)
    assert np.all(np.isnan(xyz[others]))
    p = to_world(rect, xyz, *world)
    assert np.abs(p[rows] - truth).max() < 1e-6


def test_stereo_points_refuse_non_positive_disparity(rig):
    _, rect, _ = rig
    u_l = np.array([500.0, 500.0, 500.0, np.nan])
    u_r = np.array([400.0, 500.0, 600.0, 400.0])
    xyz = stereo_points(rect, u_l, u_r)
    assert np.all(np.isfinite(xyz[0]))
    assert np.all(np.isnan(xyz[1:]))


def test_to_world_inverts_the_contract_frames(rig):
    calib, rect, world = rig
    p = np.array([[247.5, 0.0, 125.0], [250.0, 10.0, 3.0]])
    x_rect = world_to_camera(p, *world) @ rect.R1.T
    np.testing.assert_allclose(to_world(rect, x_rect, *world), p, atol=1e-9)


def test_the_whole_chain_from_raw_pixels(rig):
    """Raw distorted projections -> rectify_points -> rectified_rows ->
    stereo_points -> to_world: a straight vertical segment of the laser sheet
    on the drum (turntable x = 247.5 mm, y = 0) comes back exactly (a straight
    line stays straight in the rectified pinhole images, so resampling it
    linearly at integer rows is exact)."""
    calib, rect, world = rig
    r_cw, t_cw = world
    z = np.linspace(20.0, 230.0, 4000)
    p = np.stack([np.full_like(z, 247.5), np.zeros_like(z), z], axis=-1)
    x_left = world_to_camera(p, r_cw, t_cw)
    x_right = x_left @ calib.R.T + calib.T
    u = {}
    for camera, x, cam in (("left", x_left, calib.left), ("right", x_right, calib.right)):
        uv = project(x, cam.K, cam.dist)
        x0, y0 = rect.windows[camera]
        ur, vr = rectify_points(rect, camera, uv[:, 0] - x0, uv[:, 1] - y0)
        # Dense samples stand in for the stored rows: many per rectified row.
        u[camera], _ = rectified_rows(ur, vr, np.zeros(z.size, np.uint16), rect.rows, max_step_px=1.5)
    xyz = to_world(rect, stereo_points(rect, u["left"], u["right"]), r_cw, t_cw)
    ok = np.isfinite(xyz[:, 0])
    assert ok.sum() > 300
    np.testing.assert_allclose(xyz[ok, 0], 247.5, atol=1e-6)
    np.testing.assert_allclose(xyz[ok, 1], 0.0, atol=1e-6)


def test_ray_plane_points_recover_the_point_from_each_camera(rig):
    _, rect, world = rig
    rows, x_rect, _, u_l, u_r = known_points(rect, world, rect.rows)
    rng = np.random.default_rng(3)
    for row, x in zip(rows, x_rect):
        normal = rng.normal(size=3)
        normal[2] = 0.2 * abs(normal[2])        # planes the rays cross well
        normal /= np.linalg.norm(normal)
        plane = (normal, float(normal @ x))
        for camera, u in (("left", u_l), ("right", u_r)):
            got = ray_plane_points(rect, camera, u, plane)
            np.testing.assert_allclose(got[row], x, atol=1e-6, err_msg=camera)


def test_ray_plane_points_on_the_laser_sheet(rig):
    """The simulated sheet is the turntable's y = 0 plane; from either camera
    alone the rays meet it where the stereo point is."""
    _, rect, world = rig
    r_cw, t_cw = world
    rows, x_rect, truth, u_l, u_r = known_points(rect, world, rect.rows)
    # Move the points onto the sheet: intersect each left ray with y = 0.
    n_w = np.array([0.0, 1.0, 0.0])
    n_rect = rect.R1 @ r_cw @ n_w            # normal in the rectified left frame
    d_rect = float(n_rect @ (rect.R1 @ t_cw))
    plane = (n_rect, d_rect)
    from_left = ray_plane_points(rect, "left", u_l, plane)
    on_sheet = from_left[rows]
    np.testing.assert_allclose(plane_residual(on_sheet, plane), 0.0, atol=1e-9)
    np.testing.assert_allclose(to_world(rect, on_sheet, r_cw, t_cw)[:, 1], 0.0, atol=1e-9)
    # The right camera's view of those points, through the same plane.
    u_r2 = np.full(rect.rows, np.nan)
    u_r2[rows] = rectified_projection(rect, on_sheet, rect.P2)[:, 0]
    np.testing.assert_allclose(ray_plane_points(rect, "right", u_r2, plane)[rows], on_sheet, atol=1e-6)
    np.testing.assert_allclose(stereo_points(rect, u_l, u_r2)[rows], on_sheet, atol=1e-6)


# -- fit_plane ----------------------------------------------------------------------------------
def noisy_plane(n=600, outlier_fraction=0.1, noise_mm=0.02, seed=0):
    rng = np.random.default_rng(seed)
    normal = np.array([0.8, 0.1, -0.59])
    normal /= np.linalg.norm(normal)
    dist = 120.0
    # Points over a sheet-sized patch: 40 mm x 250 mm.
    e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    a = rng.uniform(-20, 20, n)
    b = rng.uniform(-125, 125, n)
    pts = dist * normal + a[:, None] * e1 + b[:, None] * e2 + rng.normal(0, noise_mm, n)[:, None] * normal
    out = rng.choice(n, int(outlier_fraction * n), replace=False)
    pts[out] += rng.uniform(2.0, 15.0, out.size)[:, None] * rng.choice([-1, 1], out.size)[:, None] * normal
    return pts, normal, dist, out


def _plain_fit(pts):
    c = pts.mean(axis=0)
    return np.linalg.svd(pts - c)[2][2]


def test_fit_plane_recovers_a_plane_through_outliers():
    pts, normal, dist, out = noisy_plane()
    # The construction: the outliers would tilt a plain least-squares plane.
    assert np.degrees(np.arccos(abs(_plain_fit(pts) @ normal))) > 0.1
    pts[5] = np.nan                                   # non-finite points are ignored
    fit = fit_plane(pts)
    assert fit is not None
    n, d = fit
    if n @ normal < 0:
        n, d = -n, -d
    assert np.linalg.norm(n) == pytest.approx(1.0)
    # 0.02 mm noise over a 40 mm x 250 mm patch: about 0.004 deg (1 sigma).
    angle = np.degrees(np.arccos(min(1.0, n @ normal)))
    assert angle < 0.03, angle
    assert abs(d - dist) < 0.01
    resid = np.abs(plane_residual(np.delete(pts, np.append(out, 5), axis=0), (n, d)))
    assert resid.max() < 6 * 0.02


def test_the_plane_normal_is_the_svds_with_a_fixed_sign():
    # Random sheets at random attitudes, noise and extents: the scatter
    # matrix's smallest eigenvector is the SVD's normal to rounding, and its
    # sign does not depend on which way the points (or the SVD) face.
    rng = np.random.default_rng(11)
    for _ in range(50):
        normal = rng.standard_normal(3)
        normal /= np.linalg.norm(normal)
        e1 = np.cross(normal, rng.standard_normal(3))
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1)
        n = int(rng.integers(20, 3000))
        ext = rng.uniform(1, 300, 2)
        pts = (rng.uniform(-1, 1, (n, 1)) * ext[0] * e1 + rng.uniform(-1, 1, (n, 1)) * ext[1] * e2
               + rng.normal(0, rng.uniform(1e-4, 0.1), (n, 1)) * normal + rng.uniform(-500, 500, 3))
        c = pts - pts.mean(axis=0)
        got = plane_normal(c)
        svd = np.linalg.svd(c, full_matrices=False)[2][2]
        assert abs(abs(got @ svd) - 1.0) < 1e-9
        assert got[np.argmax(np.abs(got))] > 0
        assert plane_normal(-c[::-1]) @ got > 1 - 1e-9


def test_fit_plane_needs_enough_points():
    pts, *_ = noisy_plane(n=40, outlier_fraction=0.0)
    assert fit_plane(pts) is None
    assert fit_plane(pts, min_points=10) is not None
    assert fit_plane(np.full((100, 3), np.nan)) is None


def test_fit_plane_is_not_taken_by_a_straight_track_in_one_camera():
    # The sheet x = 65 mm between cameras at x = 0 and x = 130 mm; 60 % of
    # the rows are the line, 40 % a straight stripe the left camera follows
    # instead: its stereo points lie on a plane through the left centre.
    rng = np.random.default_rng(3)
    y = rng.uniform(-120, 120, 1500)
    z = 300.0 + 20.0 * np.sin(y / 40.0) + rng.uniform(-10, 10, y.size)
    sheet = np.stack([np.full(y.size, 65.0), y, z], axis=1)
    sheet[:, 0] += rng.normal(0, 0.02, y.size)
    wrong = rng.random(y.size) < 0.4
    # The left ray through the stripe's column (x / z = 0.25), at the
    # depth where it meets the right camera's ray of the true point.
    zs = 130.0 * sheet[wrong, 2] / (130.0 - 65.0 + 0.25 * sheet[wrong, 2])
    sheet[wrong] = np.stack([0.25 * zs, sheet[wrong, 1], zs], axis=1)
    cameras = np.array([[0.0, 0.0, 0.0], [130.0, 0.0, 0.0]])
    fit = fit_plane(sheet, cameras=cameras)
    assert fit is not None
    n, d = fit
    if n[0] < 0:
        n, d = -n, -d
    assert np.degrees(np.arccos(min(1.0, n[0]))) < 0.05
    assert abs(d - 65.0) < 0.05
