"""The vibration estimate must not take the part's own shape for vibration."""
from __future__ import annotations

import numpy as np

from stages.frame.vibration import estimate_shifts, steady_window_frames


def _oval_reference(pulses: int, ovality_mm: float = 0.1) -> np.ndarray:
    theta = 2 * np.pi * np.arange(pulses) / pulses
    x = 247.5 + ovality_mm / 2 * np.cos(2 * theta + 0.4)
    return np.column_stack([x, np.full(pulses, 300.0), np.full(pulses, 450.0)])


def test_an_unshaken_oval_drum_gives_no_shifts_at_any_encoder_step():
    """What leaks of a 0.1 mm oval is the same small amount (0.003 mm) at
    every encoder step, as the thesis's 100 frames of 2500 pulses give."""
    for pulses in (400, 1000, 2500):
        ref = _oval_reference(pulses)
        shifts = estimate_shifts(ref, 4638.0, 1504.0, half_window=steady_window_frames(pulses))
        assert np.ptp(shifts[:, 0]) < 0.004, (pulses, np.ptp(shifts[:, 0]))
    # A window fixed in frames (100) bends with the oval at 1000 pulses.
    fixed = estimate_shifts(_oval_reference(1000), 4638.0, 1504.0, half_window=100)
    assert np.ptp(fixed[:, 0]) > 0.015


def test_shakes_are_still_found():
    pulses = 1000
    ref = _oval_reference(pulses)
    shake = 0.05 * np.random.default_rng(2).standard_normal(pulses)
    ref[:, 0] += shake
    got = estimate_shifts(ref, 4638.0, 1504.0, half_window=steady_window_frames(pulses))
    assert np.sqrt(np.mean((got[:, 0] - shake) ** 2)) < 0.012


def _profiles(rng, frames: int, rows: int, shake: np.ndarray) -> np.ndarray:
    """(frames, rows, 3) turntable-frame points of a drum with dimples along
    the profile and across the frames, each frame moved toward the cameras
    by its ``shake`` (mm), and some rows of each frame lost."""
    k = np.arange(frames)[:, None]
    z = np.linspace(0.0, 250.0, rows)[None, :]
    dimples = -0.6 * np.clip(np.cos(2 * np.pi * z / 16.0) * np.cos(2 * np.pi * k * 0.62 / 16.0),
                             0, None) ** 4
    x = 247.5 + dimples + shake[:, None] + rng.normal(0, 0.01, (frames, rows))
    x[rng.random((frames, rows)) < 0.1] = np.nan
    return np.stack([x, np.zeros_like(x), np.broadcast_to(z, x.shape)], axis=-1)


def _reference(shake: np.ndarray, rng, bad_share: float) -> tuple[np.ndarray, np.ndarray]:
    """The top-edge reference of ``estimate_shifts``; in ``bad_share`` of the
    frames read off another surface 0.5 to 8 mm away (the flange's line lost,
    the cylinder below it read)."""
    ref = np.column_stack([255.5 + shake + rng.normal(0, 0.005, shake.size),
                           np.full(shake.size, 302.5), np.full(shake.size, 441.8)])
    bad = rng.random(shake.size) < bad_share
    ref[bad, 0] -= rng.uniform(0.5, 8.0, bad.sum())
    return ref, bad


def test_shifts_the_profiles_do_not_show_are_not_taken_off():
    """A reference that jumps between two surfaces (layout 3005 of
    benchmarks/randomparts.py: 0.65 mm "shakes" on a still part, and the
    corrected scans failed registration) is not followed: no frame of a
    still part is moved. Ranges fixed before looking: 300 or 2500 frames,
    30 to 70 % of the references off."""
    from stages.frame.vibration import confirm_shifts
    for seed in range(4):
        rng = np.random.default_rng([seed, 5])
        frames = (300, 2500)[seed % 2]
        still = np.zeros(frames)
        ref, _ = _reference(still, rng, rng.uniform(0.3, 0.7))
        shifts = estimate_shifts(ref, 4638.0, 1504.0, circular=frames == 2500,
                                 half_window=steady_window_frames(2500))
        assert np.abs(shifts[:, 0]).max() > 0.3  # what the reference alone claims
        pts = _profiles(rng, frames, 600, still)
        got = confirm_shifts(shifts, [pts[:frames // 2], pts[frames // 2:]],
                             circular=frames == 2500)
        assert np.abs(got).max() == 0.0, seed


def test_real_shakes_are_kept_and_a_few_bad_references_left_out():
    """Shakes of 0.02 to 0.1 mm (1 sigma) that the profiles show are all
    kept; with 1 to 3 % of the references off, only the frames next to
    those lose their correction."""
    from stages.frame.vibration import confirm_shifts
    for seed in range(4):
        rng = np.random.default_rng([seed, 6])
        frames = 1000
        shake = rng.uniform(0.02, 0.1) * rng.standard_normal(frames)
        pts = _profiles(rng, frames, 600, shake)
        ref, _ = _reference(shake, rng, 0.0)
        shifts = estimate_shifts(ref, 4638.0, 1504.0, circular=True,
                                 half_window=steady_window_frames(frames))
        got = confirm_shifts(shifts, [pts], circular=True)
        np.testing.assert_array_equal(got, shifts)
        ref, bad = _reference(shake, rng, rng.uniform(0.01, 0.03))
        shifts = estimate_shifts(ref, 4638.0, 1504.0, circular=True,
                                 half_window=steady_window_frames(frames))
        got = confirm_shifts(shifts, [pts], circular=True)
        near_bad = bad | np.roll(bad, 1) | np.roll(bad, -1)
        assert np.all(got[near_bad & (np.abs(shifts[:, 0]) > 0.3)] == 0.0)
        kept = ~near_bad
        assert np.sqrt(np.mean((got[kept, 0] - shake[kept]) ** 2)) < 0.015, seed


def _confirm_with_numpy(shifts, blocks, circular, tol_mm=0.05, max_contradicted=0.1):
    """``confirm_shifts`` as written with ``np.nanmedian`` (0.11.0), the
    reference its numba median must give bit for bit."""
    import warnings
    shifts = np.array(shifts, dtype=np.float64)
    if not np.any(shifts[:, 0]):
        return shifts
    x = np.concatenate([np.asarray(b)[..., 0] for b in blocks]).astype(np.float64)
    if circular:
        before, after = np.roll(x, 1, axis=0), np.roll(x, -1, axis=0)
        s_before, s_after = np.roll(shifts[:, 0], 1), np.roll(shifts[:, 0], -1)
        idx = np.arange(x.shape[0])
    else:
        before, after = x[:-2], x[2:]
        s_before, s_after = shifts[:-2, 0], shifts[2:, 0]
        x = x[1:-1]
        idx = np.arange(1, shifts.shape[0] - 1)
    second = x - 0.5 * (before + after)
    rows = np.isfinite(second).sum(axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        seen = np.nanmedian(second, axis=1)
    claimed = shifts[idx, 0] - 0.5 * (s_before + s_after)
    checked = rows >= 50
    bad = checked & (np.abs(seen - claimed) > tol_mm)
    if not checked.any():
        return shifts
    if bad.sum() > max_contradicted * checked.sum():
        return np.zeros_like(shifts)
    shifts[idx[bad]] = 0.0
    return shifts


def test_confirmed_shifts_are_those_of_numpys_median():
    """The same shifts kept and dropped as with numpy's nanmedian, on random
    scenes (ranges fixed before looking: 30 to 400 frames, 60 to 700 rows,
    0 to 60 % of the points lost, frames with no point, a tolerance met
    exactly, 0 to 5 % of the references off)."""
    from stages.frame.vibration import confirm_shifts
    for seed in range(12):
        rng = np.random.default_rng([seed, 17])
        frames, rows = int(rng.integers(30, 401)), int(rng.integers(60, 701))
        shake = rng.uniform(0.0, 0.1) * rng.standard_normal(frames)
        pts = _profiles(rng, frames, rows, shake)
        lost = rng.random(pts.shape[:2]) < rng.uniform(0.0, 0.6)
        pts[lost] = np.nan
        pts[rng.random(frames) < 0.05] = np.nan  # whole frames without a point
        ref, _ = _reference(shake, rng, rng.uniform(0.0, 0.05))
        circular = bool(seed % 2)
        shifts = estimate_shifts(ref, 4638.0, 1504.0, circular=circular,
                                 half_window=steady_window_frames(frames))
        cut = int(rng.integers(1, frames))
        blocks = [pts[:cut], pts[cut:]]
        np.testing.assert_array_equal(confirm_shifts(shifts, blocks, circular),
                                      _confirm_with_numpy(shifts, blocks, circular))
        tol = float(rng.uniform(0.0, 0.05))
        np.testing.assert_array_equal(
            confirm_shifts(shifts, blocks, circular, tol_mm=tol, max_contradicted=1.0),
            _confirm_with_numpy(shifts, blocks, circular, tol_mm=tol, max_contradicted=1.0))
