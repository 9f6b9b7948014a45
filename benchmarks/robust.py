"""The frame route on random scene layouts (``stages.render.rig.random_layout``).

    .venv/bin/python benchmarks/robust.py [--layouts 50] [--frames 2] [--detector classical]
                                          [--model ARTIFACT]

Each layout (seeds fixed below) renders ``--frames`` frames of the thesis
rig, spread over the revolution, and runs the whole per-frame route
(detection in both cameras, rectification, triangulation, the laser plane and
the cross-camera repair). Per layout:

- coverage: profile points / rows where the simulator's line is on the drum
  (truth-visible rows; can exceed 100 % by the rectified resampling);
- gross: the share of profile points with a radial error of 0.1 mm or more;
- RMS radial error (um) of the points;
- crisp run: per camera, the longest run of rows where the true line is
  crisp (its peak at least ``CRISP_SNR`` times the background noise under
  it, not clipped) and the detector gives no centre within 1 px of it
  (its best track); "route" is the same on the tracks the frame route
  chose (``frame_tracks``: the best, spliced with the second where the
  other camera says so on the laser plane);
- detector coverage: per camera, the share of truth rows with a centre
  within 1 px.

Printed: one line per layout, the worst layouts, and the summary against
the goals (coverage median >= 99 %, worst >= 97 %; gross <= 0.1 %; no crisp
run of 8 rows or more).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
import warnings
from functools import lru_cache

import numpy as np

from stages.evaluate import radial_errors
from stages.frame.profile import frame_tracks
from stages.frame.rectify import stereo_rectification
from stages.geometry import turntable_frame
from stages.render.presets import default_drum, preset
from stages.render.rig import Ambient, make_renderer

#: Layout seeds of the benchmark: fixed, so that runs compare.
LAYOUT_SEEDS = tuple(range(1001, 1101))
#: A line at least this many times the background noise is crisp.
CRISP_SNR = 10.0
GROSS_MM = 0.1


def longest_run(mask: np.ndarray) -> int:
    """The longest run of True in a 1D boolean array."""
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


@lru_cache(maxsize=4)
def _setup(layout_seed: int, preset_name: str):
    rig = preset(preset_name, frames=2500)
    ren = make_renderer(rig, default_drum(), Ambient.random(layout_seed), layout_seed)
    return ren, stereo_rectification(ren.calib, ren.windows), turntable_frame(ren.calib)


def evaluate_layout(layout_seed: int, detector, frames: int = 2,
                    preset_name: str = "thesis") -> dict:
    """The figures of one random layout (see the module's docstring)."""
    ren, rect, world = _setup(layout_seed, preset_name)
    pulses = ren.rig.pulses_per_rev
    ks = [int(round(i * pulses / max(frames, 1))) % pulses for i in range(frames)]
    n_pts = n_vis = 0
    errs = []
    crisp_run = route_run = 0
    det_hit = det_rows = 0
    det_s = 0.0
    for k in ks:
        images, truth = ren.render(k, extra=True)
        prof, *tracks = frame_tracks(images["left"], images["right"], rect, world, detector)
        theta = np.array([2 * np.pi * k / pulses])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            e = radial_errors(prof.xyz[None], theta, ren.vibration[k:k + 1], ren.drum)[0]
        errs.append(e[np.isfinite(e)])
        n_pts += int(np.isfinite(prof.xyz[:, 0]).sum())
        n_vis += int(np.isfinite(truth["points_left"][:, 0]).sum())
        for camera, track in zip(("left", "right"), tracks):
            t0 = time.perf_counter()
            det = detector(images[camera])
            det_s += time.perf_counter() - t0
            c = truth[f"centre_{camera}"].astype(np.float64)
            has = np.isfinite(c)
            hit = has & (np.abs(det.centre - c) <= 1.0)
            crisp = has & (truth[f"peak_{camera}"] >= CRISP_SNR * truth[f"noise_{camera}"]) \
                & ~truth[f"clipped_{camera}"]
            crisp_run = max(crisp_run, longest_run(crisp & ~hit))
            on = has & (np.abs(track.centre - c) <= 1.0)
            route_run = max(route_run, longest_run(crisp & ~on))
            det_hit += int(hit.sum())
            det_rows += int(has.sum())
    e = np.concatenate(errs)
    return {"layout": layout_seed, "coverage": n_pts / max(n_vis, 1),
            "gross": float(np.mean(np.abs(e) >= GROSS_MM)) if e.size else 1.0,
            "n_gross": int(np.sum(np.abs(e) >= GROSS_MM)), "points": int(e.size),
            "rms_um": float(np.sqrt(np.mean(e ** 2)) * 1000) if e.size else float("nan"),
            "crisp_run": crisp_run, "route_run": route_run, "det_coverage": det_hit / max(det_rows, 1),
            "detect_ms": det_s * 1000 / (2 * len(ks))}


def summary(results: list[dict]) -> dict:
    cov = np.array([r["coverage"] for r in results])
    pts = sum(r["points"] for r in results)
    return {"layouts": len(results), "coverage_median": float(np.median(cov)),
            "coverage_worst": float(cov.min()),
            "gross": sum(r["n_gross"] for r in results) / max(pts, 1),
            "crisp_run_max": max(r["crisp_run"] for r in results),
            "route_run_max": max(r["route_run"] for r in results),
            "det_coverage_median": float(np.median([r["det_coverage"] for r in results])),
            "det_coverage_worst": float(min(r["det_coverage"] for r in results))}


def main() -> None:
    from stages.frame.detect.registry import get_detector
    ap = argparse.ArgumentParser()
    ap.add_argument("--layouts", type=int, default=50)
    ap.add_argument("--frames", type=int, default=2, help="frames per layout")
    ap.add_argument("--detector", default="classical")
    ap.add_argument("--model", default=None,
                    help="a learned detector's model folder (from `stereolaser train` or "
                         "benchmarks/learned.py) instead of --detector")
    ap.add_argument("--worst", type=int, default=8)
    args = ap.parse_args()
    if args.model:
        from flows.learn import spec_for
        spec = spec_for(Path(args.model))
        args.detector = spec.name
    else:
        spec = get_detector(args.detector)
    detector = spec.build()
    results = []
    for seed in LAYOUT_SEEDS[:args.layouts]:
        r = evaluate_layout(seed, detector, args.frames)
        results.append(r)
        print(f"layout {seed}: coverage {r['coverage'] * 100:6.2f} %, gross {r['gross'] * 100:.3f} %"
              f", RMS {r['rms_um']:6.1f} um, crisp run {r['crisp_run']:4d} (route "
              f"{r['route_run']:4d}), detector coverage "
              f"{r['det_coverage'] * 100:6.2f} %, {r['detect_ms']:.1f} ms/image", flush=True)
    print("worst layouts (by coverage):")
    for r in sorted(results, key=lambda r: r["coverage"])[:args.worst]:
        print(f"  layout {r['layout']}: coverage {r['coverage'] * 100:.2f} %, gross "
              f"{r['gross'] * 100:.3f} %, crisp run {r['crisp_run']}")
    s = summary(results)
    print(f"{s['layouts']} layouts x {args.frames} frames, detector {args.detector}: coverage "
          f"median {s['coverage_median'] * 100:.2f} % (goal >= 99), worst "
          f"{s['coverage_worst'] * 100:.2f} % (goal >= 97); gross {s['gross'] * 100:.3f} % "
          f"(goal <= 0.1); longest crisp missed run {s['crisp_run_max']} rows (goal < 8; on "
          f"the tracks the frame route chose {s['route_run_max']}); "
          f"detector coverage median {s['det_coverage_median'] * 100:.2f} %, worst "
          f"{s['det_coverage_worst'] * 100:.2f} %")


if __name__ == "__main__":
    main()
