"""Probability of detection over dent depth, and the form of an oval drum.

    .venv/bin/python benchmarks/pod.py [--pulses 1000] [--work DIR]
                                       [--golden-scan DIR] [--ovality 0.1]

Thesis preset (``--pulses`` per revolution, a full turn). Simulates a drum
with dents of depth 0.01 to 0.06 mm (``PER_DEPTH`` of each, 20 x 12 mm, at
spread angles and heights) and an oval drum (``--ovality`` mm peak to
valley, no defects), registers a golden (simulated, or ``--golden-scan``
made with the same preset and pulses), runs both and prints the share of
dents found at each depth (a found defect within 5 mm of the dent), their
depth errors, false defects, and the oval drum's diameter and roundness
against the truth (diameter 495 mm; minimum-zone roundness = ovality).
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

from benchmarks.randomparts import match  # noqa: E402
from flows.part import make_golden, run_part  # noqa: E402
from flows.simulate import simulate_part  # noqa: E402
from stages.frame.detect.registry import get_detector  # noqa: E402
from stages.render.drum import Defect  # noqa: E402
from stages.render.lot import PartPlan  # noqa: E402
from stages.render.presets import default_ambient, default_drum, preset  # noqa: E402
from storage.scans.folder import read_truth  # noqa: E402
from storage.scans.open import open_scans  # noqa: E402
from storage.tables import read_table  # noqa: E402

DEPTHS = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06)
PER_DEPTH = 3
HEIGHTS = (60.0, 110.0, 160.0)


def dents() -> tuple[Defect, ...]:
    out = []
    n = len(DEPTHS) * PER_DEPTH
    for i in range(n):
        depth = DEPTHS[i % len(DEPTHS)]
        out.append(Defect("dent", 360.0 * i / n + 5.0, HEIGHTS[(i // len(DEPTHS)) % 3],
                          -depth, 20.0, 12.0))
    return tuple(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pulses", type=int, default=1000)
    ap.add_argument("--ovality", type=float, default=0.1)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--golden-scan", type=Path, default=None)
    ap.add_argument("--report-only", action="store_true",
                    help="only print the figures of the results already in --work")
    args = ap.parse_args()
    if args.report_only:
        if args.work is None:
            ap.error("--report-only needs --work")
        report(args.work, args.ovality)
        return
    rig = preset("thesis", pulses_per_rev=args.pulses, frames=args.pulses)
    drum, amb = default_drum(), default_ambient()
    injected = dents()
    plans = [PartPlan("D-POD", replace(drum, defects=injected), amb, 12),
             PartPlan("D-OVAL", replace(drum, ovality_mm=args.ovality, oval_phase_rad=0.4),
                      amb, 13)]
    work = args.work or Path(tempfile.mkdtemp(prefix="pod-"))
    t0 = time.perf_counter()
    golden_scan = args.golden_scan
    if golden_scan is None:
        golden_scan = work / "scans" / "G-POD"
        if not golden_scan.exists():
            simulate_part(work / "scans", PartPlan("G-POD", drum, amb, 1, True), rig, "L-POD")
    scans = [work / "scans" / p.part_id if (work / "scans" / p.part_id).exists()
             else simulate_part(work / "scans", p, rig, "L-POD", i + 1)
             for i, p in enumerate(plans)]
    print(f"thesis preset, {args.pulses} pulses; simulated in {time.perf_counter() - t0:.0f} s")
    det = get_detector("classical")
    res = work / "res"
    shutil.rmtree(res, ignore_errors=True)
    make_golden(open_scans(golden_scan), res, det)
    for scan in scans:
        t0 = time.perf_counter()
        out = run_part(open_scans(scan)[0], res, det)
        print(f"{out.part_id}: {out.verdict} {out.error or ''} ({time.perf_counter() - t0:.0f} s)")
    report(work, args.ovality)


def holes_against_truth(res: Path, scan: Path, part_id: str) -> str:
    """Each matched hole's centre and diameter against the simulator's."""
    truth = read_truth(scan)[0]["holes"]
    r_mm = default_drum().radius_mm
    centre, diam = [], []
    for h in read_table(res, "holes").to_pylist():
        if h["part_id"] != part_id or h["status"] != "ok":
            continue
        def dist(t):
            da = np.radians((h["angle_deg"] - t["angle_deg"] + 180) % 360 - 180) * r_mm
            return float(np.hypot(da, h["z_mm"] - t["z_mm"]))
        best = min(truth, key=dist)
        centre.append(dist(best))
        diam.append(h["diameter_mm"] - best["diameter_mm"])
    c, d = np.array(centre), np.array(diam)
    if not c.size:
        return f"{part_id}: no matched hole"
    return (f"{part_id} holes against truth ({c.size} of {len(truth)}): centre median "
            f"{np.median(c):.3f} mm, worst {c.max():.3f} mm, {np.mean(c <= 0.1) * 100:.0f} % "
            f"within 0.1 mm; diameter mean {d.mean():+.3f} mm, sd {d.std():.3f} mm, worst "
            f"{np.abs(d).max():.3f} mm, {np.mean(np.abs(d) <= 0.05) * 100:.0f} % within 0.05 mm")


def report(work: Path, ovality: float) -> None:
    res = work / "res"
    drum = default_drum()
    injected = dents()
    found = [f for f in read_table(res, "defects").to_pylist() if f["part_id"] == "D-POD"]
    r_mm = drum.radius_mm
    by_depth = {d: [] for d in DEPTHS}
    pairs = match(injected, found, r_mm)
    for d, f, dist in pairs:
        hit = f is not None
        by_depth[-d.depth_mm].append((hit, f["depth_mm"] - d.depth_mm if hit else None, dist))
    print("dent depth   found   mean depth error   mean position error")
    for depth, hits in by_depth.items():
        ok = [h for h in hits if h[0]]
        derr = np.mean([abs(h[1]) for h in ok]) if ok else float("nan")
        perr = np.mean([h[2] for h in ok]) if ok else float("nan")
        print(f"{depth:.2f} mm     {len(ok)}/{len(hits)}     {derr:.4f} mm          "
              f"{perr:.2f} mm")
    hits = sum(f is not None for _, f, _ in pairs)
    print(f"false defects on the dented part: {len(found) - hits}")
    parts = {r["part_id"]: r for r in read_table(res, "parts").to_pylist()}
    oval = parts["D-OVAL"]
    oval_defects = [f for f in read_table(res, "defects").to_pylist() if f["part_id"] == "D-OVAL"]
    print(f"oval drum (ovality {ovality} mm): diameter {oval['diameter_mm']:.4f} mm "
          f"(error {oval['diameter_mm'] - 2 * r_mm:+.4f}), roundness {oval['roundness_mm']:.4f} mm "
          f"(error {oval['roundness_mm'] - ovality:+.4f}); defects {len(oval_defects)}; "
          f"verdict {oval['verdict']}")
    for part in ("D-POD", "D-OVAL"):
        print(holes_against_truth(res, work / "scans" / part, part))


if __name__ == "__main__":
    main()
