"""Frame-flow accuracy against the simulator's truth, and speed.

    .venv/bin/python benchmarks/frames.py [--frames 40] [--speed-frames 200]

Accuracy (thesis preset, with the default ambient highlights): RMS radial
error of profile points, share of points with |error| >= 0.1 mm, coverage
(profile points / truth rows of the visible line); with vibration; and the
thesis's step test. Speed: frames/s of the whole frame flow from a Zarr
archive, and of only reading and decompressing the same frames.
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zarr

from flows.frames import process_part
from flows.ingest import run_ingest
from flows.simulate import simulate_part
from stages.frame.detect.registry import get_detector
from stages.evaluate import radial_errors
from stages.render.lot import PartPlan
from stages.render.presets import default_ambient, default_drum, preset
from storage.scan_writer import read_truth
from storage.scans import open_scans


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
    ap.add_argument("--speed-frames", type=int, default=200)
    ap.add_argument("--vibration-frames", type=int, default=240)
    ap.add_argument("--speed-only", action="store_true",
                    help="only the speed figures (and where the time goes)")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.speed_only:
            accuracy_figures(tmp, args)
        speed(tmp, args.speed_frames)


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



def speed(tmp: Path, n: int) -> None:
    """Frames/s of the whole frame flow and of reading alone, then where one
    thread's time goes per frame."""
    # Speed from an archive.
    rig = preset("thesis", frames=n)
    scan = simulate_part(tmp / "scans-speed", PartPlan("SPEED", default_drum(),
                                                       default_ambient(), 11), rig, "L-B")
    run_ingest([str(scan)], str(tmp / "arch.zarr"))
    reader = open_scans(tmp / "arch.zarr")[0]
    t0 = time.perf_counter()
    import dask
    tasks = [dask.delayed(lambda k: (reader.read("left", k), reader.read("right", k)) and 1)(k)
             for k in reader.frames]
    dask.compute(*tasks, scheduler="threads")
    t_read = time.perf_counter() - t0
    t0 = time.perf_counter()
    process_part(reader, tmp / "res-speed", get_detector("classical"))
    t_run = time.perf_counter() - t0
    print(f"speed ({n} frames, 2 x 3008x480, threads): read+decompress {n / t_read:.1f} "
          f"frames/s, whole frame flow {n / t_run:.1f} frames/s "
          f"({t_run / t_read:.2f}x the read-only time)")
    breakdown(reader, min(n, 40))


def breakdown(reader, n: int) -> None:
    """One thread, per frame: read, detect (both cameras), the rest of the
    profile, and the store write (ms)."""
    from flows.frames import frame_arrays, frame_setup
    from stages.frame.profile import frame_profile
    from storage.profiles import ProfileWriter
    setup = frame_setup(reader.manifest, get_detector("classical"))
    det = setup.detector.build()
    frames = reader.frames[:n]
    t = time.perf_counter()
    images = [(reader.read("left", k), reader.read("right", k)) for k in frames]
    t_read = time.perf_counter() - t
    t = time.perf_counter()
    for left, right in images:
        det(left)
        det(right)
    t_det = time.perf_counter() - t
    t = time.perf_counter()
    profs = [frame_profile(left, right, setup.rect, setup.world, det, setup.params)
             for left, right in images]
    t_prof = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as out:
        writer = ProfileWriter(out, "bench", "L", "P", reader.manifest.frames,
                               setup.rect.rows).open({})
        t = time.perf_counter()
        for k, (prof, (left, right)) in zip(frames, zip(profs, images)):
            writer.write_frame(k, frame_arrays(prof, left, right))
        t_write = time.perf_counter() - t
    ms = 1e3 / len(frames)
    print(f"one thread, per frame ({len(frames)} frames): read {t_read * ms:.1f} ms, "
          f"detect both cameras {t_det * ms:.1f} ms, rest of the profile "
          f"{(t_prof - t_det) * ms:.1f} ms, write {t_write * ms:.1f} ms; "
          f"total {(t_read + t_prof + t_write) * ms:.1f} ms")


if __name__ == "__main__":
    main()
