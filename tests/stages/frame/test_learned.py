"""Learned detectors: windows, labels, metrics and the detector wrapper."""
from __future__ import annotations

import numpy as np
import pytest

from stages.frame.detect import flags as F
from stages.frame.detect.classical import detect_line
from stages.frame.detect.learned import (LearnedParams, WindowParams, detect_learned,
                                         line_windows, predict, regression_metrics, smooth_rows,
                                         training_rows, windows)


def line_image(rows=200, cols=120, centre=None, sigma=1.5, peak=150.0, seed=0):
    rng = np.random.default_rng(seed)
    r = np.arange(rows)
    c = 60.0 + 10.0 * np.sin(r / 40.0) if centre is None else np.full(rows, centre)
    x = np.arange(cols)[None, :]
    img = 10.0 + peak * np.exp(-0.5 * ((x - c[:, None]) / sigma) ** 2)
    img += rng.normal(0, 1.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), c


class PeakModel:
    """A stand-in model: the window's intensity-weighted centre near its max."""

    def predict(self, X):
        i = np.argmax(X, axis=1)
        idx = np.clip(i[:, None] + np.arange(-2, 3)[None, :], 0, X.shape[1] - 1)
        w = np.take_along_axis(X, idx, axis=1) ** 4
        return (w * idx).sum(axis=1) / w.sum(axis=1)


def test_windows_are_normalised_and_stay_inside_the_image():
    img, c = line_image()
    sm = smooth_rows(img, 1.2)
    X, start = windows(sm, np.array([0, 1, 2]), np.array([2.0, 60.0, 118.0]), 32)
    assert X.shape == (3, 32) and X.min() >= 0 and np.isclose(X.max(axis=1), 1).all()
    assert list(start) == [0, 44, 120 - 32]


def test_training_labels_point_at_the_true_centre_inside_the_window():
    img, c = line_image()
    p = WindowParams(window_px=32, jitter_px=8)
    X, y, rows = training_rows(img, c, p, np.random.default_rng(1))
    assert rows.size == c.size and (y >= 0).all() and (y <= 31).all()
    # The brightest smoothed pixel of each window sits at its label.
    assert np.abs(np.argmax(X, axis=1) - y).max() <= 1.0
    # A row without a centre gives no training row.
    c2 = c.copy()
    c2[5] = np.nan
    assert training_rows(img, c2, p, np.random.default_rng(1))[2].size == c.size - 1


def test_metrics_count_missing_predictions_as_misses():
    t = np.array([10.0, 20.0, 30.0, 40.0])
    p = np.array([10.5, 21.5, np.nan, 40.0])
    m = regression_metrics(t, p)
    assert m["n"] == 4 and m["within_1px"] == 0.5 and m["within_2px"] == 0.75
    assert m["mae"] == pytest.approx((0.5 + 1.5 + 0.0) / 3)
    assert regression_metrics(t, t)["r2"] == 1.0


def test_learned_detector_keeps_the_tracks_rows_and_flags():
    img, c = line_image()
    img[100:110] = 10  # a hole: no line in these rows
    params = LearnedParams("unused", "0" * 64, "peak")
    det = detect_learned(img, PeakModel(), params)
    ref = detect_line(img)
    assert np.array_equal(np.isfinite(det.centre), np.isfinite(ref.centre))
    assert (det.flags[100:110] & F.HOLE).all()
    ok = np.isfinite(det.centre)
    assert np.abs(det.centre[ok] - c[ok]).max() < 0.6


def test_learned_detector_carries_the_second_track_and_the_doubt():
    # A line and, beside it, a brighter line-shaped highlight over some rows:
    # the classical detector's second track is the other of the two, and
    # the frame route needs it (and the doubt) from a learned detector too.
    rng = np.random.default_rng(3)
    for seed in range(4):
        img, c = line_image(seed=seed)
        a = int(rng.integers(20, 120))
        off = float(rng.choice([-1, 1]) * rng.uniform(15, 30))
        x = np.arange(img.shape[1])[None, :]
        glare = 200.0 * np.exp(-0.5 * ((x - (c[a:a + 60, None] + off)) / 1.6) ** 2)
        img[a:a + 60] = np.clip(img[a:a + 60] + glare, 0, 255).astype(np.uint8)
        ref = detect_line(img)
        det = detect_learned(img, PeakModel(), LearnedParams("unused", "0" * 64, "peak"))
        assert ref.alternative is not None and det.alternative is not None
        alt, ralt = det.alternative, ref.alternative
        assert np.array_equal(np.isfinite(alt.centre), np.isfinite(ralt.centre))
        ok = np.isfinite(alt.centre)
        # The model's centres on the second track (a PeakModel is not the
        # Gaussian fit: near it, not equal).
        assert np.abs(alt.centre[ok] - ralt.centre[ok]).max() < 0.6
        assert not np.array_equal(alt.centre[ok], ralt.centre[ok])
        np.testing.assert_array_equal(det.doubt, ref.doubt)
        np.testing.assert_array_equal(alt.doubt, ralt.doubt)


def test_a_prediction_outside_the_window_is_no_centre():
    class Wild:
        def predict(self, X):
            return np.full(X.shape[0], 99.0)

    img, _ = line_image()
    det = detect_learned(img, Wild(), LearnedParams("unused", "0" * 64, "wild"))
    assert not np.isfinite(det.centre).any()
    found = np.isfinite(detect_line(img).centre)
    assert (det.flags[found] & F.OUTLIER).all()


def test_params_key_ignores_the_path_not_the_model():
    a = LearnedParams("/a/model", "ab" * 32, "mlp").to_dict()
    b = LearnedParams("/b/model", "ab" * 32, "mlp").to_dict()
    c = LearnedParams("/a/model", "cd" * 32, "mlp").to_dict()
    assert a == b and a != c


def _pulled_line(seed, rows=300, cols=120, highlight=True):
    """A line with a broad highlight on one flank (if ``highlight``): the
    Gaussian fit is pulled toward it. Offsets, widths and brightness drawn
    over ranges fixed here."""
    rng = np.random.default_rng(seed)
    r = np.arange(rows)
    c = 60.0 + 8.0 * np.sin(r / 50.0 + rng.uniform(0, 6))
    x = np.arange(cols)[None, :]
    off = rng.choice([-1, 1]) * rng.uniform(2.0, 4.5)
    s = rng.uniform(2.5, 5.0)
    amp = rng.uniform(60.0, 150.0) if highlight else 0.0
    img = 10.0 + 150.0 * np.exp(-0.5 * ((x - c[:, None]) / 1.5) ** 2) \
        + amp * np.exp(-0.5 * ((x - (c[:, None] + off)) / s) ** 2) + rng.normal(0, 1.0, (rows, cols))
    return np.clip(img, 0, 255).astype(np.uint8), c


def test_a_correction_model_learns_where_the_fit_is_pulled():
    """Target ``correction``: the model learns the offset of the truth from
    the extractor's sub-pixel centre, on windows placed as at run time. On
    held-back images of the same kind it takes out most of a flank
    highlight's pull, on each image, and on a clean line it adds next to
    nothing. (With 8 training images with a highlight instead of 40, it made
    some held-back images worse: a correction needs the variety it meets.)
    A broad flank highlight raises none of the extractor's flags and pulls
    by less than a px, so the correction is applied to every row here
    (``apply_flags=0``, ``min_correction_px=0``)."""
    from sklearn.neighbors import KNeighborsRegressor

    p = WindowParams(window_px=25, target="correction", apply_flags=0, min_correction_px=0.0)
    Xs, ys = [], []
    for seed in range(80):
        # Lines with and without a highlight, as a training set must have.
        img, c = _pulled_line(seed, highlight=seed % 2 == 0)
        X, y, rows = training_rows(img, c, p, np.random.default_rng(seed), detect_line(img).centre)
        # Line frame: no column for the centre's place; mirrored: each row twice.
        assert X.shape[1] == p.window_px and rows.size > 2 * 0.9 * c.size
        Xs.append(X)
        ys.append(y)
    model = KNeighborsRegressor(n_neighbors=50).fit(np.concatenate(Xs), np.concatenate(ys))
    params = LearnedParams("unused", "0" * 64, "knn", p)
    before, after = [], []
    for seed in range(300, 306):
        img, c = _pulled_line(seed)
        ref = detect_line(img).centre
        got = detect_learned(img, model, params).centre
        ok = np.isfinite(ref)
        assert np.isfinite(got[ok]).all()
        before.append(np.mean(np.abs(ref[ok] - c[ok])))
        after.append(np.mean(np.abs(got[ok] - c[ok])))
    assert all(a < b for a, b in zip(after, before)), (before, after)
    assert np.mean(before) > 0.1 and np.mean(after) < 0.5 * np.mean(before), (before, after)
    img, c = line_image(seed=5)
    ref, got = detect_line(img).centre, detect_learned(img, model, params).centre
    ok = np.isfinite(ref)
    assert np.mean(np.abs(got[ok] - c[ok])) < np.mean(np.abs(ref[ok] - c[ok])) + 0.05


def test_a_correction_target_needs_the_extractors_centres():
    img, c = line_image()
    with pytest.raises(ValueError, match="track"):
        training_rows(img, c, WindowParams(target="correction"), np.random.default_rng(0))
    with pytest.raises(ValueError, match="target"):
        WindowParams(target="offset")


def _line_row(centre, cols=80, sigma=1.6, skew=0.0):
    x = np.arange(cols, dtype=np.float32)
    g = 150.0 * np.exp(-0.5 * ((x - centre) / sigma) ** 2)
    g += skew * np.exp(-0.5 * ((x - centre - 3.0) / 3.0) ** 2)
    return (10.0 + g).astype(np.float32)[None, :]


@pytest.mark.parametrize("centre", [30.0, 30.25, 30.5, 41.83])
def test_a_line_window_is_the_line_in_its_own_frame(centre):
    """Sampled around the centre, a symmetric line reads symmetric and the
    same at every sub-pixel place (a grid window does neither); a line
    pulled to one side reads as the mirror image of one pulled to the other."""
    ref = line_windows(_line_row(40.0), np.array([0]), np.array([40.0]), 25)
    X = line_windows(_line_row(centre), np.array([0]), np.array([centre]), 25)
    assert X.shape == (1, 25) and np.isclose(X.max(), 1.0, atol=0.02) and X.min() >= 0
    np.testing.assert_allclose(X[0], X[0, ::-1], atol=0.02)
    # Linear interpolation between pixels of a line this narrow: a few hundredths.
    np.testing.assert_allclose(X, ref, atol=0.05)
    right = line_windows(_line_row(centre, skew=60.0), np.array([0]), np.array([centre]), 25)
    left = line_windows(_line_row(centre, skew=60.0)[:, ::-1].copy(), np.array([0]),
                        np.array([79.0 - centre]), 25)
    np.testing.assert_allclose(right[0], left[0, ::-1], atol=0.03)
    assert np.abs(right[0] - right[0, ::-1]).max() > 0.1


def test_a_mirrored_correction_is_antisymmetric():
    """Training rows are given twice, the second mirrored with the label
    negated; a prediction is antisymmetrised, whatever the model."""
    img, c = _pulled_line(7)
    p = WindowParams(window_px=25, target="correction")
    track = detect_line(img).centre
    X, y, rows = training_rows(img, c, p, np.random.default_rng(0), track)
    n = X.shape[0] // 2
    np.testing.assert_array_equal(X[n:], X[:n, ::-1])
    np.testing.assert_array_equal(y[n:], -y[:n])
    np.testing.assert_array_equal(rows[n:], rows[:n])

    class Lopsided:  # not antisymmetric: a bias and a weight on one side
        def predict(self, X):
            return 0.3 + X[:, :5].sum(axis=1)

    a = predict(Lopsided(), X[:n], p)
    np.testing.assert_allclose(predict(Lopsided(), X[n:], p), -a)
    assert np.abs(a).max() > 0.1
    with pytest.raises(ValueError, match="line"):
        WindowParams(target="correction", frame="grid", mirror=True)


def _clipped_band_image(seed):
    """A line whose peak saturates over a band of rows (the extractor's
    SATURATED rows), the band's place and length drawn from ranges fixed here."""
    rng = np.random.default_rng(seed)
    img, c = line_image(seed=seed)
    a = int(rng.integers(20, 120))
    b = a + int(rng.integers(20, 60))
    x = np.arange(img.shape[1])[None, :]
    boost = 400.0 * np.exp(-0.5 * ((x - c[a:b, None]) / 1.5) ** 2)
    img[a:b] = np.clip(img[a:b].astype(float) + boost, 0, 255).astype(np.uint8)
    return img


@pytest.mark.parametrize("seed", range(3))
def test_a_correction_applies_only_where_the_fit_failed_or_is_a_px_off(seed):
    """Rows the extractor fitted keep its centre to the bit where the model
    moves them by less than ``min_correction_px``; flagged rows (here
    clipped tops) take any correction; a correction of a px or more is
    taken on every row."""
    class Push:
        def __init__(self, by):
            self.by = by

        def predict(self, X):
            return np.full(X.shape[0], self.by)

    img = _clipped_band_image(seed)
    ref = detect_line(img)
    p = WindowParams(window_px=25, target="correction", mirror=False)
    assert p.min_correction_px == 1.0
    det = detect_learned(img, Push(0.7), LearnedParams("unused", "0" * 64, "push", p))
    found = np.isfinite(ref.centre)
    flagged = found & ((ref.flags & p.apply_flags) != 0)
    assert flagged.sum() >= 10 and (found & ~flagged).sum() >= 100
    np.testing.assert_array_equal(det.centre[found & ~flagged], ref.centre[found & ~flagged])
    np.testing.assert_allclose(det.centre[flagged], ref.centre[flagged] + 0.7)
    far = detect_learned(img, Push(-1.3), LearnedParams("unused", "0" * 64, "push", p))
    np.testing.assert_allclose(far.centre[found], ref.centre[found] - 1.3)
    # apply_flags=0 and min_correction_px=0: every row of the track is corrected.
    every = detect_learned(img, Push(0.7), LearnedParams(
        "unused", "0" * 64, "push", WindowParams(window_px=25, target="correction",
                                                 mirror=False, apply_flags=0,
                                                 min_correction_px=0.0)))
    np.testing.assert_allclose(every.centre[found], ref.centre[found] + 0.7)
