"""Reference circles, minimum-zone roundness and height on synthetic radius maps."""
from __future__ import annotations

import math

import numpy as np
import pytest

from stages.part.form import FormParams, lsci, measure_form, mzci_roundness

R = 247.5
N_FRAMES = 720


def radius_map(pv=0.2, offset=(0.3, -0.2), noise=0.001, n_z=60, z0=5.0, dz=0.5, lobes=2):
    """A part of radius R with ``lobes``-lobe form of peak-to-valley ``pv``,
    its centre ``offset`` (mm) off the axis; rows past the part are NaN."""
    ang = np.arange(N_FRAMES) * (360.0 / N_FRAMES)
    th = np.deg2rad(ang)
    ex, ey = offset
    # radius seen from the axis of a shape centred at (ex, ey)
    rho = R + pv / 2 * np.cos(lobes * th)
    x, y = ex + rho * np.cos(th), ey + rho * np.sin(th)
    r_axis = np.hypot(x, y)
    th_axis = np.arctan2(y, x)
    ang_axis = np.rad2deg(th_axis) % 360.0
    z = z0 + dz * np.arange(n_z)
    rad = np.repeat(r_axis[:, None], n_z, axis=1)
    rad += np.random.default_rng(0).normal(0, noise, rad.shape)
    rad[:, :4] = np.nan
    rad[:, -6:] = np.nan
    return rad, ang_axis, z


def test_oval_roundness_and_diameter():
    rad, ang, z = radius_map(pv=0.2)
    f = measure_form(rad, ang, z, FormParams(n_bands=3, band_width_mm=2.0))
    assert len(f.bands) == 3
    assert f.roundness_mm == pytest.approx(0.2, abs=0.005)
    assert f.diameter_mm == pytest.approx(2 * R, abs=0.005)
    for b in f.bands:
        assert b.centre_x_mm == pytest.approx(0.3, abs=0.01)
        assert b.centre_y_mm == pytest.approx(-0.2, abs=0.01)
        assert b.roundness_mm <= b.roundness_lsci_mm + 1e-12


def test_three_lobes_minimum_zone_beats_least_squares():
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r = R + 0.05 * np.cos(3 * th) + 0.02 * np.sign(np.sin(th)) * (np.sin(th) ** 8)
    mz, _, _ = mzci_roundness(th, r)
    cx, cy, rr = lsci(th, r)
    d = np.hypot(r * np.cos(th) - cx, r * np.sin(th) - cy) - rr
    assert mz <= d.max() - d.min() + 1e-9
    assert mz >= 0.1 - 1e-6  # the 3-lobe form alone has PV 0.1 about any centre


def test_height_is_the_extent_of_data():
    rad, ang, z = radius_map(n_z=60, z0=5.0, dz=0.5)
    f = measure_form(rad, ang, z)
    assert f.z_min_mm == pytest.approx(z[4]) and f.z_max_mm == pytest.approx(z[-7])
    assert f.height_mm == pytest.approx((60 - 10) * 0.5)


def test_named_bands_and_gaps():
    rad, ang, z = radius_map()
    rad[::2, 20:30] = np.nan  # half the frames missing in one band still measures
    f = measure_form(rad, ang, z, FormParams(band_z_mm=(12.0, 18.0, 100.0)))
    assert [b.z_mm for b in f.bands] == [12.0, 18.0]
    assert all(b.frames >= N_FRAMES // 2 for b in f.bands)


def test_no_data():
    ang = np.arange(10.0)
    f = measure_form(np.full((10, 5), np.nan), ang, np.arange(5.0))
    assert math.isnan(f.diameter_mm) and f.bands == ()
    with pytest.raises(ValueError, match="radius has shape"):
        measure_form(np.zeros((10, 5)), ang, np.arange(4.0))


def test_a_gross_stray_point_is_not_the_roundness():
    import numpy as np

    from stages.part.form import band_form

    theta = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    r = 247.5 + 0.05 * np.cos(2 * theta)
    r[100] += 17.0  # a stray point at a hole's edge
    with_stray = band_form(theta, r, 100.0)
    robust = band_form(theta, r, 100.0, gross_mm=1.0)
    assert with_stray.roundness_mm > 10
    assert abs(robust.roundness_mm - 0.1) < 1e-3 and abs(robust.diameter_mm - 495.0) < 1e-3


def test_gaussian_upr_filter_transmits_half_at_its_cutoff():
    from stages.part.form import gaussian_upr_filter

    t = 2 * np.pi * np.arange(2500) / 2500
    for upr, want in ((50, 0.5), (2, 1.0), (500, 0.0)):
        out = gaussian_upr_filter(np.sin(upr * t), 50.0)
        assert abs(np.abs(out).max() - want) < 2e-3, (upr, np.abs(out).max())


def test_roundness_of_a_finely_sampled_noisy_oval_is_its_ovality():
    """Unfiltered, the minimum zone of 2500 noisy samples is the noise's
    extreme pair on top of the form; the 50 UPR filter leaves the form."""
    rng = np.random.default_rng(4)
    n, ovality = 2500, 0.1
    ang = np.arange(n) * 360.0 / n
    z = np.arange(0.0, 10.0, 0.5)
    t = np.radians(ang)[:, None]
    rad = 247.5 + ovality / 2 * np.cos(2 * t + 0.4) + rng.normal(0, 0.006, (n, z.size))
    rad[100:110, :] = np.nan  # a hole: bridged before the filter
    filtered = measure_form(rad, ang, z, FormParams(band_z_mm=(5.0,), band_width_mm=1.0))
    raw = measure_form(rad, ang, z, FormParams(band_z_mm=(5.0,), band_width_mm=1.0,
                                               filter_upr=0.0))
    assert abs(filtered.roundness_mm - ovality) < 0.002, filtered.roundness_mm
    assert raw.roundness_mm - ovality > 0.005, raw.roundness_mm
    assert abs(filtered.diameter_mm - 495.0) < 0.002


def test_height_from_the_profiles_resolves_below_a_bin():
    """Rows every 0.39 mm over parts 249.7, 250.0 and 250.3 mm high, the row
    grid at a random offset: each height is read to within a row, and
    on average to 0.05 mm, so parts 0.3 mm apart read apart (the map's bins
    gave 250.4 mm, sigma 0, for every demo part)."""
    from stages.part.form import profile_height_mm

    rng = np.random.default_rng(7)
    row, frames = 0.39, 50
    for height in (249.7, 250.0, 250.3):
        got = []
        for _ in range(40):
            z_rows = np.arange(-5.0 + rng.uniform(0, row), 260.0, row)
            z_part = z_rows[(z_rows >= 0.0) & (z_rows <= height)]
            z = np.tile(z_part, frames) + rng.normal(0, 0.005, z_part.size * frames)
            got.append(profile_height_mm(z, np.repeat(np.arange(frames), z_part.size), row))
        got = np.array(got)
        assert abs(got.mean() - height) < 0.05, (height, got.mean())
        assert np.abs(got - height).max() < row, height  # one row at most


def test_profile_height_uses_each_profiles_finite_extremes():
    # Per profile its highest and lowest finite point (NaN and infinities
    # left out, profiles without a point skipped), as numpy's ufunc.at gives.
    from stages.part.form import profile_height_mm

    rng = np.random.default_rng(17)
    for trial in range(60):
        n = int(rng.integers(50, 400))
        z = rng.normal(0, 50, n)
        z[rng.random(n) < 0.3] = np.nan
        z[rng.random(n) < 0.02] = np.inf
        ids = np.sort(rng.integers(0, 30, n))
        ok = np.isfinite(z)
        top = np.full(30, -np.inf)
        bottom = np.full(30, np.inf)
        np.maximum.at(top, ids[ok], z[ok])
        np.minimum.at(bottom, ids[ok], z[ok])
        has = np.isfinite(top)
        want = (float(np.median(top[has]) - np.median(bottom[has]) + 0.2) if has.sum() >= 8
                else float("nan"))
        got = profile_height_mm(z, ids, 0.2)
        assert got == want or (np.isnan(got) and np.isnan(want)), trial
