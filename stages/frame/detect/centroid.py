"""A simple baseline: grey centre of gravity above a threshold per row, as
HALCON's sheet-of-light and the Horus scanner do. No tracking, no special
cases: the yardstick the classical detector is measured against."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from stages.frame.detect import flags as F
from stages.frame.detect.classical import LineDetection, to_grey8


@dataclass(frozen=True)
class CentroidParams:
    """Threshold (8-bit grey above the row's median) and window half-width (px)."""

    threshold_grey: float = 40.0
    half_window_px: int = 6

    def to_dict(self) -> dict:
        return asdict(self)


def detect_centroid(image: np.ndarray, params: CentroidParams = CentroidParams()) -> LineDetection:
    """Per row: the brightest pixel, then the centre of gravity of the grey
    values above ``median + threshold`` within +-``half_window_px`` of it."""
    grey = to_grey8(image)
    rows, cols = grey.shape
    peak_col = np.argmax(grey, axis=1)
    base = np.median(grey, axis=1)
    offs = np.arange(-params.half_window_px, params.half_window_px + 1)
    idx = np.clip(peak_col[:, None] + offs[None, :], 0, cols - 1)
    vals = np.take_along_axis(grey, idx, axis=1) - (base + params.threshold_grey)[:, None]
    w = np.clip(vals, 0, None)
    total = w.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = (w * idx).sum(axis=1) / total
    found = total > 0
    centre[~found] = np.nan
    flags = np.where(found, 0, F.HOLE).astype(np.uint16)
    peak = grey[np.arange(rows), peak_col] - base
    return LineDetection(centre.astype(np.float64), peak.astype(np.float64),
                         np.zeros(rows), flags)
