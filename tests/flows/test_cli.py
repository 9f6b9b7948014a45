"""The command line through typer's CliRunner."""
from __future__ import annotations

import pytest
from typer.testing import CliRunner

from flows.cli import app

runner = CliRunner()


def test_simulate_validate_golden_run(tmp_path):
    scans = tmp_path / "scans"
    res = runner.invoke(app, ["simulate", str(scans), "--parts", "1", "--frames", "3"])
    assert res.exit_code == 0, res.output
    assert (scans / "G-000000" / "scan.json").exists()
    res = runner.invoke(app, ["validate", str(scans)])
    assert res.exit_code == 0, res.output
    assert "2 valid, 0 invalid" in res.output
    res = runner.invoke(app, ["run", str(scans), "--results", str(tmp_path / "r"),
                              "--scheduler", "synchronous", "--no-progress"])
    # No golden yet: both parts are error rows that say what to do, exit 1.
    assert res.exit_code == 1, res.output
    assert "2 parts: 0 passed, 0 failed, 2 errors" in res.output
    assert "stereolaser golden" in res.output


def test_validate_rejects_broken_scan(tmp_path):
    scans = tmp_path / "scans"
    runner.invoke(app, ["simulate", str(scans), "--parts", "0", "--frames", "3"])
    (scans / "G-000000" / "left" / "000001.png").unlink()
    res = runner.invoke(app, ["validate", str(scans)])
    assert res.exit_code == 1
    assert "000001.png" in res.output


def test_run_error_part_exit_1_others_done(tmp_path):
    scans = tmp_path / "scans"
    runner.invoke(app, ["simulate", str(scans), "--parts", "1", "--frames", "3"])
    (scans / "D-000000" / "left" / "000002.png").write_bytes(b"garbage")
    res = runner.invoke(app, ["run", str(scans), "--results", str(tmp_path / "r"),
                              "--scheduler", "synchronous", "--no-progress"])
    assert res.exit_code == 1
    assert "000002.png" in res.output
    from storage.tables import read_table
    rows = {r["part_id"]: r for r in read_table(tmp_path / "r", "parts").to_pylist()}
    assert set(rows) == {"D-000000", "G-000000"}
    assert "000002.png" in rows["D-000000"]["error"]


def test_usage_errors_exit_2(tmp_path):
    assert runner.invoke(app, ["run", str(tmp_path / "nothing"), "--results",
                               str(tmp_path)]).exit_code == 2
    assert runner.invoke(app, ["run", str(tmp_path), "--results", str(tmp_path),
                               "--detector", "nope"]).exit_code == 2
    assert runner.invoke(app, ["simulate", str(tmp_path), "--preset", "nope"]).exit_code == 2


def test_detectors_lists_keys():
    res = runner.invoke(app, ["detectors"])
    assert res.exit_code == 0
    keys = [line.split()[0] for line in res.output.splitlines()]
    assert any(k.startswith("classical-11-") for k in keys)
    assert any(k.startswith("centroid-1-") for k in keys)


def test_detect_writes_csv_on_real_photo(tmp_path):
    out = tmp_path / "c.csv"
    photo = "../shared/data/horus-laser/laser.png"
    import os
    if not os.path.exists(photo):
        photo = "/work/shared/data/horus-laser/laser.png"
    res = runner.invoke(app, ["detect", photo, "--channel", "r", "--out", str(out)])
    assert res.exit_code == 0, res.output
    lines = out.read_text().splitlines()
    assert lines[0].startswith("row,centre_px")
    assert len(lines) == 1281
    found = sum(1 for line in lines[1:] if line.split(",")[1])
    assert found > 800


def test_ingest_then_validate_archive(tmp_path):
    scans = tmp_path / "scans"
    runner.invoke(app, ["simulate", str(scans), "--parts", "0", "--frames", "3"])
    arch = tmp_path / "a.zarr"
    res = runner.invoke(app, ["ingest", str(scans / "G-000000"), "--archive", str(arch)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["validate", str(arch)])
    assert res.exit_code == 0, res.output


def test_missing_golden_hint_names_the_detector(tmp_path):
    scans = tmp_path / "scans"
    runner.invoke(app, ["simulate", str(scans), "--parts", "0", "--frames", "3"])
    res = runner.invoke(app, ["run", str(scans), "--results", str(tmp_path / "r"),
                              "--scheduler", "synchronous", "--no-progress",
                              "--detector", "centroid"])
    from stages.frame.detect.registry import get_detector
    key = get_detector("centroid").key
    assert f"stereolaser golden SCAN --results {tmp_path / 'r'} --detector {key}" in res.output


def test_validate_exits_2_on_a_missing_path_like_the_others(tmp_path):
    res = runner.invoke(app, ["validate", str(tmp_path / "nothing")])
    assert res.exit_code == 2
    assert "nothing" in res.output


@pytest.mark.parametrize("lot", ["L 1/2=x", "../up", "", "-L"])
def test_simulate_refuses_a_lot_id_that_cannot_name_a_folder(tmp_path, lot):
    res = runner.invoke(app, ["simulate", str(tmp_path / "s"), "--lot", lot, "--parts", "0",
                              "--frames", "2"])
    assert res.exit_code == 2, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert "--lot" in res.output
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())


def test_a_rerun_removes_the_staged_golden_a_killed_run_left(tmp_path):
    scans = tmp_path / "scans"
    runner.invoke(app, ["simulate", str(scans), "--parts", "0", "--frames", "3"])
    from stages.frame.detect.registry import get_detector
    folder = tmp_path / "r" / "golden" / "drum" / get_detector("classical").key
    (folder / ".staging-0badf00d.zarr").mkdir(parents=True)
    res = runner.invoke(app, ["golden", str(scans / "G-000000"), "--results",
                              str(tmp_path / "r"), "--scheduler", "synchronous"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in folder.iterdir()) == ["golden.zarr"]
