"""The single-image cylinder gauge on randomized top views (issue 18).

The thesis's three cylinders (chapter 7, Table 7.1) at its five positions,
each seen in ``--looks`` random views drawn from
``stages.render.cylinder.GaugeViewRanges`` (rim bright, dark or absent and
1-8 px wide, inner-wall shading, floor texture and specular spot, textured
table, camera tilt up to 2 deg, lens distortion, positions across the image,
noise and blur), rendered on the thesis's 4112x3008 sensor (the can and the drum on a
half-size one unless ``--full``). Accuracy % =
100 - |error| / true * 100; the goal is >= 99.5 % for both figures in every
view. A view the gauge refuses (no consistent pair of contours) counts as a
failure and is listed.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/gauge.py [--looks 10] [--first-look 0] [--jobs 2]
[--full] [--cylinders C1,C2,C3] [--positions left,...] [--views C3/right/1,...]
[--worst 10] [--json OUT.jsonl]``
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stages.rig.gauge import GaugeError, gauge  # noqa: E402
from stages.render.cylinder import (POSITIONS, THESIS_PIXEL_MM, THESIS_SENSOR_PX,  # noqa: E402
                                    CylinderSpec, random_gauge_view, render_cylinder)

GOAL = 99.5
#: (name, diameter mm, height mm, camera-to-plane mm (thesis L1612), lens mm,
#: sensor scale); lenses as in benchmarks/calibration.py (the thesis gives
#: none). The small cylinder is seen on the full sensor: at half size its foot
#: lies only 9 px inside its top, within a rim's width, and a centred view of
#: it is ambiguous. The can and the drum (65 and 145 px between the contours
#: at half size) are seen on a half-size sensor to keep the run short;
#: ``--full`` puts them on the full sensor too.
CYLINDERS = [("C1 small 30x30", 30.0, 30.0, 351.94, 16.0, 1.0),
             ("C2 can 73x125", 73.0, 125.0, 351.94, 16.0, 0.5),
             ("C3 drum 495x370", 495.0, 370.0, 1060.62, 8.0, 0.5)]


def accuracy(measured: float, true: float) -> float:
    return 100.0 - abs(measured - true) / true * 100.0


def one_view(task: tuple) -> dict:
    (name, diameter, height, distance, lens, scale), position, look = task
    rng = np.random.default_rng([18, int(diameter), POSITIONS.index(position), look])
    size = tuple(int(round(v * scale)) for v in THESIS_SENSOR_PX)
    view = random_gauge_view(rng, CylinderSpec(diameter, height), distance,
                             lens / THESIS_PIXEL_MM * scale, size, position)
    t0 = time.perf_counter()
    image = render_cylinder(view.camera, view.cylinder, view.centre_xy, view.look,
                            seed=int(rng.integers(2 ** 31)))
    t1 = time.perf_counter()
    row = {"cylinder": name, "position": position, "look": look, "sensor_px": list(size),
           **view.describe(),
           "render_s": t1 - t0}
    try:
        result = gauge(image, view.camera)
    except (GaugeError, ValueError, np.linalg.LinAlgError) as exc:
        row.update(error=str(exc), gauge_s=time.perf_counter() - t1,
                   diameter_acc=float("nan"), height_acc=float("nan"))
        return row
    row.update(gauge_s=time.perf_counter() - t1, diameter_mm=result.diameter_mm,
               height_mm=result.height_mm, case=result.case,
               diameter_acc=accuracy(result.diameter_mm, diameter),
               height_acc=accuracy(result.height_mm, height),
               contours=len(result.contours),
               support=[result.contours[k].support for k in (result.top_index, result.bottom_index)])
    return row


def worst(row: dict) -> float:
    if "error" in row:
        return -1.0
    return min(row["diameter_acc"], row["height_acc"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--looks", type=int, default=10, help="random views per cylinder and position")
    ap.add_argument("--first-look", type=int, default=0,
                    help="number of the first look (looks first..first+looks-1): fresh looks "
                         "beside the default 0..9")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--full", action="store_true", help="every cylinder on the full sensor")
    ap.add_argument("--worst", type=int, default=10, help="worst views printed")
    ap.add_argument("--cylinders", default="C1,C2,C3", help="which cylinders (C1,C2,C3)")
    ap.add_argument("--positions", default=",".join(POSITIONS), help="which positions")
    ap.add_argument("--views", default="",
                    help="only these views, e.g. C3/right/1,C1/top/4 (cylinder/position/look; "
                         "the same random draws as in the full run)")
    ap.add_argument("--json", type=Path, help="write one JSON line per view here")
    args = ap.parse_args()
    chosen = [c for c in CYLINDERS if c[0].split()[0] in args.cylinders.split(",")]
    if args.full:
        chosen = [c[:5] + (1.0,) for c in chosen]
    positions = [p for p in POSITIONS if p in args.positions.split(",")]
    # Look by look, so that a run cut short has seen every cylinder and position.
    looks = range(args.first_look, args.first_look + args.looks)
    tasks = [(c, p, k) for k in looks for c in chosen for p in positions]
    if args.views:
        wanted = {tuple(v.split("/")) for v in args.views.split(",")}
        tasks = [(c, p, k) for c in chosen for p in POSITIONS for k in range(max(looks.stop, 100))
                 if (c[0].split()[0], p, str(k)) in wanted]
        chosen = [c for c in chosen if any(t[0] == c for t in tasks)]
        positions = [p for p in positions if any(t[1] == p for t in tasks)]
    start = time.perf_counter()
    out = open(args.json, "w") if args.json else None
    rows = []
    with ProcessPoolExecutor(max(args.jobs, 1)) as pool:
        for row in pool.map(one_view, tasks):
            rows.append(row)
            if out:
                out.write(json.dumps(row) + "\n")
                out.flush()
    if out:
        out.close()
    wall = time.perf_counter() - start
    print(f"{len(rows)} views, {wall:.0f} s wall, mean render {np.mean([r['render_s'] for r in rows]):.1f} s,"
          f" mean gauge {np.mean([r['gauge_s'] for r in rows]):.1f} s")
    print(f"{'cylinder':18s} {'position':8s} {'views':>5s} {'refused':>7s} "
          f"{'min D %':>8s} {'min h %':>8s} {'mean D %':>8s} {'mean h %':>8s}")
    for c in chosen:
        for p in positions:
            sub = [r for r in rows if r["cylinder"] == c[0] and r["position"] == p]
            ok = [r for r in sub if "error" not in r]
            d = [r["diameter_acc"] for r in ok] or [float("nan")]
            h = [r["height_acc"] for r in ok] or [float("nan")]
            print(f"{c[0]:18s} {p:8s} {len(sub):5d} {len(sub) - len(ok):7d} {min(d):8.3f} "
                  f"{min(h):8.3f} {np.mean(d):8.3f} {np.mean(h):8.3f}")
    passed = [r for r in rows if worst(r) >= GOAL]
    print(f"views meeting >= {GOAL} % for both: {len(passed)} / {len(rows)}")
    print(f"worst {args.worst} views:")
    for r in sorted(rows, key=worst)[: args.worst]:
        what = (f"REFUSED: {r['error'][:150]}" if "error" in r else
                f"D {r['diameter_mm']:.3f} mm ({r['diameter_acc']:.3f} %), "
                f"h {r['height_mm']:.3f} mm ({r['height_acc']:.3f} %)")
        print(f"  {r['cylinder']} {r['position']} look {r['look']}: rim {r['rim']} "
              f"{r['rim_width_px']:.1f} px, tilt {np.hypot(*r['tilt_deg']):.2f} deg, "
              f"k1 {r['dist'][0]:+.3f}, blur {r['blur_px']:.2f}, spot {r['spot_gain']:.0f}: {what}")


if __name__ == "__main__":
    main()
