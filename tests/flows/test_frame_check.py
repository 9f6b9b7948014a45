"""One frame check for all: ``run``, ``golden`` and ``reprocess`` refuse a
scan that ``validate`` calls invalid, with validate's message, and the other
parts finish."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from flows.cli import app
from storage.images import read_image, write_image
from storage.tables import read_table

runner = CliRunner()
FRAMES = 3


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    base = tmp_path_factory.mktemp("fc")
    res = runner.invoke(app, ["simulate", str(base / "scans"), "--parts", "1", "--frames",
                              str(FRAMES)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["golden", str(base / "scans" / "G-000000"), "--results",
                              str(base / "r"), "--scheduler", "synchronous"])
    assert res.exit_code == 0, res.output
    return base


@pytest.fixture
def lot(made, tmp_path):
    shutil.copytree(made / "scans", tmp_path / "scans")
    shutil.copytree(made / "r", tmp_path / "r")
    return tmp_path


def _crop_rows(path, rows=700):
    write_image(path, read_image(path)[:rows])


def _to_16bit(path):
    write_image(path, read_image(path).astype(np.uint16) * 257)


def _extra_frame(path):
    shutil.copy(path, path.parent / f"{FRAMES:06d}.png")


def _copy_named(path):
    shutil.copy(path, path.parent / "000001 (copy).png")


DAMAGE = {"a 128x700 frame": _crop_rows, "a 16-bit frame": _to_16bit,
          "a frame beyond the count": _extra_frame, "a copy of a frame": _copy_named}


def _validate_lines(scan) -> list[str]:
    res = runner.invoke(app, ["validate", str(scan)])
    assert res.exit_code == 1, res.output
    return [line.strip() for line in res.output.splitlines() if line.startswith("  ")]


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_run_fails_the_part_validate_refuses_and_finishes_the_others(lot, damage):
    bad = lot / "scans" / "D-000000"
    DAMAGE[damage](bad / "left" / "000001.png")
    problems = _validate_lines(bad)
    res = runner.invoke(app, ["run", str(lot / "scans"), "--results", str(lot / "r"),
                              "--scheduler", "synchronous", "--no-progress"])
    assert res.exit_code == 1, res.output
    assert "1 errors" in res.output
    assert problems[0] in res.output
    rows = {r["part_id"]: r for r in read_table(lot / "r", "parts").to_pylist()}
    assert rows["D-000000"]["verdict"] == "error"
    assert problems[0] in rows["D-000000"]["error"]
    assert rows["G-000000"]["verdict"] in ("pass", "fail")


def test_golden_refuses_a_scan_validate_refuses(lot):
    scan = lot / "scans" / "G-000000"
    _to_16bit(scan / "right" / "000002.png")
    problems = _validate_lines(scan)
    res = runner.invoke(app, ["golden", str(scan), "--results", str(lot / "r2"),
                              "--scheduler", "synchronous"])
    assert res.exit_code == 1
    assert problems[0] in res.output
    assert not (lot / "r2" / "golden").exists() or not any((lot / "r2" / "golden").rglob(
        "golden.zarr"))


def test_reprocess_fails_the_part_validate_refuses(lot):
    _copy_named(lot / "scans" / "D-000000" / "right" / "000000.png")
    problems = _validate_lines(lot / "scans" / "D-000000")
    res = runner.invoke(app, ["reprocess", str(lot / "scans"), "--results", str(lot / "r"),
                              "--scheduler", "synchronous", "--no-progress"])
    assert res.exit_code == 1, res.output
    assert f"FAILED L-SIM/D-000000: InvalidScan: {problems[0]}" in res.output
    assert "1 errors" in res.output


def test_every_frame_of_a_size_unlike_the_golden_is_reported_as_such(lot):
    # Each frame alike (validate has nothing to say), but smaller than the
    # frames the golden was made from: the part says so, not a verdict on
    # what its window never saw.
    bad = lot / "scans" / "D-000000"
    for cam in ("left", "right"):
        for k in range(FRAMES):
            _crop_rows(bad / cam / f"{k:06d}.png", 300)
    res = runner.invoke(app, ["run", str(bad), "--results", str(lot / "r"),
                              "--scheduler", "synchronous", "--no-progress"])
    rows = {r["part_id"]: r for r in read_table(lot / "r", "parts").to_pylist()}
    assert rows["D-000000"]["verdict"] == "error", res.output
    assert "left frames are 128x300 px 8-bit" in rows["D-000000"]["error"]
    assert "the golden was made from 128x752 px 8-bit frames" in rows["D-000000"]["error"]
    assert "RegistrationError" not in rows["D-000000"]["error"]
