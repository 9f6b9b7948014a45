"""Dents, bumps and scratches on small synthetic deviation maps with known answers."""
from __future__ import annotations

import numpy as np
import pytest

from stages.part.defects import DefectParams, find_defects
from stages.part.segmentation import frame_span, label_periodic, noise_sigma

ARC = 0.62   # mm per frame
DZ = 0.2     # mm per z bin
N_FRAMES, N_Z = 360, 150
SIGMA = 0.005


def grid():
    z = 10.0 + DZ * np.arange(N_Z)
    ang = np.arange(N_FRAMES) * (360.0 / N_FRAMES)
    return z, ang


def noisy(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, SIGMA, (N_FRAMES, N_Z)).astype(np.float32)


def add_dent(dev, f0, z0, length_mm, width_mm, depth):
    """A raised-cosine dent (or bump) centred on frame f0, height z0 (mm)."""
    z, _ = grid()
    x = (np.arange(N_FRAMES)[:, None] - f0) * ARC
    y = z[None, :] - z0
    inside = (np.abs(x) < length_mm / 2) & (np.abs(y) < width_mm / 2)
    bell = np.clip(np.cos(np.pi * x / length_mm) * np.cos(np.pi * y / width_mm), 0.0, 1.0)
    dev += np.where(inside, depth * bell ** 0.25, 0.0).astype(np.float32)
    return dev


def test_noise_sigma_is_estimated():
    assert noise_sigma(noisy(0)) == pytest.approx(SIGMA, rel=0.05)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_clean_noisy_map_has_no_defects(seed):
    z, ang = grid()
    found, labels = find_defects(noisy(seed), z, ang, ARC, DZ)
    assert found == [] and labels.max() == 0


def test_dent_is_found_with_depth_and_position():
    z, ang = grid()
    dev = add_dent(noisy(4), 100, 25.0, 8.0, 8.0, -0.03)
    found, labels = find_defects(dev, z, ang, ARC, DZ)
    assert [d.kind for d in found] == ["dent"]
    d = found[0]
    assert d.depth_mm == pytest.approx(-0.03, abs=0.01)
    assert abs(d.z_mm - 25.0) < 1.0
    assert abs(d.angle_deg - 100.0) * ARC < 1.0  # 1 deg per frame here
    assert 5.0 < d.length_mm < 11.0 and 5.0 < d.width_mm < 11.0
    assert d.frame_start <= 100 <= d.frame_end
    assert labels[100, np.searchsorted(z, 25.0)] == d.label


def test_bump_is_positive():
    z, ang = grid()
    found, _ = find_defects(add_dent(noisy(5), 200, 30.0, 10.0, 6.0, 0.07), z, ang, ARC, DZ)
    assert [d.kind for d in found] == ["bump"]
    assert found[0].depth_mm == pytest.approx(0.07, abs=0.01)


def test_dent_shorter_than_ten_frames_is_dropped():
    z, ang = grid()
    dev = add_dent(noisy(6), 100, 25.0, 5.5 * ARC, 8.0, -0.05)  # ~5 frames
    found, _ = find_defects(dev, z, ang, ARC, DZ)
    assert found == []
    # the same dent passes a looser persistence rule, so it was seen
    loose = DefectParams(min_frames=3, min_length_mm=0.5)
    assert [d.kind for d in find_defects(dev, z, ang, ARC, DZ, loose)[0]] == ["dent"]


def test_dent_across_the_seam_is_one_defect():
    z, ang = grid()
    dev = add_dent(noisy(7), 0, 25.0, 8.0, 8.0, -0.03)
    dev += add_dent(np.zeros_like(dev), N_FRAMES, 25.0, 8.0, 8.0, -0.03)
    found, _ = find_defects(dev, z, ang, ARC, DZ)
    assert len(found) == 1
    d = found[0]
    assert d.frame_start > d.frame_end  # it crosses the seam
    assert min(d.angle_deg, 360.0 - d.angle_deg) * ARC < 1.0
    assert d.length_mm > 5.0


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


def test_holes_in_the_map_are_not_defects():
    z, ang = grid()
    dev = noisy(9)
    dev[50:60, 40:60] = np.nan
    dev[:, :5] = np.nan
    assert find_defects(dev, z, ang, ARC, DZ)[0] == []


def test_frame_span_and_periodic_labels():
    assert frame_span(np.array([0, 1, 98, 99]), 100, wrap=True) == (98, 1, 4)
    assert frame_span(np.array([3, 4, 7]), 100, wrap=True) == (3, 7, 5)
    m = np.zeros((10, 4), bool)
    m[0, 1] = m[9, 2] = True
    assert label_periodic(m, wrap=True).max() == 1
    assert label_periodic(m, wrap=False).max() == 2


def test_bad_shapes_raise():
    z, ang = grid()
    with pytest.raises(ValueError, match="z_mm"):
        find_defects(noisy(0), z[:-1], ang, ARC, DZ)


def test_offsets_and_leftover_form_are_not_defects():
    z, ang = grid()
    th = np.deg2rad(ang)[:, None]
    form = 0.05 + 0.04 * np.cos(th) + 0.0005 * (z[None, :] - z.mean())  # offset, eccentricity, taper
    dev = add_dent(noisy(10) + form.astype(np.float32), 100, 25.0, 8.0, 8.0, -0.03)
    found, _ = find_defects(dev, z, ang, ARC, DZ)
    assert [d.kind for d in found] == ["dent"]
    assert found[0].depth_mm == pytest.approx(-0.03, abs=0.01)
    raw = DefectParams(detrend=False)
    assert [d.kind for d in find_defects(dev, z, ang, ARC, DZ, raw)[0]] != ["dent"]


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
