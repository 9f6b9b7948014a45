"""The nightly job, two detectors side by side, compare and the report,
through the command line."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from schemas.tables import TABLE_VERSION
from typer.testing import CliRunner

from flows.cli import app
from flows.simulate import simulate_lot
from storage.tables import read_table

runner = CliRunner()
PULSES = 120


def _files(results: Path) -> dict[str, tuple[int, bytes]]:
    """Every file under results (staging and locks aside) with its mtime and bytes."""
    out = {}
    for p in sorted(results.rglob("*")):
        if p.is_file() and p.name != ".lock":
            out[str(p.relative_to(results))] = (p.stat().st_mtime_ns, p.read_bytes())
    return out


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    base = tmp_path_factory.mktemp("nightly")
    simulate_lot(base / "scans", parts=1, pulses_per_rev=PULSES, seed=7, lot_id="L-N1",
                 highlights=False)
    res = runner.invoke(app, ["ingest", str(base / "scans"), "--archive", str(base / "a.zarr")])
    assert res.exit_code == 0, res.output
    return base


@pytest.fixture(scope="module")
def nightly(archive):
    """Golden, then a first nightly reprocess with the classical detector."""
    results = archive / "results"
    res = runner.invoke(app, ["golden", str(archive / "a.zarr" / "L-N1" / "G-000007"),
                              "--results", str(results), "--scheduler", "synchronous"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["reprocess", str(archive / "a.zarr"), "--results", str(results),
                              "--no-progress", "--wave", "1"])
    assert res.exit_code == 0, res.output
    assert "0 current, 2 new" in res.output
    return archive, results


def test_second_reprocess_does_no_work_and_writes_nothing(nightly):
    base, results = nightly
    before = _files(results)
    res = runner.invoke(app, ["reprocess", str(base / "a.zarr"), "--results", str(results),
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "2 current, 0 new, 0 stale" in res.output and "processed 0 part(s)" in res.output
    assert _files(results) == before


def test_since_leaves_older_scans_alone(nightly):
    base, results = nightly
    res = runner.invoke(app, ["reprocess", str(base / "a.zarr"), "--results", str(results),
                              "--since", "2030-01-01", "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "2 older skipped" in res.output
    res = runner.invoke(app, ["reprocess", str(base / "a.zarr"), "--results", str(results),
                              "--since", "yesterday"])
    assert res.exit_code == 2 and "--since" in res.output


def test_lots_row_has_pareto_and_capability(nightly):
    _, results = nightly
    (lot,) = read_table(results, "lots").to_pylist()
    # the golden G-000007 is listed in parts but is no part of the lot
    assert lot["parts"] == 1 and lot["small_sample"] is True
    assert lot["diameter_mm_n"] == 1 and np.isfinite(lot["diameter_mm_mean"])
    assert abs(lot["diameter_mm_mean"] - 495.0) < 0.2
    meta = pq.read_schema(next((results / "tables" / "lots").rglob("data.parquet"))).metadata
    assert meta[b"stereolaser.table"] == f"stereolaser.tables.lots/{TABLE_VERSION}".encode()


@pytest.fixture(scope="module")
def two_detectors(nightly):
    """The same archive again with the centroid baseline: its golden is built
    from the classical golden's scan, its partitions sit beside the old."""
    base, results = nightly
    classical = {k: v for k, v in _files(results).items() if "classical-" in k}
    res = runner.invoke(app, ["reprocess", str(base / "a.zarr"), "--results", str(results),
                              "--detector", "centroid", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "building from 1 scan(s)" in res.output
    return base, results, classical


def test_second_detector_never_touches_the_first(two_detectors):
    _, results, classical = two_detectors
    after = {k: v for k, v in _files(results).items() if "classical-" in k}
    assert after == classical
    dets = {r["detector"] for r in read_table(results, "parts").to_pylist()}
    assert len(dets) == 2 and any(d.startswith("centroid-1-") for d in dets)


def test_compare_prints_and_writes_parquet(two_detectors):
    _, results, _ = two_detectors
    res = runner.invoke(app, ["compare", "--results", str(results), "--detector", "classical",
                              "--detector", "centroid"])
    assert res.exit_code == 0, res.output
    assert "L-N1" in res.output and "2 parts compared" in res.output
    folder = Path(res.output.strip().splitlines()[-1].split("-> ")[-1])
    parts = pq.read_table(folder / "parts.parquet").to_pylist()
    assert {p["part_id"] for p in parts} == {"D-007000", "G-000007"}
    assert all(p["detector_a"].startswith("classical-") for p in parts)
    # holes are compared too: both detectors list the same drum's holes
    assert all(p["holes_changed"] is not None and p["holes_missing_b"] is not None for p in parts)
    lots = pq.read_table(folder / "lots.parquet").to_pylist()
    assert lots[0]["parts_both"] == 2
    res = runner.invoke(app, ["compare", "--results", str(results), "--detector", "classical"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["compare", "--results", str(results), "--detector", "classical",
                              "--detector", "nosuch"])
    assert res.exit_code == 2 and "results exist for" in res.output


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_report_is_self_contained(two_detectors):
    _, results, _ = two_detectors
    res = runner.invoke(app, ["report", "--results", str(results)])
    assert res.exit_code == 0, res.output
    path = Path(res.output.strip())
    html = path.read_text()
    # Nothing fetched: no external URL in src/href, images inline.
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert html.count('src="data:image/png;base64,') == html.count("<img ")
    assert html.count('data-chart="p-chart"') == 2
    res = runner.invoke(app, ["report", "--results", str(results), "--lot", "NOPE"])
    assert res.exit_code == 2


@pytest.mark.skipif(_chromium() is None, reason="needs Debian's chromium (.ci/run installs it)")
def test_report_renders_in_headless_chromium(two_detectors, tmp_path):
    _, results, _ = two_detectors
    res = runner.invoke(app, ["report", "--results", str(results), "--lot", "L-N1"])
    assert res.exit_code == 0, res.output
    path = Path(res.output.strip())
    flags = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu",
             "--disable-background-networking", "--disable-component-update",
             f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000"]
    shot = tmp_path / "shot.png"
    env = {**os.environ, "HOME": str(tmp_path)}
    subprocess.run(flags + [f"--screenshot={shot}", "--window-size=1280,2000",
                            path.as_uri()], env=env, capture_output=True, timeout=120)
    dom = subprocess.run(flags + ["--dump-dom", path.as_uri()], env=env, capture_output=True,
                         text=True, timeout=120).stdout
    found = re.search(r'data-rendered="([^"]*)"', dom)
    assert found, "the page's load script did not run"
    rendered = json.loads(found.group(1).replace("&quot;", '"'))
    expected_images = read_table(results, "parts").to_pylist()
    failed = sum(p["verdict"] == "fail" for p in expected_images)
    assert rendered["broken_images"] == 0 and rendered["images"] == failed
    assert rendered["tables"] >= 2 * 3 and rendered["charts"] == 2 * 5
    # The screenshot shows a page, not a blank: dark text and coloured bars.
    import cv2
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[1] == 1280
    assert (img < 100).all(axis=2).mean() > 0.002          # text and axes
    blue = (img[..., 0] > 150) & (img[..., 2] < 100)       # the bars (#3b6ea8)
    assert blue.mean() > 0.002
