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
