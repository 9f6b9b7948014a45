"""Ingest throughput and archive size per frame for the thesis preset.

    .venv/bin/python benchmarks/ingest.py [--frames 64]

Simulates one thesis-preset part (4112x3008 sensor, 480 px windows), then
times `ingest` into a fresh Zarr archive and prints frames/s and bytes/frame.
"""
from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from flows.ingest import run_ingest
from flows.simulate import simulate_lot
from flows.validate import validate


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=64)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        scan = simulate_lot(tmp / "scans", parts=0, golden=True, preset_name="thesis",
                            frames=args.frames)[0]
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        summary = run_ingest([str(scan)], str(tmp / "archive.zarr"))
        t_ing = time.perf_counter() - t0
        assert summary.written == 1, summary.messages
        t0 = time.perf_counter()
        reports = validate([str(tmp / "archive.zarr")])
        t_val = time.perf_counter() - t0
        assert all(r.ok for r in reports)
        pngs = _size(scan / "left") + _size(scan / "right")
        arch = _size(tmp / "archive.zarr")
        n = args.frames
        print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
        print(f"thesis preset, {n} stereo frames of 2 x 3008x480 px (8 bit)")
        print(f"simulate:  {n / t_sim:8.1f} frames/s")
        print(f"ingest:    {n / t_ing:8.1f} frames/s  ({t_ing:.2f} s)")
        print(f"validate archive: {n / t_val:8.1f} frames/s")
        print(f"PNG folder: {pngs / n / 1e6:.3f} MB/frame; archive: {arch / n / 1e6:.3f} MB/frame "
              f"(raw {2 * 3008 * 480 / 1e6:.3f} MB)")


if __name__ == "__main__":
    main()
