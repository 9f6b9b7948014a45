"""Fault injection: each fault ends in a clear error for its part (exit 1,
an ``error`` row naming the file), intact results for the others, and
nothing that looks complete but is not.

The matrix (fault -> expected):

- corrupt PNG, truncated PNG, missing camera folder, non-finite
  calibration, a Zarr chunk of an archive overwritten with garbage
  -> that part is an error row naming the file; the other part is judged
- the disk fills up mid-run (a 1 MiB-free tmpfs) -> exit 1 with the
  reason; tables readable and unchanged; after space is freed a rerun
  gives the tables of an undisturbed run
- two runs writing the same results at once -> both finish; tables equal
  to one run's
- a worker process killed mid-run on a LocalCluster -> its tasks rerun;
  profiles identical to the synchronous scheduler's
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from flows.cli import app
from flows.frames import process_part
from flows.simulate import simulate_lot
from stages.frame.detect.registry import get_detector
from storage.profiles import open_profiles
from storage.scans.open import open_scans
from storage.tables import read_table

from result_files import result_files

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]
PULSES = 120


def _run(scans: Path, results: Path, *extra: str):
    return runner.invoke(app, ["run", str(scans), "--results", str(results),
                               "--scheduler", "synchronous", "--no-progress", *extra])


@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    base = tmp_path_factory.mktemp("faults")
    simulate_lot(base / "scans", parts=1, pulses_per_rev=PULSES, seed=9, highlights=False)
    golden = base / "golden-results"
    res = runner.invoke(app, ["golden", str(base / "scans" / "G-000009"), "--results",
                              str(golden), "--scheduler", "synchronous"])
    assert res.exit_code == 0, res.output
    clean = base / "clean"
    shutil.copytree(golden, clean)
    assert _run(base / "scans", clean).exit_code == 0
    return base, golden, result_files(clean)


def _break_png(scan: Path) -> str:
    path = scan / "left" / "000005.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    return "000005.png"


def _truncate_png(scan: Path) -> str:
    path = scan / "right" / "000007.png"
    path.write_bytes(path.read_bytes()[:-40])
    return "000007.png"


def _drop_camera(scan: Path) -> str:
    shutil.rmtree(scan / "right")
    return "right"


def _nan_calibration(scan: Path) -> str:
    doc = json.loads((scan / "scan.json").read_text())
    doc["calibration"]["left"]["K"][0][0] = float("nan")
    (scan / "scan.json").write_text(json.dumps(doc))
    return "left.K: holds a non-finite number"


@pytest.mark.parametrize("fault", [_break_png, _truncate_png, _drop_camera, _nan_calibration],
                         ids=["corrupt-png", "truncated-png", "missing-camera", "nan-calibration"])
def test_bad_scan_is_an_error_row_and_the_other_part_is_judged(lot, tmp_path, fault):
    base, golden, _ = lot
    scans = tmp_path / "scans"
    shutil.copytree(base / "scans", scans)
    named = fault(scans / "D-009000")
    results = tmp_path / "results"
    shutil.copytree(golden, results)
    res = _run(scans, results)
    assert res.exit_code == 1, res.output
    rows = {r["part_id"]: r for r in read_table(results, "parts").to_pylist()}
    assert rows["D-009000"]["verdict"] == "error" and named in rows["D-009000"]["error"]
    assert "D-009000" in rows["D-009000"]["error"] or str(scans) in rows["D-009000"]["error"]
    assert rows["G-000009"]["verdict"] in ("pass", "fail")
    assert not list((results / "profiles").rglob("D-009000.zarr"))


def test_archive_chunk_overwritten_with_garbage(lot, tmp_path):
    base, golden, _ = lot
    archive = tmp_path / "a.zarr"
    res = runner.invoke(app, ["ingest", str(base / "scans"), "--archive", str(archive)])
    assert res.exit_code == 0, res.output
    reader = next(r for r in open_scans(archive) if r.manifest.part_id == "D-009000")
    chunk = Path(reader.frame_path("left", 11))
    chunk.write_bytes(os.urandom(chunk.stat().st_size))
    results = tmp_path / "results"
    shutil.copytree(golden, results)
    res = _run(archive, results)
    assert res.exit_code == 1, res.output
    rows = {r["part_id"]: r for r in read_table(results, "parts").to_pylist()}
    err = rows["D-009000"]["error"]
    assert rows["D-009000"]["verdict"] == "error" and str(chunk) in err and "11" in err
    assert rows["G-000009"]["verdict"] in ("pass", "fail")


def _can_mount() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount") is not None


@pytest.mark.skipif(not _can_mount(), reason="needs root to mount a small tmpfs")
def test_disk_fills_up_mid_run(lot, tmp_path):
    base, golden, clean = lot
    mnt = tmp_path / "small"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48m", "tmpfs", str(mnt)],
                          capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount tmpfs: {done.stderr.decode()[:200]}")
    try:
        results = mnt / "results"
        shutil.copytree(golden, results)
        # Leave 128 KiB: enough to start, not enough for a profile store
        # (written in blocks of frames, a 120-frame part's store is a few
        # hundred KiB in a dozen files, where one file a frame took several MiB).
        stat = os.statvfs(mnt)
        free = stat.f_bavail * stat.f_frsize
        with open(mnt / "filler", "wb") as fh:
            fh.truncate(0)
            fh.write(b"\0" * max(free - (128 << 10), 0))
        res = _run(base / "scans", results)
        assert res.exit_code == 1, res.output
        assert "No space left on device" in res.output
        # The small golden part fitted and is whole; the other part is an
        # error row or no row at all, never a half-written result.
        rows = {r["part_id"]: r for r in read_table(results, "parts").to_pylist()}
        assert rows.get("D-009000", {"verdict": "error"})["verdict"] == "error"
        for name, blob in result_files(results).items():
            if "G-000009" in name:
                assert clean[name] == blob
        for store in (results / "profiles").rglob("*.zarr"):
            if not store.name.startswith("."):
                open_profiles(store)
        assert not list((results / "profiles").rglob("D-009000.zarr"))
        (mnt / "filler").unlink()
        res = _run(base / "scans", results)
        assert res.exit_code == 0, res.output
        assert result_files(results) == clean
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_two_runs_writing_the_same_results_at_once(lot, tmp_path):
    base, golden, clean = lot
    results = tmp_path / "results"
    shutil.copytree(golden, results)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "flows.cli", "run", str(base / "scans"), "--results",
           str(results), "--scheduler", "synchronous", "--no-progress"]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for _ in range(2)]
    outs = [p.communicate(timeout=600)[0].decode() for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert result_files(results) == clean


def test_worker_killed_mid_run_is_survived(lot, tmp_path):
    distributed = pytest.importorskip("distributed")
    base, _, _ = lot
    reader = next(r for r in open_scans(base / "scans") if r.manifest.part_id == "D-009000")
    spec = get_detector("classical")
    ref = zarr.open_group(str(process_part(reader, tmp_path / "a", spec, "synchronous")),
                          mode="r")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        killed = []

        def kill_one() -> None:
            with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
                deadline = time.time() + 120
                while time.time() < deadline:  # wait until frames are being processed
                    if any(client.processing().values()):
                        break
                    time.sleep(0.05)
                time.sleep(0.5)
                nanny = next(iter(cluster.workers.values()))
                pid = nanny.process.process.pid
                os.kill(pid, 9)
                killed.append(pid)

        t = threading.Thread(target=kill_one)
        t.start()
        store = process_part(reader, tmp_path / "b", spec, cluster.scheduler_address)
        t.join()
        assert killed, "no worker was killed"
        got = zarr.open_group(str(store), mode="r")
        for name in ("xyz", "flags", "u_rect", "vibration_mm"):
            np.testing.assert_array_equal(ref[name][:], got[name][:])


def test_workers_option_runs_on_a_local_cluster_with_identicalresult_files(lot, tmp_path):
    base, golden, clean = lot
    results = tmp_path / "results"
    shutil.copytree(golden, results)
    res = runner.invoke(app, ["run", str(base / "scans"), "--results", str(results),
                              "--workers", "2", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert result_files(results) == clean
    res = runner.invoke(app, ["run", str(base / "scans"), "--results", str(results),
                              "--workers", "2", "--scheduler", "processes"])
    assert res.exit_code == 2
