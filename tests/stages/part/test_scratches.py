"""Scratches (stages.part.scratches): found on synthetic deviation maps,
the longer line filters for a shallow groove, and the groove measured
again on its points."""
from __future__ import annotations

import numpy as np
import pytest
from synthetic_maps import ARC, DZ, N_FRAMES, N_Z, grid, noisy

from stages.part.defects import find_defects


def test_scratch_is_found_as_a_scratch():
    z, ang = grid()
    dev = noisy(8)
    zc = 20.0
    rows = np.abs(z - zc) <= 0.15 + 1e-9  # 0.3 mm wide: one or two bins
    dev[150:190][:, rows] -= 0.03
    found, labels = find_defects(dev, z, ang, ARC, DZ)
    assert [d.kind for d in found] == ["scratch"]
    s = found[0]
    assert s.depth_mm == pytest.approx(-0.03, abs=0.01)
    assert abs(s.z_mm - zc) < 0.3
    assert s.width_mm <= 0.6
    assert 30 * ARC < s.length_mm < 50 * ARC
    assert abs(s.angle_deg - 170.0) < 3.0


def test_long_shallow_scratch_needs_the_longer_filters():
    """A groove too shallow for the shortest line filter is integrated by the
    longer ones of the bank; each filter keeps its own false-alarm rate, so
    the clean maps above stay clean with the same bank."""
    from dataclasses import replace as _replace

    from stages.part.scratches import ScratchParams
    z, ang = grid()
    dev = np.random.default_rng(21).normal(0.0, 0.009, (N_FRAMES, N_Z)).astype(np.float32)
    zc = 20.0
    rows = np.abs(z - zc) <= 0.15 + 1e-9
    dev[100:150][:, rows] -= 0.014      # 31 mm long, 1.6 sigma of the bin noise
    short = _replace(ScratchParams(), line_mm=(6.0,))
    assert [d.kind for d in find_defects(dev, z, ang, ARC, DZ, scratch=short)[0]] == []
    found, _ = find_defects(dev, z, ang, ARC, DZ)
    assert [d.kind for d in found] == ["scratch"]
    s = found[0]
    assert abs(s.z_mm - zc) < 0.3
    assert abs(s.angle_deg - 125.0) < 3.0            # 1 deg per frame here
    assert 20.0 < s.length_mm < 45.0


def test_groove_depth_from_points_at_row_step():
    """A 0.3 mm groove in 0.1 mm rows keeps its depth in the points, where
    a 0.2 mm bin's median halves it."""
    from stages.part.scratches import groove_depth
    rng = np.random.default_rng(4)
    n_frames, rows = 40, 120
    z = 10.0 + 0.1 * np.arange(rows) + 0.03
    groove = np.where(np.abs(z - 16.0) <= 0.15, -0.03 * (1 - ((z - 16.0) / 0.15) ** 2), 0.0)
    pz = np.tile(z, n_frames)
    pdev = np.tile(groove, n_frames) + rng.normal(0, 0.004, n_frames * rows)
    pa = np.repeat(np.arange(n_frames), rows)
    order = np.argsort(pa, kind="stable")
    starts = np.searchsorted(pa[order], np.arange(n_frames + 1))
    d = groove_depth(pz, pdev, order, starts, 5, 34, 16.0, 1.0, 0.1)
    assert d == pytest.approx(groove.min(), abs=0.005)
    # through the seam: frames 35..39 then 0..4
    d_seam = groove_depth(pz, pdev, order, starts, 35, 4, 16.0, 1.0, 0.1)
    assert d_seam == pytest.approx(groove.min(), abs=0.006)
    # a 0.2 mm bin (two rows) reads it shallower
    binned = 0.5 * (groove[::2] + groove[1::2])
    assert binned.min() > groove.min() + 0.005


def test_refine_scratch_measures_the_groove_on_its_points():
    """A map-found scratch whose ends and depth the map blurs is measured
    again on its points: depth at row step, ends within a frame or two."""
    from stages.part.scratches import ScratchParams, refine_scratch
    from stages.part.segmentation import Defect
    rng = np.random.default_rng(6)
    n_frames, rows, arc = 300, 200, 0.62
    z = 10.0 + 0.1 * np.arange(rows) + 0.04
    zc, first, last = 20.0, 120, 169          # 50 frames, 31 mm
    groove = np.where(np.abs(z - zc) <= 0.15, -0.03 * (1 - ((z - zc) / 0.15) ** 2), 0.0)
    pz = np.tile(z, n_frames)
    pa = np.repeat(np.arange(n_frames), rows)
    pdev = rng.normal(0, 0.008, pz.size)
    on = (pa >= first) & (pa <= last)
    pdev[on] += np.tile(groove, n_frames)[on]
    order = np.argsort(pa, kind="stable")
    starts = np.searchsorted(pa[order], np.arange(n_frames + 1))
    ang = np.arange(n_frames) * (360.0 / n_frames)
    # as the map would report it: shorter, shifted and shallower
    rough = Defect(label=1, kind="scratch", depth_mm=-0.012, length_mm=25 * arc, width_mm=0.4,
                   area_mm2=10 * arc, frame_start=130, frame_end=154, z_mm=20.05,
                   angle_deg=float(ang[142]))
    d = refine_scratch(rough, pz, pdev, order, starts, ang, arc, 0.1, ScratchParams())
    assert d.depth_mm == pytest.approx(groove.min(), abs=0.006)
    assert abs(d.z_mm - zc) < 0.1
    assert abs(d.frame_start - first) <= 2 and abs(d.frame_end - last) <= 2
    centre_deg = ang[(first + last) // 2] + 0.5 * (360.0 / n_frames)
    assert abs(d.angle_deg - centre_deg) * (arc / (360.0 / n_frames)) < 1.0   # mm
    assert 0.1 <= d.width_mm <= 0.4


def _reference_line_average(local, line_mm, arc, wrap):
    from scipy import ndimage
    nf = max(1, int(round(line_mm / arc)))
    valid = np.isfinite(local)
    mode = "wrap" if wrap else "nearest"
    num = ndimage.uniform_filter1d(np.where(valid, local, 0.0), nf, axis=0, mode=mode)
    den = ndimage.uniform_filter1d(valid.astype(np.float64), nf, axis=0, mode=mode)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~(den >= 0.5)] = np.nan
    return out


def _reference_spread(values, width):
    from scipy import ndimage
    filled = np.where(np.isfinite(values), values, -np.inf)
    out = ndimage.maximum_filter1d(filled, width, axis=1, mode="constant", cval=-np.inf,
                                   origin=(width - 1) // 2)
    return np.where(np.isfinite(out), out, np.nan)


def test_line_filters_equal_scipys():
    # The compiled moving average along the frames and the spread across
    # heights give scipy's values exactly: short and long windows, windows
    # longer than the map, the seam wrapped or not, gaps of any share.
    from stages.part.scratches import _across, _spread, line_average

    rng = np.random.default_rng(21)
    for trial in range(120):
        frames, bins = int(rng.integers(1, 70)), int(rng.integers(1, 9))
        local = rng.normal(size=(frames, bins)) * 10 ** rng.uniform(-3, 0)
        local[rng.random(local.shape) < rng.uniform(0, 0.8)] = np.nan
        line_mm = float(rng.uniform(0.3, 40.0))
        for wrap in (True, False):
            np.testing.assert_array_equal(line_average(local, line_mm, 1.0, wrap),
                                          _reference_line_average(local, line_mm, 1.0, wrap))
        for width in (2, 3, 4):
            np.testing.assert_array_equal(_spread(local, width), _reference_spread(local, width))
            n = bins - width + 1
            want = np.full(local.shape, np.nan)
            if n > 0:
                want[:, :n] = sum(local[:, k:k + n] for k in range(width)) / width
            np.testing.assert_array_equal(_across(local, width), want)
