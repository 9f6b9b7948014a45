"""The classical detector (thesis chapter 4) on constructed images.

Every image is built here from numbers: a background of ``BG`` grey, a laser
line of Gaussian sigma ``SIGMA`` px and peak ``PEAK`` grey integrated over
each pixel's width, whose centre drifts slowly from row to row (so that every
subpixel phase occurs), the special case of one test added on top, light
noise from a fixed seed, then 8-bit quantisation. Parameters are the
defaults of :class:`ClassicalParams` throughout.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from stages.frame.detect import flags as F
from stages.frame.detect.classical import ClassicalParams, LineDetection, detect_line
from stages.frame.detect.subpixel import _solve_sym5, centroid, clipped_centre, fit_gaussian

ROWS, COLS = 60, 80
BG = 20.0
PEAK = 150.0
SIGMA = 1.4
NOISE = 1.0            # grey, 1 sigma
C0, DRIFT = 35.3, 0.07  # px, px per row
PARAMS = ClassicalParams()
UNTRUSTED = F.HELD | F.SATURATED


# -- construction -------------------------------------------------------------------------------
def pixel_gauss(centre: float, sigma: float, cols: int = COLS) -> np.ndarray:
    """A unit-peak Gaussian integrated over each pixel [i - 0.5, i + 0.5]."""
    x = np.arange(cols)
    return (ndtr((x + 0.5 - centre) / sigma) - ndtr((x - 0.5 - centre) / sigma)) \
        * sigma * np.sqrt(2 * np.pi)


def line_centres(rows: int = ROWS) -> np.ndarray:
    return C0 + DRIFT * np.arange(rows)


def line_image(centres: np.ndarray, peak: float = PEAK, sigma: float = SIGMA,
               present: np.ndarray | None = None) -> np.ndarray:
    """Noise-free float image of the line (grey), no line where not ``present``."""
    img = np.full((centres.size, COLS), BG)
    for r, c in enumerate(centres):
        if present is None or present[r]:
            img[r] += peak * pixel_gauss(c, sigma)
    return img


def expose(img: np.ndarray, seed: int = 0) -> np.ndarray:
    """Light noise with a fixed seed, then 8-bit quantisation (clipped)."""
    noisy = img + np.random.default_rng(seed).normal(0.0, NOISE, img.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def band(lo: int, hi: int) -> np.ndarray:
    m = np.zeros(ROWS, bool)
    m[lo:hi] = True
    return m


def assert_on_line(det: LineDetection, truth: np.ndarray, rows: np.ndarray, tol: float = 0.05):
    err = det.centre[rows] - truth[rows]
    bad = np.flatnonzero(rows)[~(np.abs(err) < tol)]
    assert bad.size == 0, (f"rows {bad.tolist()} off the line by more than {tol} px: "
                           f"centre {det.centre[bad].round(3).tolist()} vs "
                           f"{truth[bad].round(3).tolist()}, flags {det.flags[bad].tolist()}")


def assert_flags(det: LineDetection, rows: np.ndarray, value: int):
    got = det.flags[rows]
    bad = np.flatnonzero(rows)[got != value]
    assert bad.size == 0, f"rows {bad.tolist()} have flags {det.flags[bad].tolist()}, expected {value}"


# -- the special cases ----------------------------------------------------------------------------
def case_plain():
    c = line_centres()
    return expose(line_image(c)), c


def case_beside(rows=(25, 45), offset=25.0, peak=230.0, sigma=1.0, hole=None):
    """(1) A narrow highlight brighter than the line, ``offset`` px beside it
    over a band of rows, at a fixed column (camera-fixed)."""
    c = line_centres()
    present = None
    if hole is not None:
        present = ~band(*hole)
    img = line_image(c, present=present)
    col = c[rows[0]] + offset
    img[rows[0]:rows[1]] += peak * pixel_gauss(col, sigma)[None, :]
    return expose(img), c


def case_merged(rows=(25, 35), sigma=6.0, peak=255.0):
    """(2) A broad saturating highlight centred on the line over 10 rows."""
    c = line_centres()
    img = line_image(c)
    x = np.arange(COLS)
    col = c[(rows[0] + rows[1]) // 2]
    img[rows[0]:rows[1]] += peak * np.exp(-0.5 * ((x - col) / sigma) ** 2)[None, :]
    return expose(img), c


def case_hole(rows=(25, 33)):
    """(3) No line over 8 rows (dark: background only)."""
    c = line_centres()
    return expose(line_image(c, present=~band(*rows))), c


def case_jump(at=35, step=20.0):
    """(4) A height jump of ``step`` px (outside the +-10 px window) at row ``at``."""
    c = line_centres()
    c[at:] += step
    return expose(line_image(c)), c


def case_broad(rows=(22, 37), offset=12.0, sigma=12.0, peak=220.0, line_peak=80.0):
    """(5) A sharp laser peak beside a broad highlight that is brighter than
    it (both its amplitude and its brightest pixel), ``offset`` px away."""
    c = line_centres()
    img = line_image(c, peak=line_peak)
    x = np.arange(COLS)
    col = c[(rows[0] + rows[1]) // 2] + offset
    img[rows[0]:rows[1]] += peak * np.exp(-0.5 * ((x - col) / sigma) ** 2)[None, :]
    return expose(img), c


def case_double(rows=(20, 40), split=3.0, sigma=SIGMA, peak=100.0):
    """(6) A diffused line: two peaks ``split`` px apart (each of ``peak``)
    over a band of rows, centred on the line."""
    c = line_centres()
    img = line_image(c)
    for r in range(*rows):
        img[r] = BG + peak * (pixel_gauss(c[r] - split / 2, sigma) + pixel_gauss(c[r] + split / 2, sigma))
    return expose(img), c


# -- tests ---------------------------------------------------------------------------------------
def test_plain_line():
    img, c = case_plain()
    det = detect_line(img, PARAMS)
    assert det.centre.shape == (ROWS,) and det.flags.dtype == np.uint16
    assert_flags(det, band(0, ROWS), 0)
    assert_on_line(det, c, band(0, ROWS), 0.05)
    # The fit's sigma is the line's (a pixel-integrated sigma of 1.4 px is
    # sqrt(1.4^2 + 1/12) = 1.43 px) and its amplitude about the peak.
    np.testing.assert_allclose(np.median(det.width), np.hypot(SIGMA, np.sqrt(1 / 12)), atol=0.05)
    assert abs(np.median(det.peak) - PEAK) < 0.05 * PEAK


def test_highlight_beside_the_line_is_ignored():
    img, c = case_beside()
    hl = band(25, 45)
    # The construction: in the band the brightest pixel is the highlight's.
    assert np.all(np.abs(np.argmax(img[hl], axis=1) - (c[25] + 25)) < 1)
    det = detect_line(img, PARAMS)
    assert_flags(det, band(0, ROWS), 0)
    assert_on_line(det, c, band(0, ROWS), 0.05)


def test_hole_beside_a_highlight_stays_a_hole():
    img, c = case_beside(rows=(22, 40), hole=(28, 34))
    det = detect_line(img, PARAMS)
    hole = band(28, 34)
    assert_flags(det, hole, F.HOLE)
    assert np.all(np.isnan(det.centre[hole]))
    assert_on_line(det, c, ~hole, 0.05)


def case_clipped_beside_broad(rows=(10, 40), gap=3.5, sigma=8.0, peak=200.0):
    """A clipped (saturated) line with a broad, unclipped highlight starting
    ``gap`` px to its right over a band of rows, as on a drum's bright band:
    half the clip level lies inside the highlight."""
    c = line_centres()
    img = line_image(c)
    x = np.arange(COLS)
    for r in range(*rows):
        img[r] += 450.0 * pixel_gauss(c[r], SIGMA)  # clipped at 255 on 8 bits
        img[r] += peak * np.exp(-0.5 * np.maximum(x - (c[r] + gap + sigma), 0) ** 2
                                / sigma ** 2) * (x > c[r] + gap)
    return expose(img), c


def test_clipped_line_beside_a_broad_highlight_keeps_the_track():
    """The clipped centre's flanks stop where the profile rises again; the
    highlight used to drag the centre (and the track) 5 px toward it, and
    when it ended the line, now off the track and seen in the rows before,
    was taken for a camera-fixed highlight and lost for good."""
    img, c = case_clipped_beside_broad()
    band_rows = band(10, 40)
    assert np.all(img[band_rows].max(axis=1) == 255)  # the construction: clipped
    det = detect_line(img, PARAMS)
    err = np.abs(det.centre[band_rows] - c[band_rows])
    assert np.median(err) < 0.2 and np.mean(err < 1.0) >= 0.9, det.centre[band_rows]
    after = band(40, ROWS)
    assert_flags(det, after, 0)
    assert_on_line(det, c, after, 0.05)


def test_clipped_centre_stops_at_a_rising_neighbour():
    row = _clipped(20.0, 255.0)
    plain = clipped_centre(row, 20.0, BG, 12)
    beside = row.copy()
    beside[24:] = np.maximum(beside[24:], 200.0)  # a broad bright neighbour from col 24
    assert abs(clipped_centre(beside, 20.0, BG, 12) - plain) < 0.3
    assert abs(plain - 20.0) < 0.05


def test_clipped_line_on_a_broad_highlight_is_centred_on_its_plateau():
    """A saturated line on a broad highlight to one side (a random layout's
    merged glare: 3006's drum lost a third of its height where both cameras
    saw the line so). One flank stays above half the peak's height far out,
    and the centroid over the flanks slid 2-3 px toward the highlight; the
    plateau's edges are the line's own. Line, highlight and noise drawn over
    ranges fixed beforehand."""
    rng = np.random.default_rng(3)
    x = np.arange(80, dtype=np.float64)
    errs = []
    for _ in range(200):
        c = 40.0 + rng.uniform(-0.5, 0.5)
        line = rng.uniform(250, 600) * np.exp(-0.5 * ((x - c) / rng.uniform(1.2, 2.5)) ** 2)
        off = rng.choice([-1.0, 1.0]) * rng.uniform(3, 15)
        glare = rng.uniform(60, 180) * np.exp(-0.5 * ((x - c - off) / rng.uniform(6, 20)) ** 2)
        row = np.round(np.minimum(BG + line + glare + rng.normal(0, 1.0, x.size), 255.0))
        errs.append(abs(clipped_centre(row.astype(np.float32), float(np.rint(c)), BG, 12) - c))
    errs = np.asarray(errs)
    assert np.mean(errs < 1.0) >= 0.95 and np.median(errs) < 0.3, np.sort(errs)[-20:]


def test_merged_saturated_highlight_is_held():
    img, c = case_merged()
    merged = band(25, 35)
    assert np.all(img[merged].max(axis=1) == 255)   # the construction: clipped
    det = detect_line(img, PARAMS)
    # Not reported as a good centre: untrusted (HELD or SATURATED) or none.
    trusted = ((det.flags[merged] & UNTRUSTED) == 0) & np.isfinite(det.centre[merged])
    assert not trusted.any(), (f"rows {np.flatnonzero(merged)[trusted].tolist()} reported as good: "
                               f"centre {det.centre[merged][trusted]}, flags {det.flags[merged][trusted]}")
    # Re-acquired after it (and unaffected before).
    assert_flags(det, ~merged, 0)
    assert_on_line(det, c, ~merged, 0.05)


def test_hole_is_flagged_and_tracking_resumes():
    img, c = case_hole()
    hole = band(25, 33)
    det = detect_line(img, PARAMS)
    assert_flags(det, hole, F.HOLE)
    assert np.all(np.isnan(det.centre[hole]))
    assert_flags(det, ~hole, 0)
    assert_on_line(det, c, ~hole, 0.05)


def test_height_jump_widens_the_search_once():
    img, c = case_jump()
    assert 20.0 > PARAMS.window_px
    det = detect_line(img, PARAMS)
    assert det.flags[35] & F.WIDENED, f"row 35 flags {det.flags[35]}"
    assert_flags(det, band(0, 35), 0)
    assert_flags(det, band(36, ROWS), 0)
    assert_on_line(det, c, band(0, ROWS), 0.05)


@pytest.mark.parametrize("seed", range(8))
def test_height_step_lit_on_both_sides_for_a_few_rows_is_followed(seed):
    """A height step seen at a slant: the line fades at the old place over
    the few rows on which it already rises at the new one (the Horus
    photograph's bust, 17 and 28 px steps lit together on 4-6 rows). Where
    only a step with nothing lit at both places counted as one, the path
    stayed on the fading old place and then skipped 30 rows (the re-
    acquisition's wait), cheaper than the jump (92.3 % of the photograph's
    rows). Steps, overlaps and sides drawn over ranges fixed here."""
    rng = np.random.default_rng(seed)
    rows, cols, at = 240, 160, 100
    step = rng.uniform(14.0, 40.0) * rng.choice([-1.0, 1.0])
    overlap = int(rng.integers(2, 5))        # rows lit at both places (<= one FWHM)
    c = 80.3 + 0.05 * np.arange(rows)
    new = c + step
    img = np.full((rows, cols), BG)
    for r in range(rows):
        # The old place fades over the overlap as the new one rises.
        f = np.clip((r - at + 0.5) / overlap, 0.0, 1.0) if overlap else float(r >= at)
        if r < at + overlap:
            img[r] += PEAK * (1.0 - 0.7 * f) * pixel_gauss(c[r], SIGMA, cols)
        if r >= at:
            img[r] += PEAK * (0.3 + 0.7 * f) * pixel_gauss(new[r], SIGMA, cols)
    det = detect_line(expose(img, seed), PARAMS)
    after = np.arange(at + overlap, rows)
    assert np.all(np.abs(det.centre[after] - new[after]) < 0.1), \
        (step, overlap, np.flatnonzero(~(np.abs(det.centre[after] - new[after]) < 0.1))[:5] + at + overlap)
    assert np.all(np.abs(det.centre[:at] - c[:at]) < 0.1), (step, overlap)


def _resumed_line(rows=400, cols=200, gap=(80, 130), far=110.0, blob=None):
    """A line at ~40 px that stops at ``gap`` and resumes ``far`` px off (a
    second surface); ``blob``: (row0, row1, col) a short narrow spot in the gap."""
    c = 40.3 + 0.05 * np.arange(rows)
    c[gap[1]:] += far
    img = np.full((rows, cols), BG)
    for r in range(rows):
        if not gap[0] <= r < gap[1]:
            img[r] += PEAK * pixel_gauss(c[r], SIGMA, cols)
    if blob is not None:
        for r in range(blob[0], blob[1]):
            img[r] += PEAK * pixel_gauss(blob[2], SIGMA, cols)
    return expose(img), c


def test_line_resuming_far_off_after_a_gap_is_reacquired():
    """The greedy tracker re-seeded only on its acquisition rows; the path
    takes the line back from its first row after the gap."""
    img, c = _resumed_line()
    assert 110 > PARAMS.step_free_px + PARAMS.jump_knee_px
    det = detect_line(img, PARAMS)
    assert np.all(det.flags[80:130] & F.HOLE)
    found = np.isfinite(det.centre)
    assert np.all(found[:80]) and np.all(found[130:])
    assert np.all(np.abs(det.centre[found] - c[found]) < 0.05)
    assert det.flags[130] & F.WIDENED, f"row 130 flags {det.flags[130]}"
    assert_flags(det, np.arange(400) > 130, 0)


def test_short_spot_in_a_gap_is_not_the_line():
    img, c = _resumed_line(far=0.0, blob=(118, 123, 150.0))
    det = detect_line(img, PARAMS)
    assert np.all(np.isnan(det.centre[80:130]))
    assert np.all(np.abs(det.centre[130:] - c[130:]) < 0.05)


def test_wider_fit_window_lowers_the_centre_noise():
    # 600 rows of a plain line in heavier noise: the default window (1.3
    # smoothed line widths) against the flanks-only window of 0.3.x.
    rows = 600
    c = C0 + 0.013 * np.arange(rows)           # every subpixel phase
    img = np.full((rows, COLS), BG)
    for r in range(rows):
        img[r] += PEAK * pixel_gauss(c[r], SIGMA)
    noisy = np.clip(np.rint(img + np.random.default_rng(5).normal(0, 3.0, img.shape)), 0, 255)
    noisy = noisy.astype(np.uint8)
    wide = detect_line(noisy, PARAMS)
    narrow = detect_line(noisy, ClassicalParams(fit_span=0.0))
    e_wide, e_narrow = wide.centre - c, narrow.centre - c
    assert np.all(np.isfinite(e_wide)) and np.all(np.isfinite(e_narrow))
    assert abs(e_wide.mean()) < 0.01
    # white-noise Cramer-Rao bound of the centre alone: sigma_n / A sqrt(2 s / sqrt(pi))
    crlb = 3.0 / PEAK * np.sqrt(2 * SIGMA / np.sqrt(np.pi))
    assert e_wide.std() < 0.93 * e_narrow.std(), (e_wide.std(), e_narrow.std())
    assert e_wide.std() < 1.2 * crlb, (e_wide.std(), crlb)


def test_sharp_peak_beside_broad_brighter_highlight_is_chosen():
    img, c = case_broad()
    hl = band(22, 37)
    # The construction: in the band the brightest pixel is the highlight's, not the line's.
    assert np.all(np.abs(np.argmax(img[hl], axis=1) - c[hl]) > 8)
    det = detect_line(img, PARAMS)
    assert_flags(det, band(0, ROWS), 0)
    assert_on_line(det, c, hl, 0.1)
    assert_on_line(det, c, ~hl, 0.05)


def test_line_on_a_broad_unclipped_highlight_stays_on_the_path():
    """A line centred on a broad highlight (not clipped) is a narrow peak on
    a wide pedestal: its half height, against the pedestal's flanks, reads
    it about three line widths wide, a width the path charges more for than
    a gap. Its top is the line's: the path keeps it, centred on the line,
    and HELD (the highlight's curved flanks pull the fit by tenths of a px
    where it is off the line's centre; the other camera repairs the row)."""
    rows = 120
    c = C0 + 0.03 * np.arange(rows)
    img = line_image(c, peak=60.0)
    x = np.arange(COLS)
    hl = np.zeros(rows, bool)
    hl[40:80] = True
    img[hl] += 130.0 * np.exp(-0.5 * ((x - c[60]) / 11.0) ** 2)[None, :]
    img = expose(img)
    assert img[hl].max() < PARAMS.saturation_grey   # not clipped
    det = detect_line(img, PARAMS)
    assert_on_line(det, c, hl, 0.2)
    assert np.all(det.flags[hl] & F.HELD)
    assert_on_line(det, c, ~hl, 0.1)   # a dimmer line than PEAK: noisier


def _double_checks(img, c):
    dbl = band(20, 40)
    det = detect_line(img, PARAMS)
    missing = np.flatnonzero(dbl)[(det.flags[dbl] & F.DOUBLE) == 0]
    assert missing.size == 0, f"rows {missing.tolist()} not flagged DOUBLE: {det.flags[missing].tolist()}"
    assert_on_line(det, c, dbl, 0.15)
    assert_flags(det, ~dbl, 0)
    assert_on_line(det, c, ~dbl, 0.05)


def test_double_peak_is_averaged():
    """Two components of the line's own sigma 3 px apart (merged by the smoothing)."""
    _double_checks(*case_double(sigma=SIGMA))


@pytest.mark.xfail(strict=True, reason=(
    "detector gap: two peaks 3 px apart resolved in the raw pixels (component sigma 1.0 px) "
    "merge into one smoothed peak; rows 31 and 32 of the band 20-39 measure a smoothed FWHM "
    "of 5.19 and 5.08 px, under diffuse_ratio x line_w = 1.25 x 4.16 = 5.20 px, and come out "
    "with flags 0 instead of DOUBLE (their centres are still the average within 0.04 px); a "
    "plain line's own smoothed FWHM varies 3.5-4.4 px with the pixel phase"))
def test_resolved_double_peak_is_flagged():
    """Two narrower components 3 px apart: two maxima in the raw pixels."""
    img, c = case_double(sigma=1.0)
    clean = BG + 100.0 * (pixel_gauss(c[30] - 1.5, 1.0) + pixel_gauss(c[30] + 1.5, 1.0))
    inner = clean[1:-1]
    assert np.sum((inner > clean[:-2]) & (inner > clean[2:])) == 2
    _double_checks(img, c)


CASES = {"plain": case_plain, "beside": case_beside, "merged": case_merged, "hole": case_hole,
         "jump": case_jump, "double": case_double}


@pytest.mark.parametrize("name", sorted(CASES))
def test_16bit_gives_the_same_centres(name):
    img8, c = CASES[name]()
    det8 = detect_line(img8, PARAMS)
    # Full scale to full scale (x 257): the same grey levels exactly.
    det16 = detect_line(img8.astype(np.uint16) * 257, PARAMS)
    np.testing.assert_array_equal(det16.flags, det8.flags)
    np.testing.assert_allclose(det16.centre, det8.centre, atol=1e-6, equal_nan=True)
    # The simulator's convention (x 256, 0.4 % darker): the same to 1e-3 px.
    det16b = detect_line(img8.astype(np.uint16) * 256, PARAMS)
    np.testing.assert_array_equal(det16b.flags, det8.flags)
    np.testing.assert_allclose(det16b.centre, det8.centre, atol=1e-3, equal_nan=True)


def test_16bit_precision_input_is_as_accurate():
    c = line_centres()
    img = line_image(c) + np.random.default_rng(0).normal(0.0, NOISE, (ROWS, COLS))
    img16 = np.clip(np.rint(img * 257), 0, 65535).astype(np.uint16)
    det8 = detect_line(expose(line_image(c)), PARAMS)
    det16 = detect_line(img16, PARAMS)
    np.testing.assert_array_equal(det16.flags, det8.flags)
    assert np.nanmax(np.abs(det16.centre - c)) < 0.05
    assert np.nanmax(np.abs(det16.centre - det8.centre)) < 0.02


def test_rejects_colour_images():
    with pytest.raises(ValueError):
        detect_line(np.zeros((4, 5, 3), np.uint8), PARAMS)


# -- subpixel -----------------------------------------------------------------------------------
PHASES = np.arange(20) / 20.0


@pytest.mark.parametrize("integrated", [False, True], ids=["sampled", "pixel-integrated"])
def test_fit_gaussian_recovers_the_centre_at_every_phase(integrated):
    x = np.arange(40, dtype=np.float64)
    for phase in PHASES:
        c = 20.0 + phase
        shape = pixel_gauss(c, SIGMA, 40) if integrated else np.exp(-0.5 * ((x - c) / SIGMA) ** 2)
        row = 10.0 + 0.5 * (x - 20.0) + PEAK * shape   # a background slope as well
        for c0 in (np.floor(c), np.rint(c), c + 0.6):
            got, amp, sig, bg = fit_gaussian(row, float(c0), PARAMS.fit_half_px, 1.2,
                                             PARAMS.saturation_grey, PARAMS.fit_iterations)
            assert abs(got - c) < 0.01, (phase, c0, got)
            if not integrated:    # the model exactly: everything recovered
                assert abs(amp - PEAK) < 1e-3 and abs(sig - SIGMA) < 1e-4, (phase, amp, sig)


def test_fit_gaussian_ignores_saturated_pixels():
    x = np.arange(40, dtype=np.float64)
    for phase in PHASES:
        c = 20.0 + phase
        row = np.minimum(10.0 + 300.0 * np.exp(-0.5 * ((x - c) / 2.0) ** 2), 250.0)
        got, amp, sig, _ = fit_gaussian(row, float(np.rint(c)), 6, 1.5, 250.0, 20)
        assert abs(got - c) < 0.01 and abs(sig - 2.0) < 0.01, (phase, got, sig)


def test_the_fit_solves_its_normal_equations_like_a_general_solver():
    # Normal equations of random least-squares problems, with columns of
    # scales as different as the fit's (amplitude, centre, sigma,
    # background, slope): the scalar LDL^T solve equals numpy's.
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(6, 40))
        j = rng.standard_normal((n, 5)) * 10.0 ** rng.uniform(-2, 3, 5)
        m = j.T @ j
        v = rng.standard_normal(5) * 10.0 ** rng.uniform(-2, 3)
        ok, *x = _solve_sym5(*m[np.triu_indices(5)], *v)
        assert ok
        want = np.linalg.solve(m, v)
        assert np.allclose(x, want, rtol=1e-6, atol=1e-9 * np.abs(want).max())
    # A singular system (two equal columns) is refused, not solved.
    j = rng.standard_normal((10, 5))
    j[:, 3] = j[:, 1]
    ok, *_ = _solve_sym5(*(j.T @ j)[np.triu_indices(5)], *np.ones(5))
    assert not ok


def test_centroid_is_symmetric():
    n = 40
    for phase in PHASES:
        c = 20.0 + phase
        row = BG + PEAK * pixel_gauss(c, SIGMA, n)
        got = centroid(row, float(np.rint(c)), PARAMS.fit_half_px, BG)
        # The mirrored row gives the mirrored centre, exactly.
        mirrored = centroid(row[::-1].copy(), float(n - 1 - np.rint(c)), PARAMS.fit_half_px, BG)
        assert abs((n - 1 - mirrored) - got) < 1e-9, (phase, got, mirrored)
        # A symmetric profile: its centre (to the window's truncation of the tails).
        assert abs(got - c) < 0.005, (phase, got)
    # On a pixel centre or a pixel edge the window is symmetric: exact (to the
    # iteration's 1e-4 px stopping step, which it overshoots by far).
    for c in (20.0, 20.5):
        row = BG + PEAK * pixel_gauss(c, SIGMA, n)
        assert abs(centroid(row, float(np.floor(c)), PARAMS.fit_half_px, BG) - c) < 1e-6


def _clipped(c: float, clip: float, n: int = 40) -> np.ndarray:
    x = np.arange(n, dtype=np.float64)
    return np.minimum(BG + 400.0 * np.exp(-0.5 * ((x - c) / 2.0) ** 2), clip)


def test_clipped_centre_is_symmetric():
    n = 40
    for clip in (PARAMS.saturation_grey, 255.0):
        for phase in PHASES:
            c = 20.0 + phase
            row = _clipped(c, clip, n)
            got = clipped_centre(row, float(np.rint(c)), BG, 12)
            mirrored = clipped_centre(row[::-1].copy(), float(n - 1 - np.rint(c)), BG, 12)
            assert abs((n - 1 - mirrored) - got) < 1e-9, (clip, phase, got, mirrored)
    assert np.isnan(clipped_centre(np.full(n, BG), 20.0, BG, 4))


def test_clipped_centre_is_subpixel():
    for clip in (PARAMS.saturation_grey, 255.0):
        for phase in PHASES:
            c = 20.0 + phase
            got = clipped_centre(_clipped(c, clip), float(np.rint(c)), BG, 12)
            assert abs(got - c) < 0.05, (clip, phase, got)


def test_saturated_flat_top_on_a_glow_is_the_line():
    """A saturated line on a white wall: its clipped top is a plateau wider
    than the candidate scan's probe (on which the smoothed row is flat), on
    a wide glow. It is the line in every row (SATURATED), not a hole or a
    held row; the scan once skipped such maxima."""
    rows, cols = 120, 160
    centres = 70.3 + 0.05 * np.arange(rows)
    x = np.arange(cols)
    img = np.empty((rows, cols))
    for r, c in enumerate(centres):
        glow = 60.0 * np.exp(-0.5 * ((x - c) / 12.0) ** 2)
        img[r] = 100.0 + glow + 400.0 * pixel_gauss(c, 3.0, cols)
    img = expose(img)
    assert all((img[r] == 255).sum() >= 8 for r in range(rows))  # the construction: flat tops
    det = detect_line(img, PARAMS)
    assert np.all(det.flags & F.SATURATED), det.flags
    np.testing.assert_array_less(np.abs(det.centre - centres), 0.5)


def _textured_saturated_scene(seed: int):
    """A saturated line with a glow across a room's textured wall, shifted
    by a step; at one end it fades in, unclipped and dim, for 20-80 rows
    (ranges fixed before the detector was run on one)."""
    import cv2
    rng = np.random.default_rng([seed, 41])
    rows, cols = 900, 500
    bg = rng.uniform(60, 130)
    sigma, peak = rng.uniform(2.5, 4.5), rng.uniform(350, 600)
    glow, glow_sigma = rng.uniform(0.1, 0.4), rng.uniform(8, 20)
    r = np.arange(rows)
    x = cols / 2 + rng.uniform(-0.3, 0.3) * (r - rows / 2) \
        + np.where(r > rng.uniform(300, 600), rng.uniform(10, 40), 0)
    amp = np.where(r < int(rng.uniform(20, 80)), rng.uniform(25, 45), peak)[:, None]
    c = np.arange(cols)[None, :]
    tex = cv2.resize(rng.standard_normal((rows // 8, cols // 8)).astype(np.float32),
                     (cols, rows), interpolation=cv2.INTER_CUBIC)
    img = bg * (1 + rng.uniform(0.05, 0.15) * tex) \
        + amp * (np.exp(-0.5 * ((c - x[:, None]) / sigma) ** 2)
                 + glow * np.exp(-0.5 * ((c - x[:, None]) / glow_sigma) ** 2))
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), x


def test_saturated_line_is_not_judged_by_its_dim_rows():
    """Where the path is clipped on most of its rows, the line's width and
    contrast for the path come from all of them: taken from the few dim
    unclipped rows (its fading end, a texture blob the first path crossed),
    the brightness term priced the saturated line above a gap, and the whole
    line became a hole (three seeds of these at 2-6 % of rows). Judged on
    finding the line (within 3 px): a clipped top over a textured wall is
    centred to about a pixel, which is the clipped centre's business."""
    found = [np.mean(np.abs(detect_line(img).centre - x) <= 3.0)
             for img, x in map(_textured_saturated_scene, range(8))]
    assert min(found) >= 0.95, found


def test_a_chessboard_row_keeps_the_dim_line_among_its_candidates():
    """Across a chessboard brighter than the line, each row holds a peak on
    every light square (over twenty); the line, dimmer than them, must still
    be a candidate, or the path has nothing to follow there. Random boards
    (square size, level, angle) and lines (over 4 seeds)."""
    for seed in range(4):
        rng = np.random.default_rng([seed, 43])
        rows, cols = 400, 700
        sq = rng.uniform(12, 20)
        ang = np.deg2rad(rng.uniform(-30, 30))
        yy, xx = np.mgrid[0:rows, 0:cols].astype(float)
        u = (xx * np.cos(ang) + yy * np.sin(ang)) / sq
        v = (-xx * np.sin(ang) + yy * np.cos(ang)) / sq
        light = rng.uniform(60, 90)
        board = np.where((np.floor(u) + np.floor(v)) % 2 == 0, 20 + light, 20.0)
        board[:, 480:] = 20.0   # the line runs beside the board, on the dark floor
        x = 560 + 0.1 * np.arange(rows)
        img = board + np.stack([rng.uniform(30, 45) * pixel_gauss(c, 1.2, cols) * 2.5
                                for c in x])
        img = np.clip(np.rint(img + rng.normal(0, 1.0, img.shape)), 0, 255).astype(np.uint8)
        det = detect_line(img)
        assert np.mean(np.abs(det.centre - x) <= 1.0) >= 0.97, seed


@pytest.mark.parametrize("seed", range(6))
def test_peak_inside_the_fit_window_does_not_pull_the_centre(seed):
    """A narrow highlight just beyond the distance at which two peaks are
    one diffused line, but inside the reach of the Gaussian fit (a wide
    line's window spans some 8 px each side): the fit reached over its flank
    and failed or landed between the two, a centroid over the window did
    the same (3 px off for a hundred rows on a random layout). The row's
    centre now comes from the line's own top, and the row is HELD (the
    other camera repairs it)."""
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(2.0, 2.4)                 # a wide line (FWHM 4.7 to 5.7 px)
    offset = rng.uniform(6.5, 7.5) * rng.choice([-1, 1])
    ratio = rng.uniform(0.9, 1.3)                 # the highlight's peak against the line's
    hl_sigma = rng.uniform(1.0, 1.3)
    c = line_centres()
    img = line_image(c, peak=110.0, sigma=sigma)
    rows = band(20, 50)
    for r in np.flatnonzero(rows):
        img[r] += 110.0 * ratio * pixel_gauss(c[r] + offset, hl_sigma)
    # The construction: two peaks in every row of the band, apart after smoothing.
    kern = np.exp(-0.5 * (np.arange(-4, 5) / PARAMS.smooth_sigma_px) ** 2)
    for r in np.flatnonzero(rows):
        sm = np.convolve(np.pad(img[r], 4, mode="edge"), kern / kern.sum(), mode="valid")
        peaks = np.flatnonzero((sm[1:-1] > sm[:-2]) & (sm[1:-1] >= sm[2:])) + 1
        assert peaks.size == 2, (r, peaks)
    det = detect_line(expose(img, seed), PARAMS)
    err = np.abs(det.centre[rows] - c[rows])
    assert np.all(err < 0.5), (err.round(2).tolist(), det.flags[rows].tolist())
    assert np.all(det.flags[rows] & F.HELD), det.flags[rows].tolist()
    assert_on_line(det, c, band(0, 15), 0.05)


@pytest.mark.parametrize("seed", range(6))
def test_line_leaving_a_wide_clipped_plateau_is_not_left_for_it(seed):
    """A saturated plateau wider than the background ring (so that its
    smoothed width read nil) covers the line, then its edge recedes from
    it: the path, on the plateau's edge (the last pixel of its flat top is
    the smoothed row's maximum) while the line was under it, stayed there
    rather than pay the jump back, since a peak of nil width cost nothing
    (250 crisp rows on a random layout). Weighed as the broad highlight it
    is, the plateau costs more per row than a gap, and the line is taken
    back as soon as it stands apart."""
    rng = np.random.default_rng(seed)
    rows, cols = 240, 140
    width = rng.uniform(32, 48)                   # the plateau (px)
    apart = rng.uniform(10, 14)                   # its edge from the line, once receded
    peak = rng.uniform(120, 180)
    c = 90.0 + DRIFT * np.arange(rows)
    x = np.arange(cols)
    img = np.full((rows, cols), BG)
    for r in range(rows):
        img[r] += peak * pixel_gauss(c[r], SIGMA, cols)
        if r >= 100:
            # Over the line (3 px past it) until row 115, receding over 20 rows.
            d = 3.0 - (3.0 + apart) * np.clip((r - 115) / 20.0, 0.0, 1.0)
            hi = c[r] + d
            img[r] += 400.0 * (ndtr((x - hi + width) / 1.5) - ndtr((x - hi) / 1.5))
    det = detect_line(expose(img, seed), PARAMS)
    assert_on_line(det, c, np.arange(rows) < 95, 0.05)
    after = np.arange(rows) >= 140
    err = np.abs(det.centre[after] - c[after])
    assert np.all(err < 0.3), (err.round(2).tolist(), det.flags[after].tolist())


def test_raw_bound_never_misses_a_held_gap_row():
    """``_may_hold`` (from raw pixels) is true wherever ``_held`` (on the
    smoothed span) is: the refinement skips smoothing a gap row's span only
    where that row cannot be HELD. Random rows, each a background with
    noise, bright bands of random width and height (some clipped, some just
    at the threshold) and random spans and columns, ends of the row included."""
    from stages.frame.detect.classical import _held, _may_hold, _smooth_span, gaussian_kernel
    rng = np.random.default_rng(15)
    kern = tuple(np.float32(w) for w in gaussian_kernel(PARAMS.smooth_sigma_px))
    hk = len(kern) // 2
    low = PARAMS.low_contrast_grey
    held = skipped = 0
    for _ in range(4000):
        cols = int(rng.integers(12, 120))
        row = rng.uniform(0, 40) + rng.normal(0, rng.uniform(0, 6), cols)
        for _ in range(int(rng.integers(0, 4))):
            c, w = rng.uniform(0, cols), rng.uniform(0.5, 30)
            row += rng.uniform(0, 2) * low * np.exp(-0.5 * ((np.arange(cols) - c) / w) ** 2)
        row = np.clip(row, 0, 255).astype(np.float32)
        col = int(rng.integers(0, cols))
        reach = int(rng.integers(1, 50))
        a, b = max(col - reach, 0), min(col + reach + 1, cols)
        s = np.zeros(cols, np.float32)
        _smooth_span(row, kern, a, b, s, np.zeros(cols))
        is_held = _held(s, col, a, b, low)
        may = _may_hold(row, col, a, b, hk, low)
        assert may or not is_held, (cols, col, a, b)
        held += is_held
        skipped += not may
    assert held > 200 and skipped > 200   # both cases occur


def test_middle_is_the_sorted_middle():
    """``_middle`` (selection) gives ``np.sort(x[:n])[n // 2]`` and leaves
    ``x`` as it was: random lengths, ties, sorted and reversed inputs."""
    from stages.frame.detect.classical import _middle
    rng = np.random.default_rng(17)
    for trial in range(300):
        size = int(rng.integers(3, 400))
        x = rng.normal(5, 2, size).astype(np.float32)
        if trial % 3 == 0:
            x = np.round(x)                       # many ties
        if trial % 5 == 1:
            x = np.sort(x)[::-1].copy() if trial % 2 else np.sort(x)
        n = int(rng.integers(1, size + 1))
        before = x.copy()
        assert _middle(x, n) == np.sort(x[:n])[n // 2]
        assert np.array_equal(x, before)


def _clipped_on_glow_case(rng):
    """A line whose top a broad glow merged with it just clips (a plateau
    of a pixel or two) on rows 20 onwards, unclipped above: the glow's
    offset, width and brightness, the line's overshoot of the clip and the
    noise drawn over ranges fixed beforehand."""
    centres = C0 + rng.uniform(-3, 3) + DRIFT * np.arange(ROWS)
    x = np.arange(COLS)
    overshoot = rng.uniform(8.0, 30.0)
    while True:
        # The glow itself unclipped: the line's top is what clips.
        off = rng.choice([-1.0, 1.0]) * rng.uniform(3.0, 12.0)
        g_sigma = rng.uniform(5.0, 15.0)
        glow_at_line = np.exp(-0.5 * (off / g_sigma) ** 2) * (255.0 - BG - 30.0)
        if glow_at_line > 255.0 + overshoot - BG - PEAK:
            break
    img = line_image(centres)
    for r in range(20, ROWS):
        glow = np.exp(-0.5 * ((x - centres[r] - off) / g_sigma) ** 2)
        top = int(np.argmax(img[r]))
        # Scaled so that the line's top overshoots the clip by ``overshoot``.
        img[r] += (255.0 + overshoot - img[r, top]) / glow[top] * glow
    return expose(img, int(rng.integers(1 << 30))), centres


def test_clipped_line_on_a_glow_is_centred_by_its_flanks_and_trusted():
    """The line's own top clipped by a broad glow merged with it (a random
    layout's saturated highlight with the line inside it, 1038's other
    camera): its plateau's centroid slid toward the glow by up to a px and
    a half, and the row was SATURATED, so neither camera gave the profile a
    point there. A Gaussian of the line's width on the unclipped flanks,
    on the glow's slope, places it, and the row continues the line above:
    trusted."""
    rng = np.random.default_rng(15)
    errs, trusted = [], []
    for _ in range(12):
        img, c = _clipped_on_glow_case(rng)
        rows = band(20, ROWS)
        assert np.all(img[rows].max(axis=1) == 255)  # the construction: clipped
        det = detect_line(img, PARAMS)
        errs.append(np.abs(det.centre[rows] - c[rows]))
        trusted.append((det.flags[rows] & UNTRUSTED) == 0)
    errs, trusted = np.concatenate(errs), np.concatenate(trusted)
    assert np.mean(errs <= 0.3) >= 0.95 and np.median(errs) < 0.1, np.sort(errs)[-20:]
    assert np.mean(trusted) >= 0.9, np.mean(trusted)


def test_clipped_highlight_off_the_line_stays_untrusted():
    """A narrow clipped highlight fits the line's clipped shape as well as
    the line does: where the line is gone for a stretch and the path takes
    one a few px beside it (by its offset, not as the line runs), its rows
    stay SATURATED (``_clip_chain``). Offsets, widths and brightness drawn
    over ranges fixed beforehand."""
    rng = np.random.default_rng(16)
    rows = band(20, 40)
    for _ in range(8):
        centres = line_centres()
        img = line_image(centres, present=~rows)
        off = rng.choice([-1.0, 1.0]) * rng.uniform(3.0, 8.0)
        sg = rng.uniform(1.0, 1.8)
        for r in np.flatnonzero(rows):
            img[r] += rng.uniform(300, 450) * pixel_gauss(centres[r] + off, sg)
        img = expose(img, int(rng.integers(1 << 30)))
        assert np.all(img[rows].max(axis=1) == 255)  # the construction: clipped
        det = detect_line(img, PARAMS)
        on = rows & np.isfinite(det.centre)
        assert np.all(det.flags[on] & UNTRUSTED), (det.centre[on], det.flags[on])


def test_fit_clipped_line_places_a_clipped_line_on_a_slope():
    """``fit_clipped_line`` on one row: a line of known sigma clipped at its
    top, on a linear background of any slope, is centred to a few
    hundredths of a px at every phase; a plateau wider than allowed (the
    line buried in a highlight) is no centre. Drawn over ranges fixed
    beforehand."""
    from stages.frame.detect.subpixel import fit_clipped_line
    rng = np.random.default_rng(17)
    errs = []
    for _ in range(100):
        sigma = rng.uniform(1.0, 2.0)
        c = 40.0 + rng.uniform(-0.5, 0.5)
        base = BG + rng.uniform(0.0, 80.0) + rng.uniform(-8.0, 8.0) * (np.arange(COLS) - c)
        row = base + rng.uniform(240.0, 300.0) * pixel_gauss(c, sigma)
        row = np.clip(np.rint(row + rng.normal(0.0, NOISE, COLS)), 0, 255).astype(np.float32)
        if not 1 <= (row >= 250).sum() <= 2 * sigma:
            continue
        # The sigma a point Gaussian fits to the pixel-integrated line (as
        # the detector's is: the median of its fits' sigmas).
        s_fit = np.sqrt(sigma ** 2 + 1.0 / 12.0)
        got, amp, rms = fit_clipped_line(row, float(np.argmax(row)), s_fit, 250.0, 2 * s_fit, 6.0)
        errs.append(abs(got - c))
    errs = np.asarray(errs)
    assert errs.size >= 30 and np.median(errs) < 0.05 and errs.max() < 0.2, np.sort(errs)[-10:]
    wide = np.full(COLS, BG, np.float32)
    wide[30:50] = 255.0
    wide[25:30] = wide[50:55] = 150.0
    assert np.isnan(fit_clipped_line(wide, 40.0, 1.5, 250.0, 3.0, 6.0)[0])


def test_fit_clipped_line_centres_a_line_just_over_the_clip():
    """A line whose top is just over the clip (one or two pixels at 255)
    on a sloped background, as on random layout 1049's right camera: the
    fit on its noisy flanks tops out a few grey short of the clip about as
    often as over it where the line is a little narrower than the line's
    median sigma, and a model required to reach the clip exactly left most
    such rows SATURATED (on 1049 their fitted centres within a tenth of a
    px of the truth). To within the residual allowed it is the line,
    centred to a few hundredths of a px. Drawn over ranges fixed
    beforehand."""
    from stages.frame.detect.subpixel import fit_clipped_line
    rng = np.random.default_rng(23)
    errs, n = [], 0
    for _ in range(200):
        sigma = rng.uniform(1.0, 1.6)
        c = 40.0 + rng.uniform(-0.5, 0.5)
        base = BG + rng.uniform(60.0, 140.0) + rng.uniform(-8.0, 8.0) * (np.arange(COLS) - c)
        line = pixel_gauss(c, sigma)
        # The top pixel's noiseless value 251-258 grey.
        amp = (rng.uniform(251.0, 258.0) - base[np.argmax(line)]) / line.max()
        row = base + amp * line
        row = np.clip(np.rint(row + rng.normal(0.0, 2.0, COLS)), 0, 255).astype(np.float32)
        s_fit = np.sqrt(sigma ** 2 + 1.0 / 12.0)
        if not 1 <= (row >= 250).sum() <= 2 * s_fit:
            continue
        n += 1
        # The line's sigma the median over the line's rows: its width varies
        # along it (the renderer's width knots), up to a tenth or so off.
        s_line = s_fit * rng.uniform(0.95, 1.15)
        got = fit_clipped_line(row, float(np.argmax(row)), s_line, 250.0, 2 * s_line, 6.0)[0]
        errs.append(abs(got - c))
    errs = np.asarray(errs)
    assert n >= 60, n
    assert np.mean(np.isfinite(errs)) >= 0.9, np.mean(np.isfinite(errs))
    assert np.nanmedian(errs) < 0.05 and np.nanmax(errs) < 0.3, np.sort(errs)[-10:]
