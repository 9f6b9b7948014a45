"""Frame-flow accuracy against the simulator's truth, and speed.

    .venv/bin/python benchmarks/frames.py [--frames 40] [--speed-frames 1000]
        [--speed-only] [--speed-scan SCAN_DIR] [--work DIR] [--repeats 2]
        [--part-run ARCHIVE GOLDEN_RESULTS]

Accuracy (thesis preset, with the default ambient highlights): RMS radial
error of profile points, share of points with |error| >= 0.1 mm, coverage
(profile points / truth rows of the visible line); with vibration; and the
thesis's step test.

Speed, in one run on the same thesis frames (``speed``): a fixed floor --
the frames stored as zstd-3 files, one per image, decoded on 2 threads --,
the read-only rate of the archive as the current ``ingest`` stores it, the
frame flow alone on 1 and on 2 threads, and the whole-process ``stereolaser
run`` (a fresh process: start-up, frames, part stages and tables, against a
golden made from the same scan) with its peak memory; repeated, then one
thread's time per frame by step and the codecs' bytes against decode time.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import zarr
from numcodecs import Zstd

from flows.frames import process_part
from flows.ingest import run_ingest
from flows.part import make_golden
from flows.simulate import simulate_part
from stages.frame.detect.registry import get_detector
from stages.evaluate import radial_errors
from stages.render.lot import PartPlan
from stages.render.presets import default_ambient, default_drum, preset
from storage.scans.folder import read_truth
from storage.scans.open import open_scans


def accuracy(tmp: Path, name: str, frames: int, ambient, drum=None, seed=7) -> dict:
    rig = preset("thesis", frames=frames)
    drum = drum or default_drum()
    scan = simulate_part(tmp / f"scans-{name}", PartPlan(name, drum, ambient, seed), rig, "L-B")
    reader = open_scans(scan)[0]
    store = process_part(reader, tmp / f"res-{name}", get_detector("classical"))
    root = zarr.open_group(str(store), mode="r")
    xyz = root["xyz"][:]
    truth, rows = read_truth(scan)
    theta = 2 * np.pi * np.arange(frames) / rig.pulses_per_rev
    # Profiles are vibration-corrected: compare against the part unshaken,
    # that is at its mean position over the scan (a constant shift is where
    # the part sits, which no frame-to-frame correction can or should see).
    shake = np.asarray(truth["vibration_mm"])
    e = radial_errors(xyz, theta, shake.mean(axis=0) * np.ones((frames, 1)), drum)
    ok = np.isfinite(e)
    visible = np.isfinite(rows["points_left"][:][..., 0]).sum()
    return {"rms": float(np.sqrt(np.mean(e[ok] ** 2))), "gross": float(np.mean(np.abs(e[ok]) >= 0.1)),
            "coverage": float(np.isfinite(xyz[..., 0]).sum() / visible), "xyz": xyz, "e": e}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--speed-frames", type=int, default=1000)
    ap.add_argument("--speed-scan", type=Path, default=None,
                    help="a thesis-preset scan folder whose first --speed-frames frames are "
                         "timed (else they are simulated)")
    ap.add_argument("--work", type=Path, default=None,
                    help="keep the scans, archive, floor files and golden here for a rerun")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--scaling-frames", type=int, default=200,
                    help="frames (the scan's first) of the 1- against 2-thread frame flow")
    ap.add_argument("--vibration-frames", type=int, default=240)
    ap.add_argument("--speed-only", action="store_true",
                    help="only the speed figures (and where the time goes)")
    ap.add_argument("--part-run", nargs=2, type=Path, metavar=("ARCHIVE", "GOLDEN_RESULTS"),
                    help="also time a whole-process `stereolaser run` of this one-scan archive (e.g. "
                         "a 2500-frame turn) against the golden under GOLDEN_RESULTS/golden, "
                         "beside the same floor, --repeats times")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.speed_only:
            accuracy_figures(tmp, args)
        work = args.work or tmp
        work.mkdir(parents=True, exist_ok=True)
        speed(work, args.speed_frames, args.speed_scan, args.repeats, args.scaling_frames)
        if args.part_run:
            part_run(work, *args.part_run, args.repeats)


def accuracy_figures(tmp: Path, args) -> None:
    res = accuracy(tmp, "A-HL", args.frames, default_ambient())
    print(f"thesis preset + highlights, {args.frames} frames: RMS {res['rms'] * 1000:.2f} um, "
          f"gross(>=0.1 mm) {res['gross'] * 100:.3f} %, coverage {res['coverage'] * 100:.2f} %")
    # Enough frames for the steady-state window (+-100 frames).
    n_vib = max(args.frames, args.vibration_frames)
    base = accuracy(tmp, "A-NOVIB", n_vib, default_ambient())
    # 0.1 mm 1-sigma toward the cameras moves the line by about +-2 px
    # (2 sigma) in each image; a sideways (y) shake is invisible to the
    # laser and the edge, and is reported on its own.
    for label, vib in (("xz", (0.1, 0.0, 0.1)), ("xyz", (0.1, 0.1, 0.1))):
        r = accuracy(tmp, f"A-VIB-{label}", n_vib, replace(default_ambient(), vibration_mm=vib))
        print(f"vibration {label} 0.1 mm 1-sigma: RMS {r['rms'] * 1000:.2f} um vs "
              f"{base['rms'] * 1000:.2f} um without (ratio {r['rms'] / base['rms']:.2f})")
    # Step test: the same drum 0.038 mm larger in radius (a sheet under a block).
    plain = accuracy(tmp, "S0", 10, default_ambient(), default_drum(), seed=3)
    step = accuracy(tmp, "S1", 10, default_ambient(),
                    default_drum(radius_mm=default_drum().radius_mm + 0.038), seed=4)
    r0 = np.nanmedian(np.hypot(plain["xyz"][..., 0], plain["xyz"][..., 1]))
    r1 = np.nanmedian(np.hypot(step["xyz"][..., 0], step["xyz"][..., 1]))
    print(f"step test: 0.038 mm step measured as {r1 - r0:.4f} mm")



#: Runs the CLI in a fresh process and reports its own peak resident set
#: size when it exits (start-up, imports and all).
_CLI = ("import atexit, resource, sys\n"
        "atexit.register(lambda: print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF)"
        ".ru_maxrss, file=sys.stderr))\n"
        "sys.argv = ['stereolaser', *sys.argv[1:]]\nfrom flows.cli import main\nmain()")
ROOT = Path(__file__).resolve().parents[1]


def _cli(args: list[str]) -> tuple[float, float, str]:
    """Wall seconds of a whole ``stereolaser`` process, its peak RSS (GiB)
    and its summary line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CLI, *args], env=env, capture_output=True,
                          text=True)
    wall = time.perf_counter() - t0
    peak = [int(line.split()[1]) for line in done.stderr.splitlines() if line.startswith("PEAK_KB")]
    summary = [line for line in done.stdout.splitlines() if "parts:" in line]
    if done.returncode not in (0, 1):
        raise RuntimeError(f"stereolaser {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return wall, (peak[-1] / 2 ** 20 if peak else float("nan")), (summary or ["?"])[-1]


def _thesis_scan(work: Path, n: int, source: Path | None) -> Path:
    """An ``n``-frame thesis-preset scan folder: simulated, or the first ``n``
    frames of ``source`` (hard links and a shortened ``scan.json``)."""
    scan = work / "scans" / f"SPEED-{n}"
    if (scan / "scan.json").exists():
        return scan
    if source is None:
        rig = preset("thesis", frames=n)
        return simulate_part(work / "scans", PartPlan(f"SPEED-{n}", default_drum(),
                                                       default_ambient(), 11), rig, "L-B")
    meta = json.loads((source / "scan.json").read_text())
    if meta["frames"] < n:
        raise SystemExit(f"{source} has {meta['frames']} frames, fewer than {n}")
    meta.update(frames=n, part_id=f"SPEED-{n}")
    for cam in ("left", "right"):
        (scan / cam).mkdir(parents=True)
        for k in range(n):
            os.link(source / cam / f"{k:06d}.png", scan / cam / f"{k:06d}.png")
    (scan / "scan.json").write_text(json.dumps(meta))
    return scan


def _floor_files(work: Path, reader) -> list[Path]:
    """The scan's frames as zstd-3 files (the archive's codec until 0.4.0),
    one per image: the fixed floor's input."""
    folder = work / "zstd3-files"
    files = [folder / f"{cam}-{k:06d}.zst" for k in reader.frames for cam in ("left", "right")]
    if not all(f.exists() for f in files):
        folder.mkdir(exist_ok=True)
        codec = Zstd(level=3)
        for k in reader.frames:
            for cam in ("left", "right"):
                (folder / f"{cam}-{k:06d}.zst").write_bytes(codec.encode(reader.read(cam, k)))
    return files


def _rate(frames: int, fn, items, threads: int) -> float:
    """frames/s of ``fn`` over ``items`` on ``threads`` threads."""
    t0 = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(fn, items))
    return frames / (time.perf_counter() - t0)


def _archived(work: Path, scan: Path, n: int):
    archive = work / f"arch-{n}.zarr"
    if not archive.exists():
        t0 = time.perf_counter()
        run_ingest([str(scan)], str(archive))
        print(f"ingested {n} frames in {time.perf_counter() - t0:.1f} s")
    return archive, open_scans(archive)[0]


def _flow_rate(reader, out: Path, threads: int) -> float:
    """frames/s of the frame flow alone (``process_part``) on ``threads``
    threads of the threaded scheduler, into fresh results."""
    import dask
    shutil.rmtree(out, ignore_errors=True)
    with dask.config.set(num_workers=threads):
        t0 = time.perf_counter()
        process_part(reader, out, get_detector("classical"), scheduler="threads")
        return len(reader.frames) / (time.perf_counter() - t0)


def speed(work: Path, n: int, source: Path | None = None, repeats: int = 2,
          scaling_frames: int = 200) -> None:
    """In one run, on the same ``n`` thesis frames: the fixed floor (the
    frames as zstd-3 files decoded on 2 threads), the read-only rate of the
    archive as stored (decode and checksum verify, 2 threads), the frame
    flow alone on 1 and 2 threads, the whole-process ``stereolaser run``
    (start-up, frames, part stages, tables; peak memory), then where one
    thread's time goes per frame and the codecs on these frames."""
    scan = _thesis_scan(work, n, source)
    archive, reader = _archived(work, scan, n)
    m = min(n, scaling_frames)
    small = reader if m == n else _archived(work, _thesis_scan(work, m, scan), m)[1]
    files = _floor_files(work, reader)
    codec = Zstd(level=3)

    def floor_one(path: Path) -> None:
        codec.decode(path.read_bytes())

    def read_one(k: int) -> None:
        reader.read_checked("left", k)
        reader.read_checked("right", k)

    golden = work / f"golden-{n}"
    detector = get_detector("classical")
    # A golden kept in --work from an older detector is no reference for
    # this one's parts (the run would report an error, not a time).
    if not list((golden / "golden").glob(f"*/{detector.key}")):
        shutil.rmtree(golden, ignore_errors=True)
        t0 = time.perf_counter()
        make_golden(open_scans(scan), golden, detector)
        print(f"golden made in {time.perf_counter() - t0:.1f} s")
    _flow_rate(small, work / "warm-up", 2)   # compiled kernels loaded, caches warm: untimed
    for rep in range(repeats):
        floor = _rate(n, floor_one, files, 2)       # two files (images) a frame
        read2 = _rate(n, read_one, reader.frames, 2)
        flow = {t: _flow_rate(small, work / f"flow-{t}", t) for t in (1, 2)}
        flow_all = _flow_rate(reader, work / "flow-all", 2)
        fresh = work / "run-fresh"
        shutil.rmtree(fresh, ignore_errors=True)
        shutil.copytree(golden / "golden", fresh / "golden")
        wall, peak, tail = _cli(["run", str(archive), "--results", str(fresh), "--no-progress"])
        floor_after = _rate(n, floor_one, files, 2)
        print(f"[{rep + 1}/{repeats}] {n} thesis frames (2 x 3008x480 px): "
              f"floor (zstd-3 files, 2 threads) {floor:.0f} frames/s (after: {floor_after:.0f}); "
              f"archive read-only (as stored, with checksum) {read2:.0f}; "
              f"frame flow alone {flow_all:.1f} on 2 threads; on {m} frames {flow[1]:.1f} on "
              f"1 thread, {flow[2]:.1f} on 2 (x{flow[2] / flow[1]:.2f}); "
              f"whole-process run {n / wall:.1f} frames/s "
              f"({wall:.1f} s, peak RSS {peak:.2f} GiB; the frame flow alone would take "
              f"{n / flow_all:.1f} s of it) = "
              f"{n / wall / (0.5 * (floor + floor_after)):.3f} x the floor; {tail}")
    breakdown(reader, min(n, 40))
    codecs(reader, min(n, 40))


def part_run(work: Path, archive: Path, golden_results: Path, repeats: int) -> None:
    """A whole-process ``stereolaser run`` of ``archive`` (a fresh results
    folder holding only the golden of ``golden_results``), beside the
    floor's rate measured just before and after it."""
    files = sorted((work / "zstd3-files").glob("*.zst"))
    codec = Zstd(level=3)
    frames = len(open_scans(archive)[0].frames)

    def floor_one(path: Path) -> None:
        codec.decode(path.read_bytes())

    for rep in range(repeats):
        fresh = work / "part-run"
        shutil.rmtree(fresh, ignore_errors=True)
        shutil.copytree(golden_results / "golden", fresh / "golden")
        before = _rate(len(files) // 2, floor_one, files, 2)
        wall, peak, tail = _cli(["run", str(archive), "--results", str(fresh), "--no-progress"])
        after = _rate(len(files) // 2, floor_one, files, 2)
        floor = 0.5 * (before + after)
        print(f"[{rep + 1}/{repeats}] whole-process run of {archive.name} ({frames} frames): "
              f"{wall:.1f} s, {frames / wall:.1f} frames/s, peak RSS {peak:.2f} GiB; floor "
              f"{before:.0f} / {after:.0f} frames/s = {frames / wall / floor:.3f} x the floor; "
              f"{tail}")


def breakdown(reader, n: int) -> None:
    """One thread, per frame (CPU ms of this thread): read (decode and
    checksum), detect (both cameras), edge row, the compiled kernel, and the
    store write of a block (per frame)."""
    from flows.frames import _block_task, frame_arrays, frame_setup
    from stages.frame.profile import frame_profile
    from stages.frame.vibration import edge_row
    from storage.profiles import ProfileWriter
    setup = frame_setup(reader.manifest, get_detector("classical"))
    det = setup.detector.build()
    frames = reader.frames[:n]
    clock = time.thread_time
    t = clock()
    images = [(reader.read_checked("left", k), reader.read_checked("right", k)) for k in frames]
    t_read = clock() - t
    t = clock()
    dets = [(det(left[0]), det(right[0])) for left, right in images]
    t_det = clock() - t
    t = clock()
    for (left, _), (dl, _) in zip(images, dets):
        edge_row(left[0], dl.centre)
    t_edge = clock() - t
    profs = []
    t = clock()
    for (left, right), (dl, dr) in zip(images, dets):
        known = {id(left[0]): dl, id(right[0]): dr}
        profs.append(frame_profile(left[0], right[0], setup.rect, setup.world,
                                   lambda image: known[id(image)], setup.params, setup.geometry))
    t_prof = clock() - t - t_edge
    with tempfile.TemporaryDirectory() as out:
        writer = ProfileWriter(out, "bench", "L", "P", len(frames), setup.rect.rows,
                               block=len(frames)).open({})
        arrays = [frame_arrays(p, l[1], r[1]) for p, (l, r) in zip(profs, images)]
        t = clock()
        _block_task(writer, 0, arrays)
        writer.write_block(0, {"xyz": np.stack([a["xyz"] for a in arrays])})
        t_write = clock() - t
    ms = 1e3 / len(frames)
    print(f"one thread, per frame ({len(frames)} frames, CPU ms): read {t_read * ms:.2f} "
          f"(decode + one checksum, {reader.checksum}), detect both cameras {t_det * ms:.2f} "
          f"(the detector, not this issue's), edge row {t_edge * ms:.2f}, compiled kernel "
          f"{t_prof * ms:.2f}, block write {t_write * ms:.2f}; total "
          f"{(t_read + t_det + t_edge + t_prof + t_write) * ms:.2f}, of which not the detector "
          f"{(t_read + t_edge + t_prof + t_write) * ms:.2f}")


def codecs(reader, n: int) -> None:
    """Bytes per frame against one thread's decode time (CPU ms a frame),
    on ``n`` of the scan's frames."""
    from numcodecs import LZ4, Blosc
    Blosc.use_threads = False
    images = [reader.read(cam, k) for k in reader.frames[:n] for cam in ("left", "right")]
    raw = sum(i.nbytes for i in images) / n
    table = {"raw": None, "zstd-1": Zstd(1), "zstd-3": Zstd(3), "lz4": LZ4(1),
             "blosc-lz4": Blosc("lz4", 5, Blosc.NOSHUFFLE),
             "blosc-lz4-bitshuffle": Blosc("lz4", 5, Blosc.BITSHUFFLE),
             "blosc-zstd1-bitshuffle": Blosc("zstd", 1, Blosc.BITSHUFFLE)}
    print(f"codecs on {n} thesis frames (raw {raw / 1e6:.2f} MB a frame; decode CPU ms a "
          "frame, best of 3):")
    for name, c in table.items():
        enc = [c.encode(i) if c else i.tobytes() for i in images]
        best = float("inf")
        for _ in range(3):
            t = time.thread_time()
            for e in enc:
                c.decode(e) if c else np.frombuffer(e, np.uint8).copy()
            best = min(best, time.thread_time() - t)
        size = sum(len(e) for e in enc) / n
        print(f"  {name:24s} {size / 1e6:5.2f} MB ({size / raw * 100:5.1f} %)  "
              f"decode {best / n * 1e3:5.2f} ms")


if __name__ == "__main__":
    main()
