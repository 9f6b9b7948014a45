"""The benchmark suite: one table of the pipeline's speed on this machine.

    .venv/bin/python benchmarks/run.py [--frames 120] [--parts 20] [--pulses 400]
                                       [--work DIR] [--skip-nightly]

(``make bench`` runs it with the defaults.) Rows:

- the frame flow from a Zarr archive (thesis preset, 2 x 3008x480 px per
  frame): frames/s on the threaded scheduler, and reading and
  decompressing the same frames alone;
- the same frame flow on a LocalCluster of 1 and of 2 single-threaded worker
  processes, and the scaling from 1 to 2 (the frames of one part);
- the part stages (inspection after the frames) of a demo-preset part, and
  the process's peak memory;
- a nightly ``reprocess`` of a ``--parts`` part simulated archive (demo
  preset, ``--pulses`` per revolution) and the rerun that finds nothing to
  do.

The accuracy benchmarks (frames.py, part.py, pod.py, learned.py) are
separate: they take longer and print more than one figure each.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dask  # noqa: E402

from flows.frames import process_part  # noqa: E402
from flows.ingest import run_ingest  # noqa: E402
from flows.part import make_golden, run_part  # noqa: E402
from flows.reprocess import reprocess  # noqa: E402
from flows.schedulers import local_cluster  # noqa: E402
from flows.simulate import simulate_lot  # noqa: E402
from stages.frame.detect.registry import get_detector  # noqa: E402
from storage.scans.open import open_scans  # noqa: E402


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    return (f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB, Python "
            f"{platform.python_version()}, {platform.system()} {platform.release()}")


def frame_rates(work: Path, frames: int, rows: list) -> None:
    scans = work / "speed-scans"
    if not scans.exists():
        simulate_lot(scans, parts=0, seed=11, preset_name="thesis", frames=frames, golden=True,
                     defects=False)
    archive = work / "speed.zarr"
    run_ingest([str(p) for p in sorted(scans.iterdir())], str(archive))
    reader = open_scans(archive)[0]
    spec = get_detector("classical")
    t0 = time.perf_counter()
    tasks = [dask.delayed(lambda k: (reader.read("left", k), reader.read("right", k)) and 1)(k)
             for k in reader.frames]
    dask.compute(*tasks, scheduler="threads")
    read = frames / (time.perf_counter() - t0)
    rows.append(("read + decompress only (threads)", f"{read:.1f} frames/s"))
    out = work / "speed-res"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    process_part(reader, out, spec, "threads")
    thr = frames / (time.perf_counter() - t0)
    rows.append(("frame flow, threads", f"{thr:.1f} frames/s ({thr / read:.2f} of read rate)"))
    rates = {}
    for n in (1, 2):
        with local_cluster(n) as address:
            shutil.rmtree(out, ignore_errors=True)
            process_part(reader, out, spec, address)  # warm the workers (numba cache load)
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            process_part(reader, out, spec, address)
            rates[n] = frames / (time.perf_counter() - t0)
        rows.append((f"frame flow, LocalCluster {n} worker(s)", f"{rates[n]:.1f} frames/s"))
    rows.append(("scaling 1 -> 2 workers", f"{rates[2] / rates[1]:.2f}x"))


def nightly(work: Path, parts: int, pulses: int, rows: list, skip: bool) -> None:
    if skip:
        parts = 1  # only the one-part row
    scans = work / f"night-scans-{parts}-{pulses}"
    if not scans.exists():
        t0 = time.perf_counter()
        simulate_lot(scans, parts=parts, lot_id="L-BENCH", seed=11, pulses_per_rev=pulses)
        rows.append((f"simulate {parts} + 1 parts (demo, {pulses} pulses)",
                     f"{time.perf_counter() - t0:.0f} s"))
    archive = work / f"night-{parts}-{pulses}.zarr"
    run_ingest([str(p) for p in sorted(scans.iterdir())], str(archive))
    results = work / "night-res"
    shutil.rmtree(results, ignore_errors=True)
    spec = get_detector("classical")
    readers = open_scans(archive)
    golden = [r for r in readers if r.manifest.part_id.startswith("G-")]
    make_golden(golden, results, spec)
    t0 = time.perf_counter()
    one = run_part(next(r for r in readers if not r.manifest.part_id.startswith("G-")),
                   results, spec)
    t_part = time.perf_counter() - t0
    rows.append(("one demo part, frames + part stages", f"{t_part:.1f} s ({one.verdict})"))
    if skip:
        return
    t0 = time.perf_counter()
    first = reprocess(archive, results, spec, say=lambda s: None)
    t_first = time.perf_counter() - t0
    rows.append((f"nightly reprocess, {len(first.results)} new parts", f"{t_first:.0f} s "
                 f"({t_first / max(len(first.results), 1):.1f} s/part, "
                 f"{len(first.failures)} errors)"))
    t0 = time.perf_counter()
    second = reprocess(archive, results, spec, say=lambda s: None)
    rows.append(("nightly rerun, nothing new", f"{time.perf_counter() - t0:.2f} s "
                 f"({len(second.results)} parts processed)"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--parts", type=int, default=20)
    ap.add_argument("--pulses", type=int, default=400)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--skip-nightly", action="store_true")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-"))
    rows: list[tuple[str, str]] = [("machine", machine()), ("work folder", str(work))]
    t0 = time.perf_counter()
    frame_rates(work, args.frames, rows)
    nightly(work, args.parts, args.pulses, rows, args.skip_nightly)
    rows.append(("peak memory of this process",
                 f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20:.2f} GiB"))
    rows.append(("suite wall time", f"{time.perf_counter() - t0:.0f} s"))
    width = max(len(k) for k, _ in rows)
    print(f"\n{'benchmark':{width}s} | result\n{'-' * width}-+-{'-' * 40}")
    for k, v in rows:
        print(f"{k:{width}s} | {v}")


if __name__ == "__main__":
    main()
