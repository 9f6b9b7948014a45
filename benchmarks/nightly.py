"""The nightly job on a simulated archive: first reprocess, rerun, and kills.

    .venv/bin/python benchmarks/nightly.py [--parts 20] [--pulses 400] [--kills 20]
                                           [--work DIR]

Simulates one lot of ``--parts`` drums (demo preset; ``--pulses`` per
revolution) plus a golden, ingests them into an archive, registers the
golden and times ``reprocess`` over the archive. Then times a second
``reprocess`` (nothing is new: the goal is near-zero work) and counts the
bytes it wrote (``/proc/self/io`` write_bytes and the files whose bytes or
mtime changed). With ``--kills N``, kills a ``stereolaser run`` of the first
two parts at N random moments (SIGKILL) and checks, after a resumed run,
that the tables are byte-identical to the uninterrupted run's.
"""
from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flows.ingest import run_ingest  # noqa: E402
from flows.part import make_golden  # noqa: E402
from flows.reprocess import reprocess  # noqa: E402
from flows.simulate import simulate_lot  # noqa: E402
from stages.frame.detect.registry import get_detector  # noqa: E402
from storage.scans.open import open_scans  # noqa: E402


def io_written() -> int:
    try:
        for line in Path("/proc/self/io").read_text().splitlines():
            if line.startswith("write_bytes:"):
                return int(line.split()[1])
    except OSError:
        pass
    return -1


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in root.rglob("*") if p.is_file()}


def tables(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes()
            for sub in ("tables", "maps") for p in sorted((root / sub).rglob("*"))
            if p.is_file() and not p.name.startswith(".")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", type=int, default=20)
    ap.add_argument("--pulses", type=int, default=400)
    ap.add_argument("--kills", type=int, default=0)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--kill-window", default="0.02,1.0",
                    help="kill between these fractions of the uninterrupted run's time")
    ap.add_argument("--only-kills", action="store_true",
                    help="reuse the work folder's archive and results; only the kill check")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="nightly-"))
    scans, archive, results = work / "scans", work / "archive.zarr", work / "results"
    if args.only_kills:
        kill_check(work, archive, results, args.kills, args.seed,
                   tuple(float(v) for v in args.kill_window.split(",")))
        return
    t0 = time.perf_counter()
    if not scans.exists():
        simulate_lot(scans, parts=args.parts, lot_id="L-NIGHT", seed=args.seed,
                     pulses_per_rev=args.pulses)
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_ingest([str(p) for p in sorted(scans.iterdir())], str(archive))
    t_ingest = time.perf_counter() - t0
    spec = get_detector("classical")
    shutil.rmtree(results, ignore_errors=True)
    readers = open_scans(archive)
    t0 = time.perf_counter()
    make_golden([r for r in readers if r.manifest.part_id.startswith("G-")], results, spec)
    t_golden = time.perf_counter() - t0
    quiet = lambda s: None  # noqa: E731
    t0 = time.perf_counter()
    first = reprocess(archive, results, spec, say=quiet)
    t_first = time.perf_counter() - t0
    before, w0 = snapshot(results), io_written()
    t0 = time.perf_counter()
    second = reprocess(archive, results, spec, say=quiet)
    t_second = time.perf_counter() - t0
    w1, after = io_written(), snapshot(results)
    changed = [k for k in set(before) | set(after) if before.get(k) != after.get(k)]
    changed_bytes = sum(after.get(k, (0, 0))[1] for k in changed)
    n = len(first.results)
    print(f"work folder: {work}")
    print(f"archive: {args.parts} parts + golden, {args.pulses} pulses, demo preset "
          f"(simulate {t_sim:.0f} s, ingest {t_ingest:.1f} s, golden {t_golden:.1f} s)")
    print(f"first reprocess: {n} parts in {t_first:.1f} s ({t_first / max(n, 1):.2f} s/part), "
          f"{len(first.failures)} errors, verdicts "
          f"{sum(r.verdict == 'pass' for r in first.results)} pass / "
          f"{sum(r.verdict == 'fail' for r in first.results)} fail")
    print(f"rerun: {len(second.results)} parts processed, {len(second.plan.current)} current, "
          f"{t_second:.2f} s, {w1 - w0} bytes written (kernel count), {len(changed)} files "
          f"changed ({changed_bytes} bytes)")
    if args.kills:
        kill_check(work, archive, results, args.kills, args.seed)


def kill_check(work: Path, archive: Path, results: Path, kills: int, seed: int,
               window: tuple[float, float] = (0.02, 1.0)) -> None:
    """SIGKILL ``stereolaser run`` of two parts at random times; resume; compare."""
    rng = random.Random(seed)
    lot = next(p for p in sorted(archive.iterdir()) if p.is_dir() and not p.name.startswith("."))
    parts = [str(p) for p in sorted(lot.iterdir()) if p.is_dir()][:2]
    base = work / "kill-base"
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir()
    shutil.copytree(results / "golden", base / "golden")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "flows.cli", "run", *parts, "--scheduler", "threads",
           "--no-progress", "--results"]
    ref = work / "kill-ref"
    shutil.rmtree(ref, ignore_errors=True)
    shutil.copytree(base, ref)
    t0 = time.perf_counter()
    done = subprocess.run(cmd + [str(ref)], env=env, capture_output=True, text=True)
    full = time.perf_counter() - t0
    reference = tables(ref)
    if done.returncode not in (0, 1) or not any(k.startswith("tables/parts") for k in reference):
        raise SystemExit(f"the uninterrupted run failed ({done.returncode}): {done.stderr[-500:]}")
    print(f"uninterrupted run of {len(parts)} parts: {full:.1f} s, {len(reference)} result files")
    same = 0
    for i in range(kills):
        target = work / f"kill-{i}"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(base, target)
        delay = rng.uniform(full * window[0], full * window[1])
        proc = subprocess.Popen(cmd + [str(target)], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(delay)
        killed = proc.poll() is None
        if killed:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        subprocess.run(cmd + [str(target)], env=env, capture_output=True, check=False)
        got = tables(target)
        ok = got == reference
        same += ok
        print(f"kill {i + 1:2d} at {delay:5.1f} s of {full:.1f} s"
              f"{'' if killed else ' (run had finished)'}: tables "
              f"{'identical' if ok else 'DIFFERENT'}")
        if ok:
            shutil.rmtree(target, ignore_errors=True)
        else:  # keep it to look at, and say which files differ
            for name in sorted(set(got) | set(reference)):
                if got.get(name) != reference.get(name):
                    print(f"    differs: {name} ({len(got.get(name, b''))} vs "
                          f"{len(reference.get(name, b''))} bytes) in {target}")
    print(f"random kills: {same} of {kills} resumed to byte-identical tables")


if __name__ == "__main__":
    main()
