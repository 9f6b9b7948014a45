"""Damage is reported, never skipped: a scan or an archive whose zarr.json is
cut short or garbled, frames without scan.json, a scan.json whose lot still
reads."""
from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from flows.cli import app
from storage.tables import read_table

runner = CliRunner()


def invoke(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.output
    return res


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    base = tmp_path_factory.mktemp("dmg")
    assert invoke("simulate", base / "scans", "--parts", "1", "--frames", "3").exit_code == 0
    assert invoke("ingest", base / "scans" / "G-000000", base / "scans" / "D-000000",
                  "--archive", base / "a.zarr").exit_code == 0
    assert invoke("golden", base / "scans" / "G-000000", "--results", base / "r",
                  "--scheduler", "synchronous").exit_code == 0
    return base


@pytest.fixture
def lot(made, tmp_path):
    for name in ("scans", "a.zarr", "r"):
        shutil.copytree(made / name, tmp_path / name)
    return tmp_path


def _cut(path):
    blob = path.read_bytes()
    path.write_bytes(blob[:len(blob) // 2])


def _garble(path):
    path.write_bytes(b"\x00\xff garbled " + path.read_bytes()[40:])


RUN = ("--scheduler", "synchronous", "--no-progress")


@pytest.mark.parametrize("damage", [_cut, _garble])
def test_a_damaged_scan_in_an_archive_is_invalid_with_its_path(lot, damage):
    meta = lot / "a.zarr" / "L-SIM" / "D-000000" / "zarr.json"
    damage(meta)
    res = invoke("validate", lot / "a.zarr")
    assert res.exit_code == 1, res.output
    assert "1 valid, 1 invalid" in res.output
    assert f"INVALID  {meta.parent}" in res.output and f"{meta}: " in res.output

    res = invoke("run", lot / "a.zarr", "--results", lot / "r", *RUN)
    assert res.exit_code == 1, res.output
    rows = {r["part_id"]: r for r in read_table(lot / "r", "parts").to_pylist()}
    assert rows["D-000000"]["verdict"] == "error"
    assert rows["D-000000"]["lot_id"] == "L-SIM"
    assert str(meta) in rows["D-000000"]["error"]
    assert rows["G-000000"]["verdict"] in ("pass", "fail")

    res = invoke("reprocess", lot / "a.zarr", "--results", lot / "r2", *RUN)
    assert res.exit_code == 1, res.output
    assert "FAILED L-SIM/D-000000" in res.output and str(meta) in res.output


@pytest.mark.parametrize("damage", [_cut, _garble])
def test_a_damaged_archive_root_is_invalid_with_its_path(lot, damage):
    meta = lot / "a.zarr" / "zarr.json"
    damage(meta)
    res = invoke("validate", lot / "a.zarr")
    assert res.exit_code == 1, res.output
    assert f"INVALID  {lot / 'a.zarr'}" in res.output and f"{meta}: " in res.output
    assert "damaged" in res.output

    res = invoke("run", lot / "a.zarr", lot / "scans" / "G-000000", "--results", lot / "r",
                 *RUN)
    assert res.exit_code == 1, res.output
    assert f"INVALID  {lot / 'a.zarr'}" in res.output and f"{meta}: " in res.output
    assert "1 parts: " in res.output  # the other path still ran

    res = invoke("reprocess", lot / "a.zarr", "--results", lot / "r", *RUN)
    assert res.exit_code == 1, res.output
    assert f"INVALID  {lot / 'a.zarr'}" in res.output and f"{meta}: " in res.output

    res = invoke("ingest", lot / "scans" / "D-000000", "--archive", lot / "a.zarr")
    assert res.exit_code == 2
    assert res.output.count("\n") == 1 and res.output.startswith("error: ")
    assert str(meta) in res.output


def test_frames_without_scan_json_are_reported(lot):
    (lot / "scans" / "D-000000" / "scan.json").unlink()
    res = invoke("validate", lot / "scans")
    assert res.exit_code == 1, res.output
    assert f"INVALID  {lot / 'scans' / 'D-000000'}" in res.output
    assert "scan.json not found" in res.output
    res = invoke("run", lot / "scans", "--results", lot / "r", *RUN)
    assert res.exit_code == 1
    assert "scan.json not found" in res.output
    assert "1 errors" in res.output


def test_a_scan_json_error_keeps_its_readable_lot(lot):
    path = lot / "scans" / "D-000000" / "scan.json"
    doc = json.loads(path.read_text())
    doc["frames"] = -1
    path.write_text(json.dumps(doc))
    res = invoke("run", lot / "scans" / "D-000000", "--results", lot / "r", *RUN)
    assert res.exit_code == 1
    rows = read_table(lot / "r", "parts").to_pylist()
    assert [(r["lot_id"], r["part_id"], r["verdict"]) for r in rows] == [
        ("L-SIM", "D-000000", "error")]
    assert "frames" in rows[0]["error"]
