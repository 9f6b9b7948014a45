"""A line on a bright highlight's flank: no local maximum of the row, only a
shoulder (``ClassicalParams.shoulder_reach_px``).

Each scene (ranges fixed before looking at any result): a straight line
(amplitude 40-120 grey, sigma 1.3-2.0 px, slope +-0.02 px/row) over a
background of 15-35 grey, with Gaussian noise of 1.5 grey; over rows 60-160
a broad highlight (sigma 5-9 px, 1.2-2 times full scale before clipping,
so its top saturates) whose centre lies 1.7-2.3 of its sigmas to one side of
the line: the line rides on its falling flank.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from stages.frame.detect import flags as F
from stages.frame.detect.classical import ClassicalParams, detect_line

ROWS, COLS = 220, 200
FIRST, LAST = 60, 160
SEEDS = range(30)
#: Shoulders on (``ClassicalParams.shoulder_reach_px``, as by default).
ON = ClassicalParams(shoulder_reach_px=48)


def _pixel_gauss(x: np.ndarray, c: float, s: float) -> np.ndarray:
    """A Gaussian of peak 1 integrated over each pixel."""
    return (ndtr((x + 0.5 - c) / s) - ndtr((x - 0.5 - c) / s)) * np.sqrt(2 * np.pi) * s


def scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.arange(COLS, dtype=float)
    c0, slope = rng.uniform(90, 110), rng.uniform(-0.02, 0.02)
    amp, sig, bg = rng.uniform(40, 120), rng.uniform(1.3, 2.0), rng.uniform(15, 35)
    sig_h, t = rng.uniform(5.0, 9.0), rng.uniform(1.7, 2.3)
    height, side = rng.uniform(1.2, 2.0) * 255, rng.choice([-1, 1])
    img = np.empty((ROWS, COLS))
    c = c0 + slope * np.arange(ROWS)
    for r in range(ROWS):
        row = bg + amp * _pixel_gauss(x, c[r], sig)
        if FIRST <= r < LAST:
            row = row + height * np.exp(-0.5 * ((x - c[r] - side * t * sig_h) / sig_h) ** 2)
        img[r] = row + rng.normal(0.0, 1.5, COLS)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), c


def _judge(params: ClassicalParams) -> tuple[np.ndarray, np.ndarray, int]:
    """Per seed: the share of the highlight's rows with a centre within 1 px,
    the longest run of rows without one; and over all seeds the rows off
    the line by more than 1 px that are trusted (not HELD or SATURATED)."""
    cov, runs, trusted_off = [], [], 0
    for seed in SEEDS:
        img, c = scene(seed)
        det = detect_line(img, params)
        hit = np.abs(det.centre - c) <= 1.0
        run = best = 0
        for h in hit[FIRST:LAST]:
            run = 0 if h else run + 1
            best = max(best, run)
        cov.append(hit[FIRST:LAST].mean())
        runs.append(best)
        off = np.isfinite(det.centre) & ~hit & ((det.flags & (F.HELD | F.SATURATED)) == 0)
        trusted_off += int(off.sum())
    return np.array(cov), np.array(runs), trusted_off


def test_a_line_on_a_highlights_flank_is_followed():
    cov, runs, trusted_off = _judge(ON)
    # Without shoulders the path takes a gap (or the highlight) over nearly
    # all of these scenes: median coverage 0, 25 of 30 with a missed run.
    assert np.median(cov) >= 0.95, (np.round(cov, 2).tolist())
    assert np.sum(runs < 8) >= 18, runs.tolist()


@pytest.mark.xfail(strict=True, reason=(
    "detector gap: a path bridged over a highlight by shoulders can step onto the highlight's "
    "own (unclipped) peak for some rows and trust it: 264 rows over the 30 scenes are off the "
    "line by more than 1 px and neither HELD nor SATURATED, against 214 without shoulders"))
def test_shoulders_trust_no_more_rows_off_the_line():
    on, off = _judge(ON)[2], _judge(ClassicalParams(shoulder_reach_px=0))[2]
    assert on <= off, (on, off)


@pytest.mark.xfail(strict=True, reason=(
    "detector gap: the same bridging: on scene 5, rows 82 and 151 gain a centre more than "
    "1 px off the line that is not HELD"))
def test_shoulder_rows_are_held():
    """A centre found on a shoulder is pulled by the flank's curvature: it
    is never trusted for stereo (the other camera repairs the row)."""
    for seed in list(SEEDS)[:10]:
        img, c = scene(seed)
        with_sh = detect_line(img, ON)
        without = detect_line(img, ClassicalParams(shoulder_reach_px=0))
        gained = np.isfinite(with_sh.centre) & ~np.isfinite(without.centre)
        rows = np.flatnonzero(gained & ((with_sh.flags & F.HELD) == 0)
                              & ~(np.abs(with_sh.centre - c) <= 1.0))
        assert rows.size == 0, (seed, rows.tolist())


def test_a_plain_line_gets_no_shoulder():
    """Without a highlight nothing changes: the same centres and flags."""
    for seed in list(SEEDS)[:10]:
        img, c = scene(seed)
        plain = img[:FIRST]
        a = detect_line(plain, ON)
        b = detect_line(plain, ClassicalParams(shoulder_reach_px=0))
        np.testing.assert_array_equal(a.flags, b.flags)
        np.testing.assert_allclose(a.centre, b.centre, atol=1e-9, equal_nan=True)
