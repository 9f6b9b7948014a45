"""Defects and holes on parts scanned under random highlight layouts.

    .venv/bin/python benchmarks/randomparts.py [--layouts 3] [--skip 0] [--pulses 2500]
                                               [--frames 300] [--work DIR]

The issue's goal at 2500 pulses on random layouts: every dent of 0.03 mm
or more and every bump of 0.07 mm or more found, no false defects, no false
holes, clean parts pass. Per layout (seeds fixed below, none of
``benchmarks/robust.py``'s), the thesis preset at ``--pulses`` per
revolution renders ``--frames`` frames (a partial turn, 43 deg at the
defaults: a whole turn of three parts renders in about 25 min of CPU) of
three drums under the same random layout: a golden, a clean part and a part with dents and bumps
drawn from the layout's seed (depths, sizes and places over the ranges
below, inside the frames' angles). The golden is registered, both parts
run, and printed per layout and in sum: each injected defect found or not
(a found dent or bump within ``MATCH_MM`` of its centre), false defects on
either part, holes reported missing or extra (the simulated drums have every
hole the golden has), and the verdicts (clean: pass; defective: fail).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from flows.part import make_golden, run_part  # noqa: E402
from flows.simulate import simulate_part  # noqa: E402
from stages.frame.detect.registry import get_detector  # noqa: E402
from stages.render.drum import Defect  # noqa: E402
from stages.render.lot import PartPlan  # noqa: E402
from stages.render.presets import default_drum, preset  # noqa: E402
from stages.render.rig import Ambient  # noqa: E402
from storage.scans.open import open_scans  # noqa: E402
from storage.tables import read_table  # noqa: E402

#: Layout seeds: fixed, so that runs compare (robust.py has 1001-1100,
#: learned.py 2001-2012).
LAYOUT_SEEDS = tuple(range(3001, 3021))
#: A found defect this close to an injected one's centre (mm) is it.
MATCH_MM = 5.0
#: Ranges the defects are drawn from (chosen before any result was seen):
#: the goal's smallest depths up to twice them, sizes from what 10 profiles
#: at 2500 pulses span (6.2 mm of the 495 mm drum) up to 25 mm.
DENT_DEPTH_MM = (0.03, 0.06)
BUMP_HEIGHT_MM = (0.07, 0.14)
LENGTH_MM = (8.0, 25.0)
WIDTH_MM = (8.0, 20.0)
#: Heights (mm) the defects' centres are drawn from: clear of the flange and
#: the end rows of dimples.
Z_MM = (40.0, 200.0)
PER_KIND = 2


def draw_defects(seed: int, first_deg: float, last_deg: float, radius_mm: float
                 ) -> tuple[Defect, ...]:
    """``PER_KIND`` dents and bumps at places inside [first_deg, last_deg]
    (design angles, as the defects table gives them; a margin of their
    length kept from the ends), at least 30 mm apart."""
    rng = np.random.default_rng([seed, 17])
    out: list[Defect] = []
    for kind in ("dent", "bump"):
        for _ in range(PER_KIND):
            for _try in range(200):
                length = rng.uniform(*LENGTH_MM)
                margin = np.degrees((length + 5.0) / radius_mm)
                angle = rng.uniform(first_deg + margin, last_deg - margin)
                z = rng.uniform(*Z_MM)
                if all(np.hypot(np.radians(angle - d.angle_deg) * radius_mm, z - d.z_mm) > 30.0
                       for d in out):
                    break
            depth = (-rng.uniform(*DENT_DEPTH_MM) if kind == "dent"
                     else rng.uniform(*BUMP_HEIGHT_MM))
            out.append(Defect(kind, float(angle), float(z), float(depth), float(length),
                              float(rng.uniform(*WIDTH_MM))))
    return tuple(out)


def match(injected: tuple[Defect, ...], found: list[dict], radius_mm: float) -> list:
    """Each injected defect's nearest found dent or bump within
    ``MATCH_MM`` (each found one used once): (defect, found row or None,
    distance mm or None)."""
    used, out = set(), []
    for d in injected:
        best, dist = None, MATCH_MM
        for i, f in enumerate(found):
            if i in used or f["kind"] not in ("dent", "bump"):
                continue
            da = (f["angle_deg"] - d.angle_deg + 180) % 360 - 180
            dd = float(np.hypot(np.radians(da) * radius_mm, f["z_mm"] - d.z_mm))
            if dd < dist:
                best, dist = i, dd
        if best is not None:
            used.add(best)
        out.append((d, found[best], dist) if best is not None else (d, None, None))
    return out


def run_layout(layout: int, pulses: int, frames: int, work: Path) -> dict:
    rig = preset("thesis", pulses_per_rev=pulses, frames=frames)
    drum = default_drum()
    amb = Ambient.random(layout)
    # Frame k sees the drum turned by 360 k / pulses deg: the laser meets
    # its design angle -360 k / pulses, so the frames cover the angles from
    # 360 - that arc up to 360.
    arc_deg = 360.0 * (frames - 1) / pulses
    injected = draw_defects(layout, 360.0 - arc_deg, 360.0, drum.radius_mm)
    lot = f"L-R{layout}"
    plans = [PartPlan(f"G-{layout}", drum, amb, layout * 10 + 1, True),
             PartPlan(f"C-{layout}", drum, amb, layout * 10 + 2),
             PartPlan(f"D-{layout}", replace(drum, defects=injected), amb, layout * 10 + 3)]
    scans = work / "scans"
    paths = [scans / p.part_id if (scans / p.part_id).exists()
             else simulate_part(scans, p, rig, lot, i) for i, p in enumerate(plans)]
    res = work / f"res-{layout}"
    shutil.rmtree(res, ignore_errors=True)
    det = get_detector("classical")
    make_golden(open_scans(paths[0]), res, det)
    verdicts = {}
    for p in paths[1:]:
        out = run_part(open_scans(p)[0], res, det)
        verdicts[out.part_id] = (out.verdict, out.error)
    found = read_table(res, "defects").to_pylist()
    holes = [h for h in read_table(res, "holes").to_pylist() if h["status"] != "ok"]
    pairs = match(injected, [f for f in found if f["part_id"] == f"D-{layout}"], drum.radius_mm)
    hit_ids = {id(f) for _, f, _ in pairs if f is not None}
    false = [f for f in found if id(f) not in hit_ids]
    return {"layout": layout, "pairs": pairs, "false": false, "holes": holes,
            "verdicts": verdicts}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--layouts", type=int, default=3)
    ap.add_argument("--skip", type=int, default=0, help="start at this layout of the list")
    ap.add_argument("--pulses", type=int, default=2500)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--work", type=Path, default=None)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="randomparts-"))
    print(f"work {work}; thesis preset, {args.pulses} pulses, {args.frames} frames a part")
    total = {"defects": 0, "found": 0, "false": 0, "holes": 0, "verdicts_wrong": 0}
    for layout in LAYOUT_SEEDS[args.skip:args.skip + args.layouts]:
        t0 = time.perf_counter()
        r = run_layout(layout, args.pulses, args.frames, work)
        print(f"layout {layout} ({time.perf_counter() - t0:.0f} s): verdicts {r['verdicts']}")
        for d, f, _ in r["pairs"]:
            got = (f"found as {f['kind']} {f['depth_mm']:+.3f} mm" if f is not None
                   else "MISSED")
            print(f"  {d.kind} {d.depth_mm:+.3f} mm {d.length_mm:.0f}x{d.width_mm:.0f} mm at "
                  f"{d.angle_deg:.1f} deg, z {d.z_mm:.0f} mm: {got}")
        for f in r["false"]:
            print(f"  FALSE {f['part_id']} {f['kind']} {f['depth_mm']:+.3f} mm at "
                  f"{f['angle_deg']:.1f} deg, z {f['z_mm']:.0f} mm")
        for h in r["holes"]:
            print(f"  HOLE {h['part_id']} {h['status']} at {h['angle_deg']:.1f} deg, "
                  f"z {h['z_mm']:.0f} mm")
        wrong = [(p, v) for p, v in r["verdicts"].items()
                 if v[0] != ("pass" if p.startswith("C-") else "fail")]
        total["defects"] += len(r["pairs"])
        total["found"] += sum(f is not None for _, f, _ in r["pairs"])
        total["false"] += len(r["false"])
        total["holes"] += len(r["holes"])
        total["verdicts_wrong"] += len(wrong)
    print(f"{args.layouts} layouts: {total['found']}/{total['defects']} defects found (goal all), "
          f"{total['false']} false defects (goal 0), {total['holes']} holes missing or extra "
          f"(goal 0), {total['verdicts_wrong']} wrong verdicts (goal 0)")


if __name__ == "__main__":
    main()
