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
