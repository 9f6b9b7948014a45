"""Calibration and single-image gauge against known truth (issue 7).

1. OpenCV's stereo chessboard sample (real images): stereo RMS and baseline
   in squares, ours and, for reference, OpenCV's ``stereo_calib`` recipe.
2. Simulated boards of the thesis and demo rigs: intrinsics, baseline and
   turntable axis recovered through ``calibrate_folders`` vs the truth.
3. The gauge on simulated open cylinders of the thesis's three sizes at its
   five positions: accuracy % = 100 - |error| / true * 100, against the
   thesis's Table 7.1 (94-99.7 %); the goal is >= 99.5 % everywhere.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/calibration.py [--quick]``
(``--quick``: the demo rig only, the gauge on half-size sensors).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flows.calibrate import calibrate_folders, simulate_boards  # noqa: E402
from stages.rig.boards import parse_board# noqa: E402
from stages.rig.gauge import gauge  # noqa: E402
from stages.render.boards import pixel_rays  # noqa: E402
from stages.render.cylinder import (THESIS_PIXEL_MM, THESIS_SENSOR_PX, CylinderSpec,  # noqa: E402
                                    plane_camera, render_cylinder, thesis_positions)
from storage.boards import read_calibration  # noqa: E402

DATA = Path("/work/shared/data/opencv-stereo-chessboard")
GOAL = 99.5
#: Table 7.1 (L1601-1610): (height cm, diameter cm, accuracy %) per position.
TABLE_7_1 = {
    "C1 plastic 30x30": {"left": (2.79, 2.8, 94.0), "right": (2.87, 3.0, 97.83),
                         "centre": (2.89, 3.0, 98.16), "top": (2.69, 2.9, 96.83),
                         "bottom": (2.75, 2.9, 95.5)},
    "C2 can 73x125": {"left": (11.58, 7.22, 94.94), "right": (12.38, 7.21, 98.93),
                      "centre": (12.43, 7.22, 99.24), "top": (12.49, 7.22, 99.54),
                      "bottom": (12.37, 7.22, 98.93)},
    "C3 drum 495x370": {"left": (36.71, 49.26, 99.39), "right": (36.85, 48.98, 99.22),
                        "centre": (36.92, 49.17, 99.53), "top": (35.74, 48.79, 97.72),
                        "bottom": (36.98, 49.24, 99.67)},
}
#: (name, diameter mm, height mm, camera-to-plane mm (thesis L1612), lens mm).
#: The thesis gives no lens; 16 mm (the stereo rig's) for C1-C2, 8 mm for the
#: drum so that it fits the sensor at 1060 mm.
CYLINDERS = [("C1 plastic 30x30", 30.0, 30.0, 351.94, 16.0),
             ("C2 can 73x125", 73.0, 125.0, 351.94, 16.0),
             ("C3 drum 495x370", 495.0, 370.0, 1060.62, 8.0)]


def accuracy(measured: float, true: float) -> float:
    return 100.0 - abs(measured - true) / true * 100.0


def opencv_sample() -> None:
    print("== 1. OpenCV stereo chessboard sample (9x6, 13 pairs, square = 1) ==")
    if not DATA.is_dir():
        print(f"   {DATA} not found; skipped")
        return
    t0 = time.time()
    run = calibrate_folders(DATA, DATA, parse_board("chessboard:9x6:1"))
    s = run.stereo
    dropped = ", ".join(f"{run.paired[i]} ({why})" for i, why in sorted(s.reasons.items())) or "none"
    print(f"   ours:   stereo RMS {s.rms_px:.3f} px, mono L {s.mono_left.rms_px:.3f} / "
          f"R {s.mono_right.rms_px:.3f} px, epipolar RMS {s.epipolar_rms_px:.3f} px, "
          f"baseline {s.baseline_mm:.3f} squares, {len(s.used)} pairs used "
          f"({time.time() - t0:.1f} s)")
    print(f"           views dropped: {dropped}")
    # OpenCV's samples/cpp/stereo_calib.cpp: 11x11 refinement windows, shared
    # focal length, k1 k2 only, all pairs.
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2)
    left, right = [], []
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 0.01)
    for n in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14):
        for side, acc in (("left", left), ("right", right)):
            img = cv2.imread(str(DATA / f"{side}{n:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
            _, c = cv2.findChessboardCorners(img, (9, 6), cv2.CALIB_CB_ADAPTIVE_THRESH
                                             | cv2.CALIB_CB_NORMALIZE_IMAGE)
            acc.append(cv2.cornerSubPix(img, c, (11, 11), (-1, -1), crit))
    objs = [obj] * len(left)
    flags = (cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST
             | cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_SAME_FOCAL_LENGTH
             | cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5)
    k1 = cv2.initCameraMatrix2D(objs, left, (640, 480), 0)
    k2 = cv2.initCameraMatrix2D(objs, right, (640, 480), 0)
    out = cv2.stereoCalibrate(objs, left, right, k1, None, k2, None, (640, 480), flags=flags,
                              criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-5))
    print(f"   OpenCV stereo_calib recipe (reference): stereo RMS {out[0]:.3f} px, baseline "
          f"{np.linalg.norm(out[6]):.3f} squares")


def simulated_boards(preset: str, views: int, turntable_views: int) -> None:
    print(f"== 2. Simulated boards, {preset} rig: {views} stereo pairs, {turntable_views} "
          "turntable views (board lying on the table, seen by the level rig) ==")
    board = parse_board("chessboard:9x6:30")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        paths = simulate_boards(tmp, board, preset, views, turntable_views, seed=7)
        t1 = time.time()
        truth = read_calibration(paths["truth"])
        ppr = truth.extra["simulated"]["pulses_per_rev"]
        run = calibrate_folders(paths["left"], paths["right"], board, paths["turntable"],
                                pulses_per_rev=ppr)
        t2 = time.time()
    c, s = run.calibration, run.stereo
    print(f"   render {t1 - t0:.0f} s, calibrate {t2 - t1:.0f} s; stereo RMS {s.rms_px:.3f} px, "
          f"epipolar RMS {s.epipolar_rms_px:.3f} px, {len(s.used)} pairs used, verdict "
          f"{'PASS' if run.passed else 'FAIL'}")
    rows = []
    for side in ("left", "right"):
        kt, kc = getattr(truth, side).K, getattr(c, side).K
        for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            rows.append((f"{side} {name} px", kt[i, j], kc[i, j]))
        rows.append((f"{side} k1", getattr(truth, side).dist[0], getattr(c, side).dist[0]))
    rows.append(("baseline mm", truth.baseline_mm, c.baseline_mm))
    rot = np.degrees(np.arccos(np.clip((np.trace(c.R @ truth.R.T) - 1) / 2, -1, 1)))
    print(f"   {'parameter':<16} {'truth':>11} {'recovered':>11} {'error':>10}")
    for name, t, r in rows:
        print(f"   {name:<16} {t:11.4f} {r:11.4f} {r - t:+10.4f}")
    print(f"   {'R (angle) deg':<16} {'':>11} {'':>11} {rot:10.4f}")
    if run.turntable_fit is not None:
        f = run.turntable_fit
        axis_err = np.degrees(np.arccos(min(1.0, float(c.turntable.axis @ truth.turntable.axis))))
        off = c.turntable.origin - truth.turntable.origin
        print(f"   turntable axis   truth [{', '.join(f'{v:.5f}' for v in truth.turntable.axis)}]"
              f"  fitted [{', '.join(f'{v:.5f}' for v in c.turntable.axis)}]  error "
              f"{axis_err:.4f} deg")
        print(f"   turntable origin truth [{', '.join(f'{v:.2f}' for v in truth.turntable.origin)}]"
              f" mm  error [{', '.join(f'{v:+.3f}' for v in off)}] mm "
              f"(|{np.linalg.norm(off):.3f}| mm)")
        print(f"   turntable fit residual {f.residual_px:.3f} px / {f.residual_mm:.3f} mm over "
              f"{len(run.turntable_keys)} views"
              + (f"; board not found in {', '.join(run.turntable_missing)}"
                 if run.turntable_missing else ""))


def gauge_table(scale: float) -> None:
    w, h = (int(round(v * scale)) for v in THESIS_SENSOR_PX)
    print(f"== 3. Single-image gauge, thesis camera {w}x{h} px, five positions ==")
    print(f"   {'cylinder':<17} {'position':<7} {'case':>4} {'H mm':>9} {'D mm':>9} "
          f"{'acc H %':>8} {'acc D %':>8}   thesis H/D cm, acc %")
    worst = 100.0
    t0 = time.time()
    for name, diameter, height, distance, lens in CYLINDERS:
        cam = plane_camera((w, h), lens / THESIS_PIXEL_MM * scale, distance)
        cyl = CylinderSpec(diameter, height)
        rays = pixel_rays(cam.K, cam.dist, cam.image_size)
        for n, (pos, centre) in enumerate(thesis_positions(cam, cyl).items()):
            r = gauge(render_cylinder(cam, cyl, centre, seed=n, rays=rays), cam)
            ah, ad = accuracy(r.height_mm, height), accuracy(r.diameter_mm, diameter)
            worst = min(worst, ah, ad)
            th, td, ta = TABLE_7_1[name][pos]
            print(f"   {name:<17} {pos:<7} {r.case:>4} {r.height_mm:9.3f} {r.diameter_mm:9.3f} "
                  f"{ah:8.3f} {ad:8.3f}   {th:5.2f}/{td:5.2f}, {ta:5.2f}")
    verdict = "met" if worst >= GOAL else "NOT met"
    print(f"   worst accuracy {worst:.3f} % (thesis Table 7.1: 94.00-99.67 %); goal >= {GOAL} % "
          f"{verdict} ({time.time() - t0:.0f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="demo rig only, half-size gauge sensor")
    args = parser.parse_args()
    opencv_sample()
    if not args.quick:
        simulated_boards("thesis", 12, 8)
    # The demo rig's board squares are a quarter of the thesis rig's: seen at
    # 11 deg over the table, OpenCV finds them only when the board is square on.
    simulated_boards("demo", 12, 4)
    gauge_table(0.5 if args.quick else 1.0)


if __name__ == "__main__":
    main()
