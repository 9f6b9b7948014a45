"""A run killed (SIGKILL) at any rename leaves nothing that looks complete,
and the next run finishes what is missing with tables byte-identical to an
uninterrupted run."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from flows.cli import app
from flows.simulate import simulate_lot
from stages.lot.lotstats import parts_digest
from storage.profiles import open_profiles
from storage.tables import read_committed, read_partition, upsert_part_rows

from result_files import result_files

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]
KILLER = Path(__file__).with_name("killer.py")
PULSES = 120
#: Kill points spread over the run's renames, plus the last renames
#: (profile store commit, maps, tables, lots) before and after each.
SPREAD, TAIL = 6, 6


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _run_args(scans: Path, results: Path) -> list[str]:
    return ["run", str(scans), "--results", str(results), "--scheduler", "synchronous",
            "--no-progress"]


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    base = tmp_path_factory.mktemp("kill")
    simulate_lot(base / "scans", parts=1, pulses_per_rev=PULSES, seed=5, highlights=False)
    golden_results = base / "golden-results"
    res = runner.invoke(app, ["golden", str(base / "scans" / "G-000005"), "--results",
                              str(golden_results), "--scheduler", "synchronous"])
    assert res.exit_code == 0, res.output
    # The golden part's profiles stay (a run reuses them); the other part's
    # frames, and both parts' inspection and rows, are what the kills cut.
    reference = base / "reference"
    shutil.copytree(golden_results, reference)
    res = runner.invoke(app, _run_args(base / "scans", reference))
    assert res.exit_code == 0, res.output
    shutil.copytree(golden_results, base / "count")
    counted = subprocess.run([sys.executable, str(KILLER), "count",
                              *_run_args(base / "scans", base / "count")], env=_env(),
                             capture_output=True, text=True)
    total = int(counted.stderr.strip().splitlines()[-1].split()[1])
    return base, golden_results, result_files(reference), total


def _kill_points(total: int) -> list[tuple[int, str]]:
    spread = [max(1, round(total * (i + 1) / (SPREAD + 1))) for i in range(SPREAD)]
    tail = list(range(max(1, total - TAIL + 1), total + 1))
    idx = sorted(set(spread) | set(tail))
    return [(i, when) for i in idx for when in ("before", "after")]


def _assert_nothing_looks_complete_that_is_not(results: Path) -> None:
    for store in (results / "profiles").rglob("*.zarr"):
        if not store.name.startswith("."):
            open_profiles(store)  # a store under its final name is complete
    for data in (results / "tables").rglob("data.parquet"):
        pq.read_table(data)  # never a torn file
    for lot_dir in (results / "tables" / "parts").glob("detector=*/lot_id=*"):
        det, lot = lot_dir.parent.name.split("=", 1)[1], lot_dir.name.split("=", 1)[1]
        parts = read_partition(results, "parts", det, lot).to_pylist()
        for p in parts:
            if p["verdict"] != "error":
                assert (results / "maps" / det / lot / f"{p['part_id']}.png").exists()
        n_committed = sum(int(p["n_defects"] or 0) for p in parts if p["verdict"] != "error")
        assert read_committed(results, "defects", det, lot).num_rows == n_committed
        lots = read_partition(results, "lots", det, lot).to_pylist()
        for row in lots:  # a summary either matches its parts or says it does not
            if row["parts_digest"] == parts_digest(parts):
                assert row["parts"] == sum(not p.get("golden") for p in parts)


def test_kill_points_cover_the_run(prepared):
    _, _, reference, total = prepared
    # Frames are written in blocks inside the staged store (no rename each);
    # the renames are the stores' metadata, the commits, maps and tables.
    assert total > 20
    assert len(_kill_points(total)) >= 20
    assert any(k.startswith("tables/lots") for k in reference)


@pytest.mark.parametrize("point", range(2 * (SPREAD + TAIL)))
def test_killed_run_resumes_to_identical_tables(prepared, tmp_path, point):
    base, golden_results, reference, total = prepared
    points = _kill_points(total)
    if point >= len(points):
        pytest.skip("fewer distinct kill points for this run")
    at, when = points[point]
    results = tmp_path / "results"
    shutil.copytree(golden_results, results)
    proc = subprocess.run([sys.executable, str(KILLER), str(at), when,
                           *_run_args(base / "scans", results)], env=_env(),
                          capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    _assert_nothing_looks_complete_that_is_not(results)
    res = runner.invoke(app, _run_args(base / "scans", results))
    assert res.exit_code == 0, res.output
    assert result_files(results) == reference


OLD_KEY = "old-run-0000"


def _committed(results: Path, part: str) -> tuple[str | None, list, list]:
    """A part's committed view: its parts row's run_key, defect and hole rows."""
    det = next((results / "tables" / "parts").glob("detector=*")).name.split("=", 1)[1]
    lot = next((results / "tables" / "parts" / f"detector={det}").glob("lot_id=*")
               ).name.split("=", 1)[1]
    (row,) = [r for r in read_partition(results, "parts", det, lot).to_pylist()
              if r["part_id"] == part]
    pick = lambda t: sorted((r["status"] if t == "holes" else r["kind"], r["angle_deg"])  # noqa
                            for r in read_committed(results, t, det, lot).to_pylist()
                            if r["part_id"] == part)
    return row["run_key"], pick("defects"), pick("holes")


def _old_run(results: Path, part: str) -> None:
    """Make ``part``'s rows those of an older run: a fail with 8 extra holes
    and a dent, under another run key (so the next run redoes the part)."""
    det = next((results / "tables" / "parts").glob("detector=*")).name.split("=", 1)[1]
    lot = next((results / "tables" / "parts" / f"detector={det}").glob("lot_id=*")
               ).name.split("=", 1)[1]
    (row,) = [r for r in read_partition(results, "parts", det, lot).to_pylist()
              if r["part_id"] == part]
    ids = {"lot_id": lot, "part_id": part, "detector": det, "run_key": OLD_KEY}
    upsert_part_rows(results, "defects", det, lot, [part], [
        {**ids, "defect_id": 1, "kind": "dent", "frame_start": 1, "frame_end": 12, "z_mm": 90.0,
         "angle_deg": 7.0, "depth_mm": -0.5, "length_mm": 40.0, "width_mm": 20.0,
         "area_mm2": 600.0}])
    upsert_part_rows(results, "holes", det, lot, [part], [
        {**ids, "hole_id": i, "angle_deg": 10.0 * i, "z_mm": 60.0, "diameter_mm": 5.0,
         "offset_mm": None, "status": "extra"} for i in range(8)])
    upsert_part_rows(results, "parts", det, lot, [part], [
        {**row, "run_key": OLD_KEY, "verdict": "fail", "n_defects": 1,
         "reasons": "8 extra holes (at most 0)"}])


def test_rerun_killed_between_table_writes_keeps_a_whole_committed_view(prepared, tmp_path):
    """Wherever a rerun is killed, a part's committed view is the old run's
    (parts row, its defects and holes) until the new parts row lands, then
    the new run's; a resumed run ends with the uninterrupted run's view."""
    base, golden_results, _, _ = prepared
    ref_dir = tmp_path / "ref"
    shutil.copytree(golden_results, ref_dir)
    res = runner.invoke(app, _run_args(base / "scans", ref_dir))
    assert res.exit_code == 0, res.output
    part = next(p.name for p in (base / "scans").iterdir() if not p.name.startswith("G-"))
    new_view = _committed(ref_dir, part)
    old = tmp_path / "old"
    shutil.copytree(ref_dir, old)
    _old_run(old, part)
    old_view = _committed(old, part)
    assert old_view[0] == OLD_KEY and len(old_view[2]) == 8
    count = tmp_path / "count"
    shutil.copytree(old, count)
    counted = subprocess.run([sys.executable, str(KILLER), "count",
                              *_run_args(base / "scans", count)], env=_env(),
                             capture_output=True, text=True)
    total = int(counted.stderr.strip().splitlines()[-1].split()[1])
    assert total >= 4  # defects, holes, parts, lots at least
    assert _committed(count, part) == new_view
    for at in range(1, total + 1):
        for when in ("before", "after"):
            results = tmp_path / f"kill-{at}-{when}"
            shutil.copytree(old, results)
            proc = subprocess.run([sys.executable, str(KILLER), str(at), when,
                                   *_run_args(base / "scans", results)], env=_env(),
                                  capture_output=True, text=True)
            assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
            view = _committed(results, part)
            assert view in (old_view, new_view), (at, when, view)
            res = runner.invoke(app, _run_args(base / "scans", results))
            assert res.exit_code == 0, res.output
            assert _committed(results, part) == new_view, (at, when)
            shutil.rmtree(results)
