"""A full 2500-frame thesis-preset part: part-stage time and peak memory.

    .venv/bin/python benchmarks/fullpart.py [--pulses 2500] [--work DIR]

Simulates one drum at the thesis preset (2 x 3008x480 px frames, a full
revolution), makes it the golden, then in fresh processes (so each peak
resident set size is its own, read from ``getrusage`` of the child):

1. ``stereolaser run`` of the same scan into results that already hold its
   profiles: only the part stages run (merge, unwrap, registration,
   deviation, defects, holes, form, verdict, tables, map);
2. ``stereolaser run`` into fresh results (the golden copied in): the whole
   frame flow and the part stages, as one threaded worker would.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flows.part import make_golden  # noqa: E402
from flows.simulate import simulate_part  # noqa: E402
from stages.frame.detect.registry import get_detector  # noqa: E402
from stages.render.lot import PartPlan  # noqa: E402
from stages.render.presets import default_ambient, default_drum, preset  # noqa: E402
from storage.scans.open import open_scans  # noqa: E402


#: Runs the CLI and reports its own peak resident set size when it exits.
_CLI = ("import atexit, resource, sys\n"
        "atexit.register(lambda: print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF)"
        ".ru_maxrss, file=sys.stderr))\n"
        "sys.argv = ['stereolaser', *sys.argv[1:]]\nfrom flows.cli import main\nmain()")


def child(args: list[str]) -> tuple[float, float, str]:
    """Wall seconds, the child's peak RSS (GiB), and its summary line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CLI, *args], env=env, capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    peak = [int(line.split()[1]) for line in done.stderr.splitlines() if line.startswith("PEAK_KB")]
    summary = [line for line in done.stdout.splitlines() if "parts:" in line]
    return wall, (peak[-1] / 2 ** 20 if peak else float("nan")), (summary or ["?"])[-1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pulses", type=int, default=2500)
    ap.add_argument("--work", type=Path, default=None)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="fullpart-"))
    rig = preset("thesis", pulses_per_rev=args.pulses, frames=args.pulses)
    scan = work / "scans" / "G-FULL"
    t0 = time.perf_counter()
    if not scan.exists():
        simulate_part(work / "scans", PartPlan("G-FULL", default_drum(), default_ambient(), 5,
                                               True), rig, "L-FULL")
    print(f"thesis preset, {args.pulses} frames; simulated in {time.perf_counter() - t0:.0f} s")
    res = work / "res"
    if not (res / "golden").exists():
        t0 = time.perf_counter()
        make_golden(open_scans(scan), res, get_detector("classical"))
        print(f"golden (frames + golden build) in {time.perf_counter() - t0:.0f} s")
    run = ["run", str(scan), "--no-progress", "--results"]
    # --force: the part's rows of an earlier run in --work are current, and
    # the part would be skipped; its profiles still are, so no frame is read.
    wall, peak, tail = child(run + [str(res), "--force"])
    print(f"part stages only (profiles current): {wall:.1f} s wall incl. ~1 s start-up, "
          f"peak RSS {peak:.2f} GiB; {tail}")
    fresh = work / "res-fresh"
    shutil.rmtree(fresh, ignore_errors=True)
    shutil.copytree(res / "golden", fresh / "golden")
    wall, peak, tail = child(run + [str(fresh)])
    print(f"whole part (frames + part stages, threads): {wall:.1f} s, "
          f"{args.pulses / wall:.1f} frames/s overall, peak RSS {peak:.2f} GiB; {tail}")


if __name__ == "__main__":
    main()
