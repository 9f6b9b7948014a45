"""The frame route on random scene layouts (``stages.render.rig.random_layout``).

    .venv/bin/python benchmarks/robust.py [--layouts 50] [--frames 2] [--detector classical]
                                          [--model ARTIFACT] [--scan-frames N]
                                          [--seeds FIRST-LAST | tuning]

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

With ``--scan-frames N`` each layout is one scan of N frames spread over
the revolution, run as the frame flow runs a scan: the sample frames' own
planes give the scan's laser plane (``laserplane.scan_plane``), every frame
is profiled again with it as the prior, and both passes are judged (the
line "own planes": each frame on its own plane, as without the option).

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

from stages.evaluate import laser_sheet, radial_errors
from stages.frame.laserplane import plane_angle_deg, sample_frames, scan_plane
from stages.frame.profile import ProfileParams, camera_centres, frame_tracks, plane_sample
from stages.frame.rectify import stereo_rectification
from stages.geometry import turntable_frame
from stages.render.presets import default_drum, preset
from stages.render.rig import Ambient, make_renderer

#: Layout seeds of the benchmark: fixed, so that runs compare.
LAYOUT_SEEDS = tuple(range(1001, 1101))
#: Seeds the scan prior's thresholds were looked at on (``--seeds tuning``):
#: apart from the reported ones.
TUNING_SEEDS = tuple(range(2001, 2031))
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
                    preset_name: str = "thesis", scan: bool = False) -> dict:
    """The figures of one random layout (see the module's docstring).

    With ``scan`` the ``frames`` frames are one scan, as the frame flow
    runs it: their own planes give the scan's laser plane
    (``laserplane.scan_plane``, on a sample of ``ProfileParams
    .scan_plane_frames`` of them), and every frame is then profiled with it
    as the prior; the figures are of that second pass, with those of the
    first (each frame on its own plane) under ``"own"``.
    """
    ren, rect, world = _setup(layout_seed, preset_name)
    pulses = ren.rig.pulses_per_rev
    ks = [int(round(i * pulses / max(frames, 1))) % pulses for i in range(frames)]
    if not scan:
        return _judge(layout_seed, ren, rect, world, detector, ks, None, [None] * len(ks))
    renders = [ren.render(k, extra=True) for k in ks]
    first = [frame_tracks(im["left"], im["right"], rect, world, detector) for im, _ in renders]
    own = _judge(layout_seed, ren, rect, world, detector, ks, renders, first)
    picks = sample_frames(len(ks), ProfileParams().scan_plane_frames)
    plane = scan_plane(np.array([first[i][0].plane for i in picks]),
                       [plane_sample(first[i][0], rect) for i in picks],
                       cameras=camera_centres(rect), view_share=ProfileParams().view_share)
    prior = None if plane is None else plane.plane
    second = [frame_tracks(im["left"], im["right"], rect, world, detector, prior=prior)
              for im, _ in renders]
    out = _judge(layout_seed, ren, rect, world, detector, ks, renders, second)
    true = laser_sheet(rect.R1, world)
    out["own"] = own
    out["prior_deg"] = plane_angle_deg(prior, true) if prior is not None else float("nan")
    out["own_deg_max"] = max((plane_angle_deg(p[0].plane, true) for p in first
                              if np.all(np.isfinite(p[0].plane))), default=float("nan"))
    out["deg_max"] = max((plane_angle_deg(p[0].plane, true) for p in second
                          if np.all(np.isfinite(p[0].plane))), default=float("nan"))
    return out


def _judge(layout_seed: int, ren, rect, world, detector, ks, renders, routes) -> dict:
    """The figures of frames ``ks`` (rendered here where ``renders`` is
    None; routed here, on their own planes, where a route is None)."""
    pulses = ren.rig.pulses_per_rev
    n_pts = n_vis = 0
    errs = []
    crisp_run = route_run = 0
    det_hit = det_rows = 0
    det_s = 0.0
    for i, k in enumerate(ks):
        images, truth = ren.render(k, extra=True) if renders is None else renders[i]
        if routes[i] is None:
            prof, *tracks = frame_tracks(images["left"], images["right"], rect, world, detector)
        else:
            prof, *tracks = routes[i]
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
    ap.add_argument("--scan-frames", type=int, default=0,
                    help="judge each layout as one scan of this many frames, profiled as the "
                         "frame flow does (the scan's laser plane as every frame's prior), "
                         "against the same frames each on its own plane")
    ap.add_argument("--seeds", default=None,
                    help="layout seeds FIRST-LAST instead of the first --layouts (e.g. 1051-1100)"
                         "; 'tuning' for TUNING_SEEDS")
    args = ap.parse_args()
    if args.model:
        from flows.learn import spec_for
        spec = spec_for(Path(args.model))
        args.detector = spec.name
    else:
        spec = get_detector(args.detector)
    detector = spec.build()
    if args.seeds == "tuning":
        seeds = TUNING_SEEDS
    elif args.seeds:
        a, b = (int(v) for v in args.seeds.split("-"))
        seeds = tuple(range(a, b + 1))
    else:
        seeds = LAYOUT_SEEDS[:args.layouts]
    scan = args.scan_frames > 0
    if scan:
        args.frames = args.scan_frames
    results = []
    for seed in seeds:
        r = evaluate_layout(seed, detector, args.frames, scan=scan)
        results.append(r)
        print(f"layout {seed}: coverage {r['coverage'] * 100:6.2f} %, gross {r['gross'] * 100:.3f} %"
              f", RMS {r['rms_um']:6.1f} um, crisp run {r['crisp_run']:4d} (route "
              f"{r['route_run']:4d}), detector coverage "
              f"{r['det_coverage'] * 100:6.2f} %, {r['detect_ms']:.1f} ms/image", flush=True)
        if scan:
            o = r["own"]
            print(f"    own planes: coverage {o['coverage'] * 100:6.2f} %, gross "
                  f"{o['gross'] * 100:.3f} %, RMS {o['rms_um']:6.1f} um; plane off the sheet: "
                  f"scan {r['prior_deg']:.3f} deg, frames at most {r['deg_max']:.3f} deg "
                  f"(own {r['own_deg_max']:.3f})", flush=True)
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
    if scan:
        o = summary([r["own"] for r in results])
        rms = [r["rms_um"] for r in results]
        rms_own = [r["own"]["rms_um"] for r in results]
        print(f"  each frame on its own plane: coverage median {o['coverage_median'] * 100:.2f} %"
              f", worst {o['coverage_worst'] * 100:.2f} %; gross {o['gross'] * 100:.3f} %; RMS "
              f"median {np.nanmedian(rms_own):.1f} um, worst {np.nanmax(rms_own):.1f} um "
              f"(with the scan's plane: median {np.nanmedian(rms):.1f}, worst "
              f"{np.nanmax(rms):.1f} um)")


if __name__ == "__main__":
    main()
