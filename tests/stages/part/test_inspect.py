"""What the inspection judges: not the rim of the golden's holes."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from stages.part.defects import DefectParams, find_defects
from stages.part.scratches import ScratchParams
from stages.part.inspect import InspectParams, inspectable
from stages.part.register import GoldenReference


def _golden_with_hole(n_a: int = 2500, n_z: int = 300, dz: float = 0.2):
    radius = np.full((n_a, n_z), 247.5, np.float32)
    a = np.arange(n_a)[:, None] * 247.5 * 2 * np.pi / n_a  # arc mm
    z = (np.arange(n_z)[None, :] + 0.5) * dz
    hole = np.hypot(a - 600.0, z - 30.0) < 2.5  # a 5 mm drain hole
    radius[hole] = np.nan
    g = GoldenReference(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), radius,
                        2 * np.pi / n_a, 0.0, dz)
    return g, a, z, hole


def test_a_holes_rim_is_not_judged_so_its_edge_effect_is_no_dent():
    g, a, z, hole = _golden_with_hole()
    rng = np.random.default_rng(1)
    dev = rng.normal(0, 0.004, hole.shape)
    d = np.hypot(a - 600.0, z - 30.0)
    rim = (d >= 2.5) & (d < 3.1)
    dev[rim] -= 0.05  # the rim effect: 0.05 mm low over the first 0.6 mm
    dev[hole] = np.nan
    arc = 247.5 * g.angle_step_rad
    angle_deg = np.degrees(g.angle_rad)
    for guard, expect in ((0.0, 1), (InspectParams().hole_guard_mm, 0)):
        judged = inspectable(dev, g, replace(InspectParams(), hole_guard_mm=guard))
        assert not judged[rim].any() if guard else judged[rim].all()
        found, _ = find_defects(np.where(judged, dev, np.nan), g.z_mm, angle_deg, arc,
                                g.z_step_mm, replace(DefectParams(), min_width_mm=0.4),
                                ScratchParams(), wrap=True)
        assert len([f for f in found if f.kind == "dent"]) == expect, (guard, found)
    # away from the hole everything is judged
    judged = inspectable(dev, g, InspectParams())
    assert judged[d > 4.5].all()


def test_stray_points_far_off_the_golden_are_not_judged():
    """A bin 20 mm off (a lone mismatch in a nearly empty profile) is no
    defect; averaged into a line filter it made deep false scratches."""
    g, a, z, hole = _golden_with_hole()
    rng = np.random.default_rng(2)
    dev = rng.normal(0, 0.004, hole.shape)
    dev[hole] = np.nan
    dev[1200, 100:102] = -20.0
    judged = inspectable(dev, g, InspectParams())
    assert not judged[1200, 100:102].any()
    assert judged[1200, 110] and judged[1199, 100]
    arc = 247.5 * g.angle_step_rad
    found, _ = find_defects(np.where(judged, dev, np.nan), g.z_mm, np.degrees(g.angle_rad), arc,
                            g.z_step_mm, DefectParams(), ScratchParams(), wrap=True)
    assert found == []


def test_a_strip_of_golden_dropouts_does_not_cut_a_bump_in_two():
    """Where the golden's line was lost in a few frames of some rows (a strip
    of dropout patches, each far smaller than a hole), there is no rim to
    keep away from: the bump across the strip is one defect. Guarded like
    a hole's rim, the strip became a band 2.6 mm high where nothing was
    judged, and the bump two defects (layout 3003 of
    benchmarks/randomparts.py: a false bump). Ranges fixed before looking:
    strips 0.6 to 1.2 mm high, 15 to 35 % of their cells empty in patches
    of 1 to 4 cells; bumps 0.07 to 0.14 mm, 10 to 16 mm across."""
    for seed in range(6):
        rng = np.random.default_rng([seed, 7])
        g, a, z, hole = _golden_with_hole()
        radius = g.radius.copy()
        z0 = rng.uniform(35.0, 45.0)
        height = rng.uniform(0.6, 1.2)
        share = rng.uniform(0.15, 0.35)
        in_strip = np.flatnonzero(np.abs(g.z_mm - z0) < height / 2)
        for _ in range(int(share * radius.shape[0] * in_strip.size / 2.5)):
            f, j = rng.integers(0, radius.shape[0]), rng.choice(in_strip)
            radius[f:f + rng.integers(1, 5), j] = np.nan
        g = replace(g, radius=radius)
        arc = 247.5 * g.angle_step_rad
        size = rng.uniform(10.0, 16.0)
        a0 = rng.uniform(800.0, 1200.0)
        dev = rng.normal(0, 0.004, radius.shape)
        bump = rng.uniform(0.07, 0.14) * np.exp(-0.5 * (np.hypot(a - a0, z - z0) / (size / 4)) ** 2)
        dev = np.where(np.isfinite(radius), dev + bump, np.nan)
        judged = inspectable(dev, g, InspectParams(), min_rim_diameter_mm=3.0)
        d = np.hypot(a - 600.0, z - 30.0)
        assert not judged[(d >= 2.5) & (d < 3.1)].any()  # the hole's rim is still kept out
        found, _ = find_defects(np.where(judged, dev, np.nan), g.z_mm, np.degrees(g.angle_rad),
                                arc, g.z_step_mm, DefectParams(), ScratchParams(), wrap=True)
        bumps = [f for f in found if f.kind == "bump"]
        assert len(bumps) == 1 and not [f for f in found if f.kind != "bump"], (seed, found)


def _drum_scan(frames: int, pulses: int, rows_mm: float, noise_mm: float, seed: int):
    """Profiles of the simulator's drum (its geometry alone, no images):
    frame ``k`` at turntable angle ``2 pi k / pulses`` sees part angle
    ``-2 pi k / pulses`` (contract section 3)."""
    from stages.render.drum import DrumSpec
    drum = DrumSpec()
    angles = 2 * np.pi * np.arange(frames) / pulses
    z = np.arange(0.0, drum.height_mm, rows_mm)
    r = drum.radius(-angles[:, None], z[None, :])
    r = r + np.random.default_rng(seed).normal(0, noise_mm, r.shape)
    xyz = np.stack([r, np.zeros_like(r), np.broadcast_to(z, r.shape)], axis=-1)
    xyz[~np.isfinite(r)] = np.nan
    return xyz.astype(np.float32), angles, drum


def test_a_hole_cut_by_a_partial_scans_first_frame_is_neither_found_nor_expected():
    """A partial scan from 0 deg backwards (as benchmarks/randomparts.py
    scans): the holes at 0 deg are cut by its first frame, on the other side
    of 0 deg from the rest of the scan. Neither golden nor part reports a
    row for them; every other hole of the sector is found and matched. The
    old search labelled such a map without its wrap, so the cut piece on the
    359.x deg side was a closed region: an extra hole of 3.3 mm the golden
    "also had" (an ok row with no offset)."""
    from schemas.product import default_product
    from stages.part.inspect import inspect_part, measure_holes
    from stages.part.merge import to_part_frame
    from stages.part.register import GoldenParams, build_golden
    pulses, frames = 2500, 150
    xyz, angles, drum = _drum_scan(frames, pulses, 0.1, 0.003, 1)
    golden = build_golden([to_part_frame(xyz, angles)], 2 * np.pi / pulses,
                          GoldenParams(z_step_mm=0.2))
    golden = replace(golden, holes=measure_holes(xyz, angles, golden))
    first, last = 360.0 - np.degrees(angles[-1]), 360.0
    whole = [h for h in drum.holes()
             if first + 0.7 < (h["angle_deg"] - 1e-9) % 360.0 + (h["angle_deg"] < 1) * 360
             < last - 0.7]
    assert len(whole) == 10 and len(golden.holes) == len(whole), golden.holes
    part, _, _ = _drum_scan(frames, pulses, 0.1, 0.003, 2)
    got = inspect_part(part, angles, golden, default_product("drum"))
    assert [h.status for h in got.holes] == ["ok"] * len(whole), got.holes
    assert all(np.isfinite(h.offset_mm) and h.offset_mm < 0.2 for h in got.holes), got.holes
    assert all(abs(h.diameter_mm - 5.0) < 0.1 for h in got.holes)
    assert got.verdict.verdict == "pass", got.verdict


def test_gaps_too_small_to_measure_do_not_become_the_goldens_holes():
    """Gaps of a few rows in one or two frames (the line lost inside a row
    of dimples: layout 3007 of benchmarks/randomparts.py) are as many as the
    real holes of the sector. The golden records only the holes measured on
    their edges, so its pattern keeps the holes' own size; the old golden
    recorded the gaps too, the pattern's size became the mean of the two
    (3.1 mm) and no hole at all was expected on the parts. Ranges fixed
    from those of layout 3007 (1.05 to 1.26 mm equal-area): 12 to 20 gaps,
    each 2 frames (1.2 mm) by 1 to 1.5 mm, at random places."""
    from stages.part.inspect import golden_holes, measure_holes
    from stages.part.merge import to_part_frame
    from stages.part.register import GoldenParams, build_golden
    pulses, frames = 2500, 150
    for seed in range(2):
        rng = np.random.default_rng([seed, 9])
        xyz, angles, drum = _drum_scan(frames, pulses, 0.1, 0.003, seed)
        z = xyz[0, :, 2]
        for _ in range(rng.integers(12, 21)):
            k = rng.integers(10, frames - 12)
            z0 = rng.uniform(30.0, 240.0)
            xyz[k:k + 2, np.abs(z - z0) < rng.uniform(0.5, 0.75)] = np.nan
        golden = build_golden([to_part_frame(xyz, angles)], 2 * np.pi / pulses,
                              GoldenParams(z_step_mm=0.2))
        golden = replace(golden, holes=measure_holes(xyz, angles, golden))
        nominal = golden_holes(golden)
        assert 8 <= len(nominal) <= 10, (seed, golden.holes)
        assert all(abs(h.diameter_mm - 5.0) < 0.15 for h in nominal), nominal


def test_a_band_the_line_was_lost_in_every_frame_is_noted_not_passed_silently():
    """A part whose rows over a band of heights have no points in any frame
    (the route gave none there) was judged on the rest alone: it passed
    with nothing said of the band. The verdict notes the share of the
    golden's surface not measured and its heights; a whole part gets no
    such note. The band's place is drawn at random."""
    from schemas.product import default_product
    from stages.part.inspect import inspect_part
    from stages.part.merge import to_part_frame
    from stages.part.register import GoldenParams, build_golden
    pulses, frames = 2500, 150
    xyz, angles, drum = _drum_scan(frames, pulses, 0.1, 0.003, 1)
    golden = build_golden([to_part_frame(xyz, angles)], 2 * np.pi / pulses,
                          GoldenParams(z_step_mm=0.2))
    whole, _, _ = _drum_scan(frames, pulses, 0.1, 0.003, 2)
    got = inspect_part(whole, angles, golden, default_product("drum"))
    assert got.unmeasured_fraction < 0.01, got.unmeasured_fraction
    assert not any("not measured on this part" in n for n in got.verdict.notes), got.verdict
    rng = np.random.default_rng(5)
    for _ in range(2):
        part = whole.copy()
        z = np.arange(part.shape[1]) * 0.1  # the rows' heights (_drum_scan)
        lo = float(rng.uniform(20.0, drum.height_mm - 80.0))
        hi = lo + float(rng.uniform(30.0, 60.0))
        band = (z >= lo) & (z < hi)
        part[:, band] = np.nan
        got = inspect_part(part, angles, golden, default_product("drum"))
        share = band.mean()
        assert abs(got.unmeasured_fraction - share) < 0.05, (got.unmeasured_fraction, share)
        note = [n for n in got.verdict.notes if "not measured on this part" in n]
        assert len(note) == 1, got.verdict.notes
        z0, z1 = (float(v) for v in note[0].split("most at z ")[1].split(" mm")[0].split("-"))
        assert abs(z0 - lo) < 2.0 and abs(z1 - hi) < 2.0, (note, lo, hi)


def _inspectable_scipy(dev, golden, params, min_rim_diameter_mm=None):
    """``inspectable`` as it was written with scipy's dilations (0.13.0),
    the reference of the compiled one."""
    import warnings

    from scipy.ndimage import binary_dilation

    from stages.part.inspect import _rims

    with np.errstate(invalid="ignore"):
        slope = np.abs(np.gradient(golden.radius.astype(np.float64), golden.z_step_mm, axis=1))
    steep = np.nan_to_num(slope, nan=0.0) > params.max_surface_slope
    guard = max(int(round(params.steep_guard_mm / golden.z_step_mm)), 0)
    if guard:
        steep = binary_dilation(steep, structure=np.ones((1, 2 * guard + 1), bool))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        resid = dev - np.nanmedian(dev, axis=0, keepdims=True)
        sigma_z = 1.4826 * np.nanmedian(np.abs(resid), axis=0)
        typical = np.nanmedian(sigma_z)
    noisy = np.nan_to_num(sigma_z, nan=np.inf) > params.noisy_band_factor * typical
    rim = np.zeros(dev.shape, bool)
    if params.hole_guard_mm > 0:
        ga = max(int(round(params.hole_guard_mm / golden.arc_mm)), 0)
        gz = max(int(round(params.hole_guard_mm / golden.z_step_mm)), 0)
        empty = _rims(~np.isfinite(golden.radius), golden,
                      params.holes.min_diameter_mm if min_rim_diameter_mm is None
                      else min_rim_diameter_mm)
        rim = binary_dilation(empty, structure=np.ones((1, 2 * gz + 1), bool)) if gz else empty
        if ga:
            padded = np.concatenate([rim[-ga:], rim, rim[:ga]])
            rim = binary_dilation(padded, structure=np.ones((2 * ga + 1, 1), bool))[ga:-ga]
        rim &= np.isfinite(golden.radius)
    with np.errstate(invalid="ignore"):
        gross = np.abs(dev) > params.gross_mm
    return ~steep & ~noisy[None, :] & ~rim & ~gross


def test_inspectable_is_the_scipy_formula_and_its_golden_part_may_be_made_first():
    """Random goldens (holes, dropouts, a step, the part's ends) and maps
    (noisy bands, stray points): the compiled dilations judge the same bins
    as scipy's, and ``golden_inspectable`` made beforehand (as
    ``inspect_part`` does beside the registration) changes nothing."""
    from stages.part.inspect import golden_inspectable

    for seed in range(4):
        rng = np.random.default_rng([seed, 17])
        n_a, n_z = int(rng.integers(200, 600)), int(rng.integers(80, 200))
        radius = np.full((n_a, n_z), 247.5, np.float32)
        radius[:, int(n_z * rng.uniform(0.3, 0.7)):] += 2.0  # a step face
        radius[:, :int(rng.integers(1, 6))] = np.nan  # off the part
        for _ in range(int(rng.integers(2, 8))):  # holes and dropouts
            f, j = rng.integers(0, n_a), rng.integers(0, n_z)
            radius[f:f + rng.integers(1, 30), j:j + rng.integers(1, 30)] = np.nan
        g = GoldenReference(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), radius,
                            2 * np.pi / n_a * rng.uniform(0.5, 4), 0.0, rng.uniform(0.1, 0.5))
        dev = rng.normal(0, 0.004, radius.shape)
        dev[:, rng.integers(0, n_z, 3)] *= 5  # noisy bands
        dev[rng.integers(0, n_a, 5), rng.integers(0, n_z, 5)] = 10.0  # stray points
        dev[~np.isfinite(radius)] = np.nan
        for rim_mm in (None, 3.0):
            for params in (InspectParams(), replace(InspectParams(), hole_guard_mm=0.0),
                           replace(InspectParams(), steep_guard_mm=0.0, hole_guard_mm=2.5)):
                want = _inspectable_scipy(dev, g, params, rim_mm)
                np.testing.assert_array_equal(inspectable(dev, g, params, rim_mm), want)
                first = golden_inspectable(g, params, rim_mm)
                np.testing.assert_array_equal(inspectable(dev, g, params, rim_mm, first), want)
