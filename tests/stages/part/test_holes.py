"""Holes from the NaN pattern of a fine synthetic map, and matching to nominal holes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from stages.part.holes import (HoleMatch, HoleParams, MatchParams, NominalHole, find_holes,
                               match_holes, mm_per_deg)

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


# -- edge-circle refinement ---------------------------------------------------------------

ROW = 0.1         # mm between a profile's rows
STEP = 0.62       # mm of circumference per profile (the thesis rig at 2500 pulses)


def profile_heights(s_mm, zc, radius, stored_phase, rect_phase, z_lo=0.0, z_hi=40.0):
    """A profile's point heights past a hole, made the way the frame flow
    makes them: stored rows lit outside the hole, then rectified rows kept
    only where two neighbouring lit stored rows bracket them."""
    stored = z_lo + (np.arange(int((z_hi - z_lo) / ROW)) + stored_phase) * ROW
    dz = s_mm ** 2 <= radius ** 2
    half = np.sqrt(max(radius ** 2 - s_mm ** 2, 0.0)) if dz else 0.0
    lit = np.abs(stored - zc) > half if dz else np.ones(stored.size, bool)
    rect = z_lo + (np.arange(int((z_hi - z_lo) / ROW)) + rect_phase) * ROW
    i = np.clip(np.searchsorted(stored, rect, side="right") - 1, 0, stored.size - 2)
    inside = (rect >= stored[0]) & (rect < stored[-1])
    return rect[inside & lit[i] & lit[i + 1]]


def test_edge_circle_measures_holes_below_the_row_step():
    from stages.part.holes import fit_edge_circle, hole_edges
    rng = np.random.default_rng(3)
    errors_d, errors_c = [], []
    for _ in range(40):
        zc, r = 20.0 + rng.uniform(0, ROW), 2.5
        s0 = rng.uniform(-0.5, 0.5) * STEP
        s = np.arange(-6, 7) * STEP + s0
        zs = [profile_heights(x, zc, r, rng.uniform(), rng.uniform()) for x in s]
        idx, lo, hi = hole_edges(zs, zc, r + 1.0, 2.5 * ROW)
        assert idx.size >= 6
        fit = fit_edge_circle(s[idx], lo, hi, ROW)
        assert fit is not None
        errors_d.append(2 * fit[2] - 2 * r)
        errors_c.append(np.hypot(fit[0], fit[1] - zc))
    errors_d = np.array(errors_d)
    # The row step is 0.1 mm; the fit holds the diameter to a few hundredths.
    assert abs(errors_d.mean()) < 0.01
    assert np.abs(errors_d).max() < 0.05
    assert max(errors_c) < 0.05


def test_edge_fit_against_last_points_alone_would_read_holes_large():
    """The row grid hides up to two rows at each edge: the raw gap between the
    last points is larger than the hole, which the fit's error model undoes."""
    from stages.part.holes import _kasa, fit_edge_circle, hole_edges
    rng = np.random.default_rng(5)
    s = np.arange(-6, 7) * STEP
    zs = [profile_heights(x, 20.0, 2.5, rng.uniform(), rng.uniform()) for x in s]
    idx, lo, hi = hole_edges(zs, 20.0, 3.5, 2.5 * ROW)
    raw = _kasa(np.r_[s[idx], s[idx]], np.r_[lo, hi])[2]
    fit = fit_edge_circle(s[idx], lo, hi, ROW)[2]
    assert raw - 2.5 > 0.05
    assert abs(fit - 2.5) < 0.025


def test_refine_holes_on_binned_map():
    """Holes found on a coarse map (0.62 x 0.2 mm bins) are measured again
    from the points: closer to the truth than the equal-area diameter."""
    from stages.part.holes import refine_holes
    rng = np.random.default_rng(8)
    n_frames, dzbin = 600, 0.2
    z_bins = 0.1 + dzbin * np.arange(200)
    ang = np.arange(n_frames) * (360.0 / n_frames)
    arc = STEP
    truth = [(100.3, 10.03, 2.5), (250.0, 20.07, 2.5), (420.6, 30.11, 2.4), (599.5, 15.0, 2.5)]
    heights, bins = [], []
    stored_phase, rect_phase = 0.37, 0.81
    for a in range(n_frames):
        z = profile_heights(0.0, 0.0, 0.0, stored_phase, rect_phase)  # no hole
        for f0, zc, r in truth:
            ds = ((a - f0 + n_frames / 2) % n_frames - n_frames / 2) * arc
            if abs(ds) < r:
                cut = profile_heights(ds, zc, r, stored_phase, rect_phase)
                z = np.intersect1d(z, cut)
        heights.append(z)
        bins.append(np.full(z.size, a))
    point_z = np.concatenate(heights)
    point_a = np.concatenate(bins)
    empty = np.ones((n_frames, z_bins.size), bool)
    j = np.floor((point_z - 0.0) / dzbin).astype(int)
    keep = (j >= 0) & (j < z_bins.size)
    empty[point_a[keep], j[keep]] = False
    empty[:, :2] = empty[:, -2:] = True
    found, _ = find_holes(empty, z_bins, ang, arc, dzbin, HoleParams(min_diameter_mm=2.0))
    assert len(found) == len(truth)
    order = np.argsort(point_a, kind="stable")
    starts = np.searchsorted(point_a[order], np.arange(n_frames + 1))
    refined = refine_holes(found, point_z, order, starts, ang, arc, ROW)
    for before, after in zip(found, refined):
        f0, zc, r = min(truth, key=lambda t: abs(((before.frame - t[0] + 300) % 600) - 300))
        assert abs(after.diameter_mm - 2 * r) < 0.04
        assert abs(after.z_mm - zc) < 0.03
        assert abs(((after.frame - f0 + 300) % 600 - 300) * arc) < 0.05
    err_before = np.mean([abs(h.diameter_mm - 2 * min(truth, key=lambda t: abs(((h.frame - t[0] + 300) % 600) - 300))[2]) for h in found])
    err_after = np.mean([abs(h.diameter_mm - 2 * min(truth, key=lambda t: abs(((h.frame - t[0] + 300) % 600) - 300))[2]) for h in refined])
    assert err_after < err_before


def test_measured_edges_give_the_circle_directly():
    """With each crossing's distance from its last point to the edge
    measured (the frame flow's edge_rows), the circle is found to a small
    fraction of the row step whatever the rows' phase."""
    from stages.part.holes import fit_edge_circle
    rng = np.random.default_rng(11)
    s = np.arange(-6, 7) * STEP + 0.17
    zc, r = 20.03, 2.5
    keep = np.abs(s) < r
    s = s[keep]
    half = np.sqrt(r * r - s * s)
    phase = rng.uniform()                                  # one phase for every profile
    rows = 10.0 + (np.arange(400) + phase) * ROW
    lo = np.array([rows[rows < zc - h].max() for h in half])
    hi = np.array([rows[rows > zc + h].min() for h in half])
    ext_lo = (zc - half - lo) / ROW + rng.normal(0, 0.1, s.size)
    ext_hi = (hi - (zc + half)) / ROW + rng.normal(0, 0.1, s.size)
    fit = fit_edge_circle(s, lo, hi, ROW, (ext_lo, ext_hi))
    assert abs(fit[2] - r) < 0.01 and abs(fit[1] - zc) < 0.01
    # too few measured: the row grid's model takes over (and still fits)
    none = np.full(s.size, np.nan)
    assert fit_edge_circle(s, lo, hi, ROW, (none, none)) is not None


def test_a_gap_where_the_line_was_lost_is_no_hole():
    """Empty regions of a plausible area but not a hole's shape (a band of
    rows lost over a few frames, a ragged gap along a hundred frames' profiles)
    are not holes; the round hole
    beside them is. The old search took every closed region of plausible
    area for a hole."""
    z, ang = grid()
    dev = holed_map([(200.3, 8.0, 5.0)])
    dev[600:640, 60:260] = np.nan              # 2 mm x 10 mm: lost rows
    rng = np.random.default_rng(3)
    for f in range(900, 1000):                 # ragged: a few rows here and there
        dev[f, 150 + rng.integers(0, 40, 3)] = np.nan
        dev[f, 150:152] = np.nan
    found, _ = find_holes(dev, z, ang, ARC, DZ)
    assert len(found) == 1, [(round(h.frame), round(h.z_mm, 2), round(h.diameter_mm, 2))
                             for h in found]
    assert abs(found[0].frame - 200.3) < 1 and abs(found[0].diameter_mm - 5.0) < 0.2


def test_a_hole_cut_by_a_partial_scan_is_not_found():
    """A partial scan covers frames 0..699: the hole at frame 700 lies across
    its last frame (half of it seen) and is left out; the others stay."""
    z, ang = grid()
    dev = holed_map()
    covered = np.zeros(N_FRAMES, bool)
    covered[:700] = True
    dev[~covered] = np.nan
    empty = ~np.isfinite(dev)
    empty[~covered] = False
    found, _ = find_holes(empty, z, ang, ARC, DZ, wrap=False, covered=covered)
    assert [round(h.frame) for h in found] == [200]


@pytest.mark.parametrize("seed", range(12))
def test_unmatched_holes_are_judged_on_surface_not_on_the_gap_shape(seed):
    """Random places and coarse angle steps: a hole not punched stays
    missing, a hole the golden lacks stays extra, and a hole whose gap ran
    into a stretch where the line was lost (so its outline is no hole's) is
    the hole, present and unmeasured, not missing."""
    from stages.part.holes import settle_by_surface

    rng = np.random.default_rng(seed)
    step_mm = rng.uniform(0.3, 4.5)               # mm of circumference a frame (demo: 3.9)
    n_a, dz, d = int(rng.integers(300, 600)), 0.4, 5.0
    z = dz * np.arange(120)
    step_deg = 360.0 / n_a
    k = step_mm / step_deg
    places = [(30 + 80 * i + rng.uniform(-10, 10), rng.uniform(10, 38)) for i in range(4)]

    def holed(which):
        empty = np.zeros((n_a, z.size), bool)
        ang = np.arange(n_a) * step_deg
        for a, zz in which:
            da = (ang[:, None] - a + 180) % 360 - 180
            empty |= np.hypot(da * k, z[None, :] - zz) <= d / 2
        return empty

    golden = holed(places[:3])                    # the golden lacks the 4th place
    part = holed([places[0], places[2], places[3]])  # the 2nd not punched, the 4th extra
    a0, z0 = places[2]
    lost = slice(int(a0 / step_deg), int(a0 / step_deg) + max(3, int(8 / step_mm)))
    part[lost, int(z0 / dz):int(z0 / dz) + 30] = True  # the line lost from the 3rd down
    covered = np.ones(n_a, bool)
    rows = [HoleMatch(0, *places[0], 5.0, 0.1, "ok", 0),
            HoleMatch(1, *places[1], float("nan"), float("nan"), "missing", 1),
            HoleMatch(2, *places[2], float("nan"), float("nan"), "missing", 2),
            HoleMatch(3, *places[3], 5.0, float("nan"), "extra")]
    out = settle_by_surface(rows, part, golden, covered, step_deg, z, k, d)
    assert [r.status for r in out] == ["ok", "missing", "ok", "extra"]
    assert math.isnan(out[2].diameter_mm) and math.isnan(out[2].offset_mm)
    assert [r.hole_id for r in out] == [0, 1, 2, 3]


def test_a_found_hole_where_the_golden_has_a_gap_too_is_not_extra():
    from stages.part.holes import settle_by_surface

    n_a, z = 720, 0.5 * np.arange(80)
    golden = np.zeros((n_a, z.size), bool)
    golden[100:104, 30:50] = True                 # a gap the golden did not keep as a hole
    part = golden.copy()
    row = HoleMatch(0, 102 * 0.5, 20.0, 5.0, float("nan"), "extra")
    out = settle_by_surface([row], part, golden, np.ones(n_a, bool), 0.5, z, 2.0, 5.0)
    assert out[0].status == "ok" and out[0].diameter_mm == 5.0


def test_a_hole_between_two_coarse_frames_is_looked_at_on_both():
    """At the demo's 3.9 mm a frame a 5 mm hole's centre may lie 1.95 mm
    from the nearest profile, outside the core looked at: the cells that
    overlap the core count."""
    from stages.part.holes import void_fraction

    n_a, step_deg, k = 400, 0.9, 3.9 / 0.9
    z = 0.8 * np.arange(60)
    empty = np.zeros((n_a, z.size), bool)
    empty[100:102, 20:27] = True                  # the hole, seen by two profiles
    share = void_fraction(empty, np.ones(n_a, bool), step_deg, z, k, 100.5 * step_deg,
                          float(z[23]), 1.5)
    assert share > 0.5
    assert void_fraction(np.zeros_like(empty), np.ones(n_a, bool), step_deg, z, k,
                         100.5 * step_deg, float(z[23]), 1.5) == 0.0


def _ragged_gap_heights(s_mm, zc, radius, jitter_mm, rng, stored_phase, rect_phase):
    """A profile's heights past a gap where the line faded out (a highlight
    blinding a dimple): on average a circle's chord, but each end where the
    light happened to fail, up to ``jitter_mm`` off it."""
    z = profile_heights(0.0, 0.0, 0.0, stored_phase, rect_phase)
    if abs(s_mm) >= radius:
        return z
    half = np.sqrt(radius ** 2 - s_mm ** 2)
    lo = zc - half + rng.uniform(-jitter_mm, jitter_mm)
    hi = zc + half + rng.uniform(-jitter_mm, jitter_mm)
    return z[(z < lo) | (z > hi)]


@pytest.mark.parametrize("seed", range(8))
def test_a_gap_whose_edge_is_no_circle_is_no_hole(seed):
    """Of two empty regions of a hole's size and outline on the map, the
    one whose ends, profile by profile, lie on a circle is a hole; the one
    whose ends lie tenths of a mm to a mm off any circle (the line lost
    inside a dimple: golden layout 3003 of benchmarks/randomparts.py) is
    not. The old refinement kept the second, with its equal-area size, and
    the golden expected it on every part (4 holes missing, a diameter off).
    Diameters 2.5 to 5 mm; each end off its circle by up to 0.5 to 1 mm."""
    from stages.part.holes import refine_holes
    rng = np.random.default_rng([seed, 41])
    n_frames, dzbin = 400, 0.2
    z_bins = 0.1 + dzbin * np.arange(200)
    ang = np.arange(n_frames) * (360.0 / n_frames)
    r_hole, r_gap = rng.uniform(1.25, 2.5, 2)
    jitter = rng.uniform(0.5, 1.0)
    hole, gap = (100.0 + rng.uniform(), 15.0, r_hole), (260.0 + rng.uniform(), 25.0, r_gap)
    heights, bins = [], []
    for a in range(n_frames):
        sp, rp = rng.uniform(), rng.uniform()
        z = profile_heights(0.0, 0.0, 0.0, sp, rp)
        ds = (a - hole[0]) * STEP
        if abs(ds) < hole[2]:
            z = np.intersect1d(z, profile_heights(ds, hole[1], hole[2], sp, rp))
        ds = (a - gap[0]) * STEP
        if abs(ds) < gap[2]:
            z = np.intersect1d(z, _ragged_gap_heights(ds, gap[1], gap[2], jitter, rng, sp, rp))
        heights.append(z)
        bins.append(np.full(z.size, a))
    point_z, point_a = np.concatenate(heights), np.concatenate(bins)
    empty = np.ones((n_frames, z_bins.size), bool)
    j = np.floor(point_z / dzbin).astype(int)
    keep = (j >= 0) & (j < z_bins.size)
    empty[point_a[keep], j[keep]] = False
    empty[:, :2] = empty[:, -2:] = True
    params = HoleParams(min_diameter_mm=1.5, max_aspect=3.0, min_fill=0.4)
    found, _ = find_holes(empty, z_bins, ang, STEP, dzbin, params)
    # both regions pass the map's shape checks (these loose ones): only
    # their edges in the profiles tell them apart
    assert len(found) == 2, [(round(h.frame), round(h.z_mm, 1)) for h in found]
    order = np.argsort(point_a, kind="stable")
    starts = np.searchsorted(point_a[order], np.arange(n_frames + 1))
    refined = refine_holes(found, point_z, order, starts, ang, STEP, ROW, params)
    assert len(refined) == 1
    assert abs(refined[0].frame - hole[0]) * STEP < 0.1
    assert abs(refined[0].diameter_mm - 2 * hole[2]) < 0.05
