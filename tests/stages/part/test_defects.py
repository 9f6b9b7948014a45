"""Dents and bumps (stages.part.defects) on small synthetic deviation maps
with known answers."""
from __future__ import annotations

import numpy as np
import pytest
from synthetic_maps import ARC, DZ, N_FRAMES, add_dent, grid, noisy

from stages.part.defects import DefectParams, find_defects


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


def test_holes_in_the_map_are_not_defects():
    z, ang = grid()
    dev = noisy(9)
    dev[50:60, 40:60] = np.nan
    dev[:, :5] = np.nan
    assert find_defects(dev, z, ang, ARC, DZ)[0] == []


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


@pytest.mark.parametrize("seed", range(8))
def test_on_a_pool_the_defects_are_those_found_without_one(seed):
    """The scratch filters' lengths and the dents' smoothing run side by
    side on a pool: the defects and labels are those of one thread, on maps
    with a random scratch, dent and bump (places and sizes drawn per seed)."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(100 + seed)
    z, ang = grid()
    dev = noisy(seed)
    dev = add_dent(dev, int(rng.integers(20, 140)), rng.uniform(14, 22), rng.uniform(6, 12),
                   rng.uniform(4, 8), -rng.uniform(0.02, 0.06))
    dev = add_dent(dev, int(rng.integers(200, 340)), rng.uniform(28, 36), rng.uniform(6, 12),
                   rng.uniform(4, 8), rng.uniform(0.02, 0.06))
    f0 = int(rng.integers(150, 300))
    rows = np.abs(z - rng.uniform(24, 26)) <= 0.15 + 1e-9
    dev[f0:f0 + int(rng.integers(30, 60))][:, rows] -= rng.uniform(0.02, 0.05)
    alone, alone_labels = find_defects(dev, z, ang, ARC, DZ)
    with ThreadPoolExecutor(2) as pool:
        pooled, pooled_labels = find_defects(dev, z, ang, ARC, DZ, pool=pool)
    assert pooled == alone and np.array_equal(pooled_labels, alone_labels)
    assert {d.kind for d in alone} >= {"dent", "bump"}
