"""Signed deviation from the golden: on the grid and point to surface."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stages.part.deviation import (PointDeviationParams, grid_deviation, grid_radius,
                              point_deviation, resample_range_image)
from stages.part.merge import to_part_frame
from stages.part.register import GoldenParams, GoldenReference, build_golden, register
from stages.render.drum import Defect, DrumSpec, Placement
from stages.part.unwrap import unwrap

PULSES, ROWS = 200, 300
DENT = Defect("dent", 90.0, 120.0, -0.1, 12.0, 10.0)
PLACED = Placement((0.05, -0.04, 0.3), float(np.radians(0.02)), 0.0)


def drum_scan(spec: DrumSpec, seed: int, frames: int = 200, noise_mm: float = 0.02):
    """Part-frame profiles (frames, rows, 3) mm of an analytic drum."""
    rng = np.random.default_rng(seed)
    theta = 2 * np.pi * np.arange(frames) / PULSES
    phi = np.broadcast_to(-theta[:, None], (frames, ROWS))
    z = np.broadcast_to(np.linspace(0.5, 249.5, ROWS)[None], (frames, ROWS))
    r = spec.radius(phi, z) + rng.normal(0, noise_mm, (frames, ROWS))
    q = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    return spec.placement.to_part(q), theta


def _near(angle_deg, z_mm, at_deg, at_z, radius_mm):
    ds = ((angle_deg - at_deg + 180) % 360 - 180) * np.pi / 180 * 247.5
    return np.hypot(ds, z_mm - at_z) < radius_mm


def _deepest(m, z_lo=5.0, z_hi=232.0):
    """(angle deg, z mm, value mm) of the most negative spot of a deviation
    map averaged over 3 z bins of one profile (a dent's core), body only."""
    from scipy.ndimage import uniform_filter1d
    ok = np.isfinite(m.dev_mm)
    w = uniform_filter1d(ok.astype(float), 3, axis=1)
    mean = uniform_filter1d(np.where(ok, m.dev_mm, 0.0), 3, axis=1) / np.maximum(w, 1e-9)
    mean = np.where((w > 0.6) & ((m.z_mm > z_lo) & (m.z_mm < z_hi))[None], mean, np.nan)
    i, j = np.unravel_index(np.nanargmin(mean), mean.shape)
    return float(np.degrees(m.angle_rad[i])), float(m.z_mm[j]), float(mean[i, j])


def test_point_deviation_by_hand():
    yy, zz = np.meshgrid(np.arange(-5.0, 5.5, 0.5), np.arange(-5.0, 5.5, 0.5))
    pts = np.column_stack([np.full(yy.size, 10.0), yy.ravel(), zz.ravel()]).astype(np.float32)
    nrm = np.tile(np.float32([1, 0, 0]), (len(pts), 1))
    g = GoldenReference(pts, nrm, np.full((4, 2), np.nan, np.float32), np.pi / 2, 0.0, 1.0)
    q = np.array([[10.2, 0.1, 0.3], [9.9, -1.2, 2.0], [30.0, 0.0, 0.0], [np.nan] * 3])
    d = point_deviation(q, g, params=PointDeviationParams(batch=2))
    np.testing.assert_allclose(d[:2], [0.2, -0.1], atol=1e-6)
    assert np.isnan(d[2:]).all()


@pytest.fixture(scope="module")
def synthetic():
    g_xyz, theta = drum_scan(DrumSpec(), seed=1)
    golden = build_golden([g_xyz], 2 * np.pi / PULSES, GoldenParams(z_step_mm=2.0))
    part, _ = drum_scan(replace(DrumSpec(), placement=PLACED, defects=(DENT,)), seed=2)
    return golden, part, theta, register(part, golden)


def test_grid_deviation_finds_the_dent_with_its_sign(synthetic):
    golden, part, _, reg = synthetic
    m = grid_deviation(part, golden, reg.transform)
    a, z = np.meshgrid(np.degrees(m.angle_rad), m.z_mm, indexing="ij")
    dent = _near(a, z, 90.0, 120.0, 3.0)
    body = (z > 5) & (z < 232) & ~_near(a, z, 90.0, 120.0, 10.0) & np.isfinite(m.dev_mm)
    # Noise-free, the 2 mm bins through the dent read -0.068, -0.099, -0.068.
    assert -0.13 < np.nanmin(m.dev_mm[dent]) < -0.06
    assert np.nanmean(m.dev_mm[dent]) < -0.04
    assert np.sqrt(np.mean(m.dev_mm[body] ** 2)) < 0.025
    at_deg, at_z, depth = _deepest(m)
    assert abs(at_deg - 90.0) < 2.0 and abs(at_z - 120.0) < 3.0 and depth < -0.05
    unregistered = grid_deviation(part, golden)
    assert np.sqrt(np.nanmean(unregistered.dev_mm[body] ** 2)) > 2 * m.rms_mm()


def test_point_deviation_signs_the_dent(synthetic):
    golden, part, _, reg = synthetic
    p = part.reshape(-1, 3)
    d = point_deviation(p, golden, reg.transform)
    ang = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    dent = _near(ang, p[:, 2], 90.0, 120.0, 2.0)
    body = (p[:, 2] > 5) & (p[:, 2] < 232) & ~_near(ang, p[:, 2], 90.0, 120.0, 10.0) & np.isfinite(d)
    assert -0.11 < np.nanmean(d[dent]) < -0.05
    assert abs(np.median(d[body])) < 0.005 and np.sqrt(np.mean(d[body] ** 2)) < 0.05


def test_resample_range_image_matches_binning_when_unplaced():
    g_xyz, theta = drum_scan(DrumSpec(), seed=1, frames=40)
    golden = build_golden([g_xyz], 2 * np.pi / PULSES, GoldenParams(z_step_mm=2.0))
    direct = grid_radius(g_xyz, golden)
    same = resample_range_image(unwrap(g_xyz, theta, 2.0, golden_range(golden)), golden)
    np.testing.assert_array_equal(same, direct)       # same bins: the same medians
    finer = resample_range_image(unwrap(g_xyz, theta, 1.0, golden_range(golden)), golden)
    both = np.isfinite(finer) & np.isfinite(direct) & (golden.z_mm < 230)[None]
    assert both.sum() > 0.8 * 40 * 115
    assert np.median(np.abs(finer[both] - direct[both])) < 0.02


def golden_range(golden):
    return (golden.z0_mm, golden.z0_mm + golden.radius.shape[1] * golden.z_step_mm)


# -- end to end through the simulator ------------------------------------------

@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    from flows.frames import process_part
    from flows.simulate import simulate_lot, simulate_part
    from stages.frame.detect.registry import get_detector
    from stages.render.lot import plan_lot
    from stages.render.presets import default_ambient, default_drum, preset
    from storage.profiles import open_profiles
    from storage.scans.open import open_scans

    tmp = tmp_path_factory.mktemp("sim")
    golden_scan = simulate_lot(tmp / "scans", parts=0, golden=True, frames=60)[0]
    plan = plan_lot(0, 0, default_drum(), default_ambient(), golden=True)[0]
    rig = preset("demo", frames=60)
    second = replace(plan, part_id="G-000001", seed=plan.seed + 1,
                     drum=replace(plan.drum, placement=Placement((0.1, 0.0, -0.1))))
    part = replace(plan, part_id="P-000001", seed=plan.seed + 2, golden=False,
                   drum=replace(plan.drum, placement=PLACED,
                                defects=(replace(DENT, angle_deg=333.0),)))
    scans = [golden_scan] + [simulate_part(tmp / "scans", p, rig, "L-SIM") for p in (second, part)]
    clouds = []
    for scan in scans:
        store = process_part(open_scans(scan)[0], tmp / "res", get_detector("classical"),
                             scheduler="synchronous")
        root = open_profiles(store)
        theta = np.asarray(root.attrs["angles_rad"])
        clouds.append(to_part_frame(root["xyz"][:], theta))
    golden = build_golden(clouds[:2], 2 * np.pi / rig.pulses_per_rev, GoldenParams(z_step_mm=2.0))
    return golden, clouds[2], register(clouds[2], golden)


@pytest.mark.slow  # its fixture simulates and processes three whole parts
def test_simulated_part_registers_and_shows_its_dent(simulated):
    golden, part, reg = simulated
    assert reg.fitness > 0.95 and reg.inlier_rmse_mm < 0.06
    assert 0.005 < reg.tilt_deg < 0.04 and abs(reg.shift_mm[2] + 0.3) < 0.15
    m = grid_deviation(part, golden, reg.transform)
    a, z = np.meshgrid(np.degrees(m.angle_rad), m.z_mm, indexing="ij")
    near_dent = _near(a, z, 333.0, 120.0, 10.0)
    body = (z > 5) & (z < 232) & ~near_dent & np.isfinite(m.dev_mm)
    rms = float(np.sqrt(np.mean(m.dev_mm[body] ** 2)))
    print(f"simulated: tilt {reg.tilt_deg:.4f} deg, shift {reg.shift_mm} mm, "
          f"fitness {reg.fitness:.3f}, inlier rms {reg.inlier_rmse_mm:.4f} mm, body rms {rms:.4f} mm, "
          f"dent min {np.nanmin(m.dev_mm[_near(a, z, 333.0, 120.0, 3.0)]):.3f} mm")
    assert rms < 0.03
    unregistered = grid_deviation(part, golden)
    raw = float(np.sqrt(np.nanmean(unregistered.dev_mm[body] ** 2)))
    print(f"simulated: unregistered body rms {raw:.4f} mm")
    assert raw > rms
    at_deg, at_z, depth = _deepest(m)
    print(f"deepest spot {depth:.3f} mm at {at_deg:.1f} deg, z {at_z:.1f} mm")
    assert abs(((at_deg - 333.0 + 180) % 360) - 180) < 2.0 and abs(at_z - 120.0) < 4.0
    assert np.nanmin(m.dev_mm[_near(a, z, 333.0, 120.0, 3.0)]) < -0.06


def test_interpolated_deviation_is_free_of_bin_sampling_on_a_slope():
    from stages.part.deviation import grid_deviation, grid_deviation_interpolated
    from stages.part.register import GoldenReference

    n_a, n_z, dz = 36, 50, 0.2
    step = 2 * np.pi / n_a
    z_c = (np.arange(n_z) + 0.5) * dz
    slope = 0.2                       # mm of radius per mm of height (a dimple's wall)
    golden = GoldenReference(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32),
                             np.tile(100.0 + slope * z_c, (n_a, 1)).astype(np.float32),
                             step, 0.0, dz)
    # The same surface, sampled at heights a third of a bin off the centres.
    ang = np.repeat(np.arange(n_a) * step, n_z)
    z = np.tile(z_c + dz / 3, n_a)
    r = 100.0 + slope * z
    pts = np.stack([r * np.cos(ang), r * np.sin(ang), z], axis=-1)
    binned = grid_deviation(pts, golden).dev_mm[:, 1:-1]
    interp = grid_deviation_interpolated(pts, golden).dev_mm[:, 1:-1]
    assert np.nanmax(np.abs(binned)) > 0.01          # slope x offset
    assert np.nanmax(np.abs(interp)) < 1e-4


def test_profiles_are_stacked_by_frame_whatever_their_jitter():
    """A part half a step off the golden's grid, its profiles nudged by
    vibration by +-0.1 step: binned point by point, a nudge across the bin
    edge sends a profile into its neighbour's bin and leaves one empty (a
    false hole the height of the part). Stacked by frame (``frame_ids``),
    profile k goes to bin k + offset, every bin filled."""
    from stages.part.deviation import grid_maps
    from stages.part.register import finite_with_frames

    frames, rows = PULSES, ROWS
    step = 2 * np.pi / PULSES
    z = np.linspace(0.5, 249.5, rows)
    jitter = 0.1 * np.where(np.arange(frames) % 2, 1.0, -1.0)
    # scanned clockwise in the part frame, as the rig's ccw turntable gives
    phi = -(np.arange(frames) + 0.5 + jitter)[:, None] * step + 0.0 * z[None]
    q = np.stack([247.5 * np.cos(phi), 247.5 * np.sin(phi), np.broadcast_to(z, phi.shape)], -1)
    golden = GoldenReference(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32),
                             np.full((frames, 50), 247.5, np.float32), step, 0.0, 5.0)
    pts, fid = finite_with_frames(q)
    _, by_point = grid_maps(pts, golden)
    _, by_frame = grid_maps(pts, golden, frame_ids=fid)
    assert np.isnan(by_point).all(axis=1).sum() >= frames // 4  # the failure guarded against
    assert not np.isnan(by_frame).any()
    np.testing.assert_allclose(by_frame, 247.5, atol=1e-4)


def test_frames_of_another_step_go_to_their_nearest_bins():
    from stages.part.register import frame_bins

    step = 2 * np.pi / 100
    theta = np.repeat(np.arange(50) * 2 * step + 0.1 * step, 3)  # every other bin
    fid = np.repeat(np.arange(50), 3)
    np.testing.assert_array_equal(frame_bins(theta, fid, step, 100), np.arange(50) * 2)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_finite_rows_is_numpys_all_finite_along_a_row(dtype):
    from stages.part.deviation import finite_rows

    rng = np.random.default_rng(5)
    for n, width in ((0, 3), (1, 3), (1000, 3), (777, 2), (500, 5)):
        p = rng.normal(size=(n, width)).astype(dtype)
        bad = rng.random(p.shape)
        p[bad < 0.05] = np.nan
        p[(bad >= 0.05) & (bad < 0.08)] = np.inf
        p[(bad >= 0.08) & (bad < 0.1)] = -np.inf
        np.testing.assert_array_equal(finite_rows(p), np.isfinite(p).all(axis=1))


def _grid_points_reference(points, golden, transform, frame_ids, carry):
    """grid_points written out in numpy (the finite points, moved, each
    profile's angle bin by ``frame_bins``, height bins inside the grid)."""
    from stages.part.register import frame_bins

    ok = np.isfinite(points).all(axis=1)
    kept = np.flatnonzero(ok)
    p, f = points[ok], frame_ids[ok]
    q = p @ transform[:3, :3].T + transform[:3, 3]
    theta, rho = np.arctan2(q[:, 1], q[:, 0]), np.hypot(q[:, 0], q[:, 1])
    n_a, n_z = golden.radius.shape
    bins = frame_bins(theta, f, golden.angle_step_rad, n_a)
    j = np.floor((q[:, 2] - golden.z0_mm) / golden.z_step_mm).astype(np.int64)
    inside = (j >= 0) & (j < n_z)
    return (q[inside, 2], bins[f[inside]] * n_z + j[inside], rho[inside], carry[kept[inside]])


@pytest.mark.parametrize("seed", range(6))
def test_grid_points_keeps_the_finite_points_on_the_grid_in_order(seed):
    """Random profiles with gaps (NaN rows) and rows above and below the
    golden's grid, moved by a random small transform: heights, bin ids,
    radii and the carried per-point values are those of the numpy
    reference, point for point."""
    from stages.part.deviation import grid_points

    rng = np.random.default_rng(seed)
    frames, rows = int(rng.integers(20, 120)), int(rng.integers(30, 200))
    step = 2 * np.pi / frames
    n_z = int(rng.integers(10, 60))
    golden = GoldenReference(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32),
                             np.full((frames, n_z), 100.0, np.float32), step,
                             float(rng.uniform(-5, 5)), float(rng.uniform(0.5, 3.0)))
    phi = -(np.arange(frames) + rng.uniform(-0.2, 0.2, frames))[:, None] * step
    z = rng.uniform(golden.z0_mm - 10, golden.z0_mm + n_z * golden.z_step_mm + 10,
                    (frames, rows))
    r = 100.0 + rng.normal(0, 0.05, (frames, rows))
    q = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    q[rng.random((frames, rows)) < rng.uniform(0.0, 0.4)] = np.nan
    q[rng.random((frames, rows)) < 0.02, int(rng.integers(0, 3))] = np.nan
    points = q.reshape(-1, 3)
    frame_ids = np.repeat(np.arange(frames), rows)
    carry = rng.normal(size=points.shape[0])
    a = rng.normal(0, 0.01, 3)
    transform = np.eye(4)
    transform[:3, :3] = np.array([[1, -a[2], a[1]], [a[2], 1, -a[0]], [-a[1], a[0], 1]])
    transform[:3, 3] = rng.normal(0, 0.5, 3)
    for pts, fid, c in ((points, frame_ids, carry),
                        # every point finite: the indices are the points' own
                        (points[np.isfinite(points).all(axis=1)],
                         frame_ids[np.isfinite(points).all(axis=1)],
                         carry[np.isfinite(points).all(axis=1)])):
        gp = grid_points(pts, golden, transform, fid, c)
        z_ref, ids_ref, rho_ref, carried_ref = _grid_points_reference(pts, golden, transform,
                                                                      fid, c)
        np.testing.assert_array_equal(gp.ids, ids_ref)
        np.testing.assert_allclose(gp.z_mm, z_ref, rtol=0, atol=1e-9)
        np.testing.assert_allclose(gp.rho_mm, rho_ref, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(gp.carried, carried_ref)


def test_maps_from_points_on_a_pool_are_the_same_maps():
    """The radius map made on a pool thread beside the deviation map: the
    same arrays as one after the other, and the bins' medians."""
    from concurrent.futures import ThreadPoolExecutor

    from stages.part.deviation import GridPoints, maps_from_points
    from stages.part.register import GoldenReference

    rng = np.random.default_rng(5)
    n_a, n_z, n = 40, 30, 20_000
    g = GoldenReference(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32),
                        np.full((n_a, n_z), 100.0, np.float32), 2 * np.pi / n_a, 0.0, 0.5)
    ids = rng.integers(0, n_a * n_z - 50, n)  # the last bins empty
    dev = rng.normal(0, 0.01, n)
    dev[rng.random(n) < 0.1] = np.nan
    gp = GridPoints(rng.uniform(0, 15, n), ids, 100.0 + rng.normal(0, 0.01, n), dev, n_z)
    want_dev, want_radius = maps_from_points(gp, g)
    with ThreadPoolExecutor(2) as pool:
        got_dev, got_radius = maps_from_points(gp, g, pool=pool)
    np.testing.assert_array_equal(got_dev.dev_mm, want_dev.dev_mm)
    np.testing.assert_array_equal(got_radius, want_radius)
    assert np.isnan(got_radius.ravel()[-50:]).all()
    b = int(ids[0])
    assert got_radius.ravel()[b] == np.float32(np.median(gp.rho_mm[ids == b]))
