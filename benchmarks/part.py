"""Part-flow accuracy on simulated drums with known defects, and its speed.

    .venv/bin/python benchmarks/part.py [--preset thesis] [--pulses 2500]

Simulates a golden drum, a drum with dents, bumps and a scratch of given
sizes, and a clean drum placed 0.3 mm higher and tilted 0.02 deg; registers
the golden, runs the two parts and prints, per injected defect, whether it
was found, its measured depth and position error, false defects, the form
figures, and the time of the part stages (after the frames) with the
process's peak memory.
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from flows.part import make_golden, run_part
from flows.simulate import simulate_part
from stages.frame.detect.registry import get_detector
from stages.render.drum import Defect, Placement
from stages.render.lot import PartPlan
from stages.render.presets import default_ambient, default_drum, preset
from storage.scans.open import open_scans
from storage.tables import read_table

DEFECTS = (
    Defect("dent", 30.0, 60.0, -0.03, 20.0, 12.0),
    Defect("dent", 100.0, 150.0, -0.05, 20.0, 12.0),
    Defect("bump", 170.0, 90.0, 0.07, 20.0, 12.0),
    Defect("bump", 240.0, 180.0, 0.10, 20.0, 12.0),
    Defect("scratch", 300.0, 120.0, -0.03, 30.0, 0.3),
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="thesis")
    ap.add_argument("--pulses", type=int, default=None)
    ap.add_argument("--work", type=Path, default=None,
                    help="keep scans and results here (scans are reused when present)")
    args = ap.parse_args()
    over = {"pulses_per_rev": args.pulses, "frames": args.pulses} if args.pulses else {}
    rig = preset(args.preset, **over)
    drum = default_drum()
    amb = default_ambient()
    plans = [PartPlan("G-BENCH", drum, amb, 1, True),
             PartPlan("D-DEFECTS", replace(drum, defects=DEFECTS), amb, 2),
             PartPlan("D-CLEAN-UP", replace(drum, placement=Placement(
                 (0.0, 0.0, 0.3), np.radians(0.02), np.radians(-0.01))), amb, 3)]
    det = get_detector("classical")
    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.work or Path(scratch)
        t0 = time.perf_counter()
        scans = [tmp / "scans" / p.part_id if (tmp / "scans" / p.part_id).exists()
                 else simulate_part(tmp / "scans", p, rig, "L-BENCH", i)
                 for i, p in enumerate(plans)]
        print(f"{args.preset} preset, {rig.frames} frames: simulated 3 parts in "
              f"{time.perf_counter() - t0:.0f} s")
        readers = [open_scans(s)[0] for s in scans]
        import shutil
        shutil.rmtree(tmp / "res", ignore_errors=True)
        make_golden(readers[:1], tmp / "res", det)
        for reader in readers[1:]:
            t0 = time.perf_counter()
            res = run_part(reader, tmp / "res", det)
            print(f"{res.part_id}: {res.verdict} {res.error or ''} ({time.perf_counter() - t0:.0f} s "
                  "frames + part stages)")
        parts = {r["part_id"]: r for r in read_table(tmp / "res", "parts").to_pylist()}
        found = read_table(tmp / "res", "defects").to_pylist()
        r_mm = drum.radius_mm
        print("injected defect               found  depth    err(depth) err(pos)")
        used = set()
        for d in DEFECTS:
            best, dist = None, 1e9
            for i, f in enumerate(found):
                if f["part_id"] != "D-DEFECTS" or i in used:
                    continue
                da = (f["angle_deg"] - d.angle_deg + 180) % 360 - 180
                dd = np.hypot(np.radians(da) * r_mm, f["z_mm"] - d.z_mm)
                if dd < dist:
                    best, dist = i, dd
            ok = best is not None and dist < 5.0
            if ok:
                used.add(best)
                f = found[best]
                print(f"{d.kind:7s} {d.depth_mm:+.3f} mm {d.length_mm:4.0f}x{d.width_mm:<4} "
                      f"yes    {f['depth_mm']:+.4f} {f['depth_mm'] - d.depth_mm:+.4f}    "
                      f"{dist:.2f} mm ({f['kind']})")
            else:
                print(f"{d.kind:7s} {d.depth_mm:+.3f} mm {d.length_mm:4.0f}x{d.width_mm:<4} NO")
        false = [f for i, f in enumerate(found) if f["part_id"] == "D-DEFECTS" and i not in used]
        clean = [f for f in found if f["part_id"] == "D-CLEAN-UP"]
        print(f"false defects on the defective part: {len(false)}; on the clean raised part: "
              f"{len(clean)}")
        for pid, row in parts.items():
            print(f"{pid}: diameter {row['diameter_mm']:.4f} mm, roundness {row['roundness_mm']:.4f}"
                  f" mm, height {row['height_mm']:.2f} mm, reg rmse {row['registration_rmse_mm']},"
                  f" noise {row['noise_mm']}, verdict {row['verdict']}")
        print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")


if __name__ == "__main__":
    main()
