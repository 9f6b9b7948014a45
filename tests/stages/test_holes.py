"""Holes from the NaN pattern of a fine synthetic map, and matching to nominal holes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from stages.holes import (HoleParams, MatchParams, NominalHole, find_holes, match_holes,
                          mm_per_deg)

ARC = 0.05   # mm per frame: a fine grid
DZ = 0.05    # mm per z bin
N_FRAMES, N_Z = 1440, 400
#: (frame centre, z centre mm, diameter mm)
HOLES = [(200.3, 8.0, 5.0), (700.0, 12.37, 3.0), (1100.6, 6.5, 6.0)]


def grid():
    z = 0.0 + DZ * np.arange(N_Z)
    ang = np.arange(N_FRAMES) * (360.0 / N_FRAMES)
    return z, ang


def holed_map(holes=HOLES):
    z, _ = grid()
    dev = np.random.default_rng(0).normal(0, 0.005, (N_FRAMES, N_Z)).astype(np.float32)
    x = np.arange(N_FRAMES)[:, None] * ARC
    for f0, z0, d in holes:
        dx = (x - f0 * ARC + N_FRAMES * ARC / 2) % (N_FRAMES * ARC) - N_FRAMES * ARC / 2
        dev[np.hypot(dx, z[None, :] - z0) <= d / 2] = np.nan
    dev[:, :10] = np.nan   # off the part below
    dev[:, -10:] = np.nan  # and above
    return dev


def test_holes_are_found_with_centres_and_diameters():
    z, ang = grid()
    found, labels = find_holes(holed_map(), z, ang, ARC, DZ)
    assert len(found) == len(HOLES)
    for h, (f0, z0, d) in zip(sorted(found, key=lambda h: h.frame), HOLES):
        assert abs(h.frame - f0) * ARC < 0.1
        assert abs(h.angle_deg - f0 * 360.0 / N_FRAMES) * ARC * N_FRAMES / 360.0 < 0.1
        assert abs(h.z_mm - z0) < 0.1
        assert h.diameter_mm == pytest.approx(d, abs=0.05)
    assert labels.max() == 3


def test_hole_across_the_seam_and_stray_points():
    z, ang = grid()
    dev = holed_map([(0.4, 10.0, 4.0)])
    dev[4, np.searchsorted(z, 10.0)] = 0.0  # a stray point inside the hole
    found, _ = find_holes(dev, z, ang, ARC, DZ)
    assert len(found) == 1
    h = found[0]
    assert min(h.frame, N_FRAMES - h.frame) == pytest.approx(0.4, abs=0.1 / ARC)
    assert h.diameter_mm == pytest.approx(4.0, abs=0.05)


def test_small_dropouts_and_edges_are_not_holes():
    z, ang = grid()
    dev = holed_map([])
    dev[300:303, 100:103] = np.nan
    assert find_holes(dev, z, ang, ARC, DZ, HoleParams(min_diameter_mm=1.0))[0] == []


def test_match_reports_ok_missing_extra():
    z, ang = grid()
    found, _ = find_holes(holed_map(HOLES[:2] + [(1300.0, 15.0, 4.0)]), z, ang, ARC, DZ)
    k = mm_per_deg(ang, ARC)
    assert k == pytest.approx(ARC * N_FRAMES / 360.0)
    nominal = [NominalHole(f * 360.0 / N_FRAMES + 0.5 / k, zz, d) for f, zz, d in HOLES]
    rows = match_holes(found, nominal, k, MatchParams(position_tol_mm=1.0))
    assert [r.status for r in rows] == ["ok", "ok", "missing", "extra"]
    assert [r.hole_id for r in rows] == [0, 1, 2, 3]
    assert rows[0].offset_mm == pytest.approx(0.5, abs=0.1)
    assert all(r.diameter_ok for r in rows)
    assert math.isnan(rows[2].offset_mm) and rows[2].z_mm == HOLES[2][1]
    assert rows[3].z_mm == pytest.approx(15.0, abs=0.1)


def test_wrong_diameter_is_flagged():
    found, _ = find_holes(holed_map(HOLES[:1]), *grid(), ARC, DZ)
    rows = match_holes(found, [NominalHole(found[0].angle_deg, found[0].z_mm, 6.0)], 1.0)
    assert rows[0].status == "ok" and not rows[0].diameter_ok


def test_no_holes_at_all():
    assert match_holes([], [NominalHole(10.0, 5.0)], 1.0)[0].status == "missing"
    assert match_holes([], [], 1.0) == []
