"""Registration against a golden reference, and its refusals."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stages.part.register import (GoldenParams, GoldenReference, RegisterParams, RegistrationError,
                             build_golden, register)
from stages.render.drum import DrumSpec, Placement

FRAMES, ROWS, PULSES = 200, 300, 200


def drum_scan(spec: DrumSpec, seed: int, noise_mm: float = 0.02, frames: int = FRAMES,
              turn_rad: float = 0.0):
    """Part-frame profiles (frames, rows, 3) mm of an analytic drum: frame k
    sees design angle -theta_k; ``turn_rad`` turns the part about its axis."""
    rng = np.random.default_rng(seed)
    theta = 2 * np.pi * np.arange(frames) / PULSES
    phi = np.broadcast_to(-theta[:, None], (frames, ROWS)) - turn_rad
    z = np.broadcast_to(np.linspace(0.5, 249.5, ROWS)[None], (frames, ROWS))
    r = spec.radius(phi, z) + rng.normal(0, noise_mm, (frames, ROWS))
    q = np.stack([r * np.cos(phi + turn_rad), r * np.sin(phi + turn_rad), z], axis=-1)
    return spec.placement.to_part(q), theta


PLACED = Placement((0.05, -0.04, 0.3), float(np.radians(0.02)), float(np.radians(-0.01)))


@pytest.fixture(scope="module")
def golden() -> GoldenReference:
    xyz, theta = drum_scan(DrumSpec(), seed=1)
    return build_golden([xyz], 2 * np.pi / PULSES, GoldenParams(z_step_mm=2.0))


def test_placed_part_registers_to_its_true_pose(golden):
    xyz, _ = drum_scan(replace(DrumSpec(), placement=PLACED), seed=2)
    reg = register(xyz, golden)
    rot = PLACED.rotation()
    expected_shift = -rot.T @ np.array(PLACED.shift_mm)
    np.testing.assert_allclose(reg.shift_mm, expected_shift, atol=0.01)
    np.testing.assert_allclose(reg.transform[:3, :3], rot.T, atol=2e-5)
    assert abs(reg.tilt_deg - np.degrees(np.arccos(rot[2, 2]))) < 0.002
    assert reg.rotation_z_deg == pytest.approx(0.0, abs=1e-6)   # held at the encoder's
    assert reg.fitness > 0.98 and reg.inlier_rmse_mm < 0.04
    moved = reg.apply(xyz.reshape(-1, 3))
    assert abs(np.nanmean(moved[:, 2] - xyz.reshape(-1, 3)[:, 2]) + 0.3) < 0.01


def test_full_icp_reports_and_bounds_a_turn_about_the_axis(golden):
    xyz, _ = drum_scan(replace(DrumSpec(), placement=PLACED), seed=2)
    reg = register(xyz, golden, RegisterParams(dof="full"))
    assert abs(reg.rotation_z_deg) < 0.05 and reg.inlier_rmse_mm < 0.04
    turned, _ = drum_scan(DrumSpec(), seed=3, turn_rad=np.radians(0.5))
    with pytest.raises(RegistrationError, match="turn about the axis"):
        register(turned, golden, RegisterParams(dof="full"))


def test_encoder_angle_is_kept_so_a_turned_part_is_refused_not_slid(golden):
    # Turned by one dimple pitch: the dimples line up again, the holes do not;
    # with rotation about z held, the fit cannot hide it.
    pitch = 2 * np.pi / DrumSpec().n_cols
    turned, _ = drum_scan(DrumSpec(), seed=3, turn_rad=pitch / 2)
    with pytest.raises(RegistrationError, match="fitness|inlier RMS"):
        register(turned, golden)


def test_refusals_name_the_reason(golden):
    far, _ = drum_scan(replace(DrumSpec(), placement=Placement((0.0, 0.0, 6.0))), seed=4)
    with pytest.raises(RegistrationError, match="registration refused|correspondences"):
        register(far, golden)
    other, _ = drum_scan(DrumSpec(radius_mm=248.5), seed=5)
    with pytest.raises(RegistrationError, match="fitness|inlier RMS|correspondences"):
        register(other, golden)


def test_golden_from_two_scans_and_arrays_round_trip():
    a, theta = drum_scan(DrumSpec(), seed=6, frames=60)
    b, _ = drum_scan(replace(DrumSpec(), placement=PLACED), seed=7, frames=60)
    g = build_golden([a, b], 2 * np.pi / PULSES, GoldenParams(z_step_mm=2.0))
    assert g.radius.shape == (PULSES, 135)
    scanned = np.isfinite(g.radius).any(axis=1)
    assert scanned.sum() == 60 and scanned[0] and scanned[-59] and not scanned[100]
    body = g.radius[:, (g.z_mm > 5) & (g.z_mm < 230)]
    assert abs(np.nanmedian(body) - 247.5) < 0.005
    norm_r = g.normals[:, 0] * g.points[:, 0] + g.normals[:, 1] * g.points[:, 1]
    assert np.median(norm_r / np.hypot(g.points[:, 0], g.points[:, 1])) > 0.99  # outward
    back = GoldenReference.from_arrays(g.to_arrays())
    np.testing.assert_array_equal(back.radius, g.radius)
    np.testing.assert_array_equal(back.points, g.points)
    assert back.angle_step_rad == g.angle_step_rad and back.z_step_mm == 2.0
