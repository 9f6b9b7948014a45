"""The classical detector on every real photograph in ../shared/data.

    .venv/bin/python benchmarks/horus.py [--data ../shared/data]

- ``laser-lines/<name>.png`` with ``<name>.reference.csv`` (see its README):
  a reference made apart from this project. Judged on its ``LINE`` rows (the
  share found within 0.5 px and within 1 px) and its ``NOLINE`` rows (rows
  where the detector reports a line: should be none).
- ``horus-laser/laser.png``: the Horus scanner's red line on a plaster bust;
  reference from the background-subtracted red channel
  (laser.png - laser_background.png), per row the grey centre of gravity of
  the pixels above half the row's maximum within +-3 line widths of it, on
  rows whose maximum stands at least ``--min-peak`` grey above zero.

The detector runs on the photograph alone, in its red channel (the laser's).
Every channel (blue, green, red and grey) is also run once, to show that
none of them crashes. Goal: at least 95 % of LINE rows within 1 px, nothing
on NOLINE rows, no crash.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import cv2
import numpy as np

from stages.frame.detect.classical import detect_line

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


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


def read_reference(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(centre (rows,) NaN except on LINE rows, noline (rows,) bool)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    n = max(int(r["row"]) for r in rows) + 1
    centre = np.full(n, np.nan)
    noline = np.zeros(n, bool)
    for r in rows:
        i = int(r["row"])
        if r["status"] == "LINE":
            centre[i] = float(r["centre_px"])
        elif r["status"] == "NOLINE":
            noline[i] = True
    return centre, noline


def channels_run(photo: np.ndarray) -> list[str]:
    """Every channel through the detector; the ones that failed, with why."""
    failed = []
    planes = {"blue": photo[:, :, 0], "green": photo[:, :, 1], "red": photo[:, :, 2],
              "gray": cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY)}
    for name, plane in planes.items():
        try:
            detect_line(np.ascontiguousarray(plane))
        except Exception as exc:  # noqa: BLE001 - the benchmark reports any failure
            failed.append(f"{name}: {type(exc).__name__}: {exc}")
    return failed


def score(name: str, centre: np.ndarray, ref: np.ndarray, noline: np.ndarray | None) -> dict:
    has = np.isfinite(ref)
    err = np.abs(centre[has] - ref[has])
    out = {"name": name, "line_rows": int(has.sum()),
           "found": float(np.mean(np.isfinite(err))) if has.any() else float("nan"),
           "within_05": float(np.mean(err <= 0.5)) if has.any() else float("nan"),
           "within_1": float(np.mean(err <= 1.0)) if has.any() else float("nan"),
           "noline_rows": int(noline.sum()) if noline is not None else 0,
           "noline_reported": int(np.isfinite(centre[noline]).sum()) if noline is not None else 0}
    return out


def evaluate(data: Path, min_peak: float = 60.0) -> list[dict]:
    results = []
    for png in sorted((data / "laser-lines").glob("*.png")):
        if png.stem.endswith("_background"):
            continue
        photo = cv2.imread(str(png))
        ref_path = png.with_suffix(".reference.csv")
        if photo is None or not ref_path.exists():
            raise SystemExit(f"{png}: not readable, or no {ref_path.name}")
        ref, noline = read_reference(ref_path)
        det = detect_line(np.ascontiguousarray(photo[:, :, 2]))
        r = score(f"laser-lines/{png.name}", det.centre, ref, noline)
        r["crashes"] = channels_run(photo)
        results.append(r)
    horus = data / "horus-laser"
    photo = cv2.imread(str(horus / "laser.png"))
    background = cv2.imread(str(horus / "laser_background.png"))
    if photo is not None and background is not None:
        red = np.ascontiguousarray(photo[:, :, 2])
        clean = np.clip(red.astype(np.int16) - background[:, :, 2].astype(np.int16), 0, 255)
        det = detect_line(red)
        ref = reference_centres(clean, min_peak, int(np.ceil(3 * det.line_width_px)))
        r = score("horus-laser/laser.png", det.centre, ref, None)
        r["crashes"] = channels_run(photo)
        results.append(r)
    return results


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--min-peak", type=float, default=60.0)
    args = ap.parse_args()
    results = evaluate(args.data, args.min_peak)
    for r in results:
        print(f"{r['name']}: LINE rows {r['line_rows']}, found {r['found'] * 100:.1f} %, within "
              f"0.5 px {r['within_05'] * 100:.1f} %, within 1 px {r['within_1'] * 100:.1f} %; "
              f"NOLINE rows {r['noline_rows']}, reported on {r['noline_reported']}; crashes: "
              f"{'; '.join(r['crashes']) or 'none'}")
    worst = min(results, key=lambda r: r["within_1"])
    print(f"worst within 1 px: {worst['name']} {worst['within_1'] * 100:.1f} % (goal >= 95); "
          f"NOLINE rows reported: {sum(r['noline_reported'] for r in results)} (goal 0); "
          f"crashes: {sum(len(r['crashes']) for r in results)} (goal 0)")


if __name__ == "__main__":
    main()
