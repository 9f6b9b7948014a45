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
