"""Map segmentation helpers (stages.part.segmentation): the noise estimate,
frame spans and labels that wrap around the seam."""
from __future__ import annotations

import numpy as np
import pytest
from synthetic_maps import SIGMA, noisy

from stages.part.segmentation import frame_span, label_periodic, noise_sigma


def test_noise_sigma_is_estimated():
    assert noise_sigma(noisy(0)) == pytest.approx(SIGMA, rel=0.05)


def test_frame_span_and_periodic_labels():
    assert frame_span(np.array([0, 1, 98, 99]), 100, wrap=True) == (98, 1, 4)
    assert frame_span(np.array([3, 4, 7]), 100, wrap=True) == (3, 7, 5)
    m = np.zeros((10, 4), bool)
    m[0, 1] = m[9, 2] = True
    assert label_periodic(m, wrap=True).max() == 1
    assert label_periodic(m, wrap=False).max() == 2


def _hysteresis_by_labels(score, high, low, wrap):
    """Hysteresis as it was defined: label every component of ``score >
    low`` (``label_periodic``), keep those holding a ``score > high``."""
    with np.errstate(invalid="ignore"):
        grow, seed = score > low, score > high
    labels = label_periodic(grow, wrap)
    keep = np.unique(labels[seed & (labels > 0)])
    lut = np.zeros(labels.max() + 1, dtype=np.int32)
    lut[keep] = np.arange(1, keep.size + 1, dtype=np.int32)
    return lut[labels]


@pytest.mark.parametrize("seed", range(40))
def test_hysteresis_equals_labelling_every_component(seed):
    from stages.part.segmentation import hysteresis

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 90)), int(rng.integers(1, 70)))
    # smooth-ish fields make long components that cross the seam
    score = rng.normal(0, 1, shape)
    if seed % 2:
        score = np.cumsum(score, axis=0) / np.sqrt(np.arange(1, shape[0] + 1))[:, None]
    score[rng.random(shape) < rng.uniform(0, 0.2)] = np.nan
    low = float(rng.uniform(-0.5, 1.0))
    high = low + float(rng.uniform(-0.2, 2.0))   # a seed floor under the grow one too
    for wrap in (False, True):
        got = hysteresis(score, high, low, wrap)
        assert got.dtype == np.int32
        np.testing.assert_array_equal(got, _hysteresis_by_labels(score, high, low, wrap))


@pytest.mark.parametrize("seed", range(4))
def test_dilate_line_is_scipys_binary_dilation_by_a_line(seed):
    """The compiled running-count dilation gives scipy's booleans, on either
    axis, for guards shorter and longer than the map, sparse and dense."""
    from scipy.ndimage import binary_dilation

    from stages.part.segmentation import dilate_line

    rng = np.random.default_rng([seed, 22])
    for _ in range(12):
        shape = (int(rng.integers(1, 60)), int(rng.integers(1, 60)))
        mask = rng.random(shape) < rng.choice([0.005, 0.05, 0.3, 0.8])
        half = int(rng.integers(0, 15))
        for axis in (0, 1):
            line = np.ones((2 * half + 1, 1) if axis == 0 else (1, 2 * half + 1), bool)
            got = dilate_line(mask, half, axis)
            assert got.dtype == bool and got.shape == mask.shape
            np.testing.assert_array_equal(got, binary_dilation(mask, structure=line))


def test_noise_sigma_and_finite_mad_are_numpys_medians():
    """The compiled selections give np.median's numbers to the bit: maps
    with NaN, infinities, ties (rounded values), one bin or none finite."""
    from stages.part.segmentation import MAD_TO_SIGMA, finite_mad

    def numpy_noise_sigma(dev):
        h = dev[:, :-2] - 2.0 * dev[:, 1:-1] + dev[:, 2:]
        h = h[np.isfinite(h)]
        if h.size == 0:
            return 0.0
        return float(MAD_TO_SIGMA * np.median(np.abs(h - np.median(h))) / np.sqrt(6.0))

    rng = np.random.default_rng(23)
    for k in range(200):
        shape = (int(rng.integers(2, 40)), int(rng.integers(3, 40)))
        dev = rng.normal(0, 0.01, shape)
        if k % 3 == 0:
            dev = np.round(dev, 2)
        dev[rng.random(shape) < rng.uniform(0, 1)] = np.nan
        if k % 7 == 0:
            dev[0, 0] = np.inf
        assert np.float64(noise_sigma(dev)).tobytes() == \
            np.float64(numpy_noise_sigma(dev)).tobytes(), k
        f = dev[np.isfinite(dev)]
        got = finite_mad(dev)
        if f.size:
            assert np.float64(got).tobytes() == \
                np.float64(np.median(np.abs(f - np.median(f)))).tobytes(), k
        else:
            assert np.isnan(got)
    assert noise_sigma(np.full((4, 5), np.nan)) == 0.0
