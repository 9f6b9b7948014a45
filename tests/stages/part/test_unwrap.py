"""Range images over (frame, height bin)."""
from __future__ import annotations

import numpy as np

from stages.part.merge import to_part_frame
from stages.render.drum import DrumSpec
from stages.part.unwrap import binned_median, unwrap


def test_binned_median_small():
    ids = np.array([0, 0, 0, 2, 2, 3])
    vals = np.array([5.0, 1.0, 3.0, 4.0, 2.0, 7.0])
    np.testing.assert_array_equal(binned_median(ids, vals, 5), [3.0, np.nan, 3.0, 7.0, np.nan])


def _cylinder_profiles(frames=200, rows=300, pulses=200, offset=(0.0, 0.0)):
    spec = DrumSpec()
    theta = 2 * np.pi * np.arange(frames) / pulses
    phi = np.broadcast_to(-theta[:, None], (frames, rows))
    z = np.broadcast_to(np.linspace(0.1, 249.9, rows)[None], (frames, rows))
    r = spec.radius(phi, z)
    part = np.stack([r * np.cos(phi) + offset[0], r * np.sin(phi) + offset[1], z], axis=-1)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    xyz = np.stack([c * part[..., 0] - s * part[..., 1], s * part[..., 0] + c * part[..., 1],
                    part[..., 2]], axis=-1)
    return xyz.astype(np.float32), theta, spec


def test_unwrap_cylinder_with_dimples_and_flange():
    xyz, theta, spec = _cylinder_profiles()
    img = unwrap(to_part_frame(xyz, theta), theta, z_step_mm=1.0, z_range=(0.0, 250.0))
    assert img.radius.shape == (200, 250) and img.radius.dtype == np.float32
    np.testing.assert_allclose(img.z_mm[:2], [0.5, 1.5])
    np.testing.assert_allclose(img.angle_rad[1], 2 * np.pi - 2 * np.pi / 200)
    assert abs(img.arc_mm_per_frame - 247.5 * 2 * np.pi / 200) < 0.1
    body = img.radius[:, (img.z_mm > 5) & (img.z_mm < 230)]
    assert abs(np.nanmedian(body) - 247.5) < 1e-3
    assert np.nanmin(body) < 247.5 - 0.3            # the dimples
    assert np.isnan(body).any()                        # the drain holes
    assert abs(np.nanmedian(img.radius[:, img.z_mm > 240]) - 255.5) < 1e-3  # the flange


def test_unwrap_axis_offset():
    xyz, theta, _ = _cylinder_profiles(frames=50, rows=100, offset=(1.5, -0.5))
    part = to_part_frame(xyz, theta)
    off = unwrap(part, theta, z_step_mm=5.0, z_range=(50.0, 100.0), axis_offset=(1.5, -0.5))
    raw = unwrap(part, theta, z_step_mm=5.0, z_range=(50.0, 100.0))
    assert abs(np.nanmedian(off.radius) - 247.5) < 1e-3
    assert np.nanmax(np.abs(raw.radius - 247.5)) > 1.0
