"""The classical detector on a real photograph: the Horus scanner's red line
on a plaster bust in room light (../shared/data/horus-laser/).

    .venv/bin/python benchmarks/horus.py

Reference: the background-subtracted red channel (laser.png - laser_background.png),
where the line is clean; per row, the grey centre of gravity of the pixels
above half the row's maximum within +-3 line widths of it, on rows whose
maximum stands at least ``--min-peak`` grey above zero. The detector runs on
``laser.png`` alone (red channel). Printed: the share of reference rows where
the detector's centre is within 0.5 px (and 1 px), the rows it missed.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from stages.frame.detect.classical import detect_line

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "horus-laser"


def reference_centres(clean: np.ndarray, min_peak: float, half_window: int) -> np.ndarray:
    ref = np.full(clean.shape[0], np.nan)
    for r in range(clean.shape[0]):
        row = clean[r].astype(np.float64)
        m = int(np.argmax(row))
        if row[m] < min_peak:
            continue
        lo, hi = max(m - half_window, 0), min(m + half_window + 1, row.size)
        w = row[lo:hi] - 0.5 * row[m]
        w[w < 0] = 0
        ref[r] = float((w * np.arange(lo, hi)).sum() / w.sum())
    return ref


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--min-peak", type=float, default=60.0)
    args = ap.parse_args()
    photo = cv2.imread(str(args.data / "laser.png"))
    background = cv2.imread(str(args.data / "laser_background.png"))
    if photo is None or background is None:
        raise SystemExit(f"{args.data}: laser.png / laser_background.png not readable")
    red = photo[:, :, 2]
    clean = np.clip(red.astype(np.int16) - background[:, :, 2].astype(np.int16), 0, 255)
    det = detect_line(red)
    ref = reference_centres(clean, args.min_peak, int(np.ceil(3 * det.line_width_px)))
    has = np.isfinite(ref)
    err = np.abs(det.centre[has] - ref[has])
    found = np.isfinite(err)
    print(f"image {red.shape[1]}x{red.shape[0]}, line FWHM (smoothed) {det.line_width_px:.1f} px")
    print(f"reference rows {has.sum()}, detector found {found.sum()} of them "
          f"({found.mean() * 100:.1f} %)")
    print(f"within 0.5 px: {np.mean(err[found] <= 0.5) * 100:.1f} % of found, "
          f"{np.sum(err[found] <= 0.5) / has.sum() * 100:.1f} % of reference rows; "
          f"within 1 px: {np.sum(err[found] <= 1.0) / has.sum() * 100:.1f} %")
    print(f"median |difference| {np.median(err[found]):.3f} px")


if __name__ == "__main__":
    main()
