"""The part flow end to end: golden, run, tables, error rows, reruns."""
from __future__ import annotations

import pytest
from typer.testing import CliRunner

from flows.cli import app
from flows.simulate import simulate_lot
from storage.tables import DATA_FILE, partition_dir, read_table

runner = CliRunner()
PULSES = 120  # a coarse full revolution: form needs the whole circumference


@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    out = tmp_path_factory.mktemp("lot")
    paths = simulate_lot(out / "scans", parts=1, pulses_per_rev=PULSES, seed=3,
                         highlights=False)
    return out, paths


def test_run_without_golden_gives_error_rows_not_a_crash(lot, tmp_path):
    out, paths = lot
    res = runner.invoke(app, ["run", str(out / "scans"), "--results", str(tmp_path),
                              "--scheduler", "synchronous", "--no-progress"])
    assert res.exit_code == 1, res.output
    rows = read_table(tmp_path, "parts").to_pylist()
    assert len(rows) == 2 and all(r["verdict"] == "error" for r in rows)
    assert all("no golden reference" in r["error"] for r in rows)
    lots = read_table(tmp_path, "lots").to_pylist()
    assert lots[0]["parts"] == 2 and lots[0]["errors"] == 2


def test_golden_then_run_writes_tables_and_rerun_changes_nothing(lot, tmp_path):
    out, paths = lot
    golden, part = paths
    res = runner.invoke(app, ["golden", str(golden), "--results", str(tmp_path),
                              "--scheduler", "synchronous"])
    assert res.exit_code == 0, res.output
    args = ["run", str(part), "--results", str(tmp_path), "--scheduler", "synchronous",
            "--no-progress"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rows = read_table(tmp_path, "parts").to_pylist()
    assert [r["part_id"] for r in rows] == [part.name]
    row = rows[0]
    assert row["verdict"] in ("pass", "fail") and row["error"] is None
    assert abs(row["diameter_mm"] - 495.0) < 0.2
    assert row["registration_rmse_mm"] < 0.1
    key = row["detector"]
    files = {t: partition_dir(tmp_path, t, key, "L-SIM") / DATA_FILE
             for t in ("parts", "defects", "holes", "lots")}
    before = {t: (p.read_bytes(), p.stat().st_mtime_ns) for t, p in files.items() if p.exists()}
    assert "parts" in before and "lots" in before
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    after = {t: (p.read_bytes(), p.stat().st_mtime_ns) for t, p in files.items() if p.exists()}
    assert after == before
    assert (tmp_path / "maps" / key / "L-SIM" / f"{part.name}.png").exists()


def test_golden_holds_its_holes_measured_on_its_points(lot, tmp_path):
    """The golden's nominal holes are measured on its own profiles as a
    part's are (edge fit), stored with it and used as the nominal places;
    a scan of the same drum finds each of them there. (At this test's 120
    pulses a frame is 13 mm of circumference and a 5 mm hole crosses at
    most one profile: the golden keeps few holes and sizes are not judged
    here, see benchmarks/pod.py.)"""
    from stages.part.inspect import golden_holes
    from stages.part.register import GoldenReference
    from storage.golden import read_golden
    out, paths = lot
    golden, part = paths
    assert runner.invoke(app, ["golden", str(golden), "--results", str(tmp_path),
                               "--scheduler", "synchronous"]).exit_code == 0
    res = runner.invoke(app, ["run", str(part), "--results", str(tmp_path), "--scheduler",
                              "synchronous", "--no-progress"])
    assert res.exit_code == 0, res.output
    key = read_table(tmp_path, "parts").to_pylist()[0]["detector"]
    arrays, _ = read_golden(tmp_path, "drum", key)
    assert arrays["holes"].ndim == 2 and arrays["holes"].shape[1] == 3
    ref = GoldenReference.from_arrays(arrays)
    nominal = golden_holes(ref)
    assert len(nominal) >= 0.9 * arrays["holes"].shape[0] > 0
    stored = {(round(a, 6), round(z, 6)) for a, z, _ in arrays["holes"]}
    assert all((round(n.angle_deg, 6), round(n.z_mm, 6)) in stored for n in nominal)
    ok = [h for h in read_table(tmp_path, "holes").to_pylist() if h["status"] == "ok"]
    assert len(ok) >= 0.8 * len(nominal)


def test_inspection_on_two_threads_equals_one(lot, tmp_path):
    """``InspectParams.threads`` runs holes and form beside the defects:
    every field of the inspection (maps, defects, holes, form, verdict) is
    the same as on one thread."""
    from dataclasses import fields

    import numpy as np

    from flows.part import _profiles, product_spec
    from stages.part.inspect import InspectParams, inspect_part
    from stages.part.register import GoldenReference
    from storage.golden import read_golden
    out, (golden, part) = lot
    assert runner.invoke(app, ["golden", str(golden), "--results", str(tmp_path),
                               "--scheduler", "synchronous"]).exit_code == 0
    assert runner.invoke(app, ["run", str(part), "--results", str(tmp_path), "--scheduler",
                               "synchronous", "--no-progress"]).exit_code == 0
    store = next((tmp_path / "profiles").rglob(f"{part.name}.zarr"))
    xyz, angles, attrs, edge_rows = _profiles(store, edges=True)
    ref = GoldenReference.from_arrays(read_golden(tmp_path, attrs["product"],
                                                  attrs["detector"])[0])
    spec = product_spec(attrs["product"])
    one, two = (inspect_part(xyz, angles, ref, spec, params=InspectParams(threads=n),
                             edge_rows=edge_rows) for n in (1, 2))
    assert one.holes

    def same(a, b) -> bool:
        if hasattr(a, "__dataclass_fields__"):
            return all(same(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))
        if isinstance(a, (list, tuple)):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        if isinstance(a, np.ndarray):
            return np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        return a == b or (a != a and b != b)

    for f in fields(one):
        assert same(getattr(one, f.name), getattr(two, f.name)), f.name
