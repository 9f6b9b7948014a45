import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np

from flows.ingest import run_ingest
from flows.validate import validate

# The scan writers live in tests/storage/scans/conftest.py; load it by path (tests are no package).
_spec = importlib.util.spec_from_file_location(
    "scan_kit", Path(__file__).parents[1] / "storage" / "scans" / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)


def test_good_and_bad_scans(tmp_path):
    good = kit.make_scan(tmp_path, "good")
    bad = kit.make_scan(tmp_path, "bad")
    (bad / "left/000002.png").write_bytes(b"junk")
    cv2.imwrite(str(bad / "right/000003.png"), np.zeros((32, 40), np.uint16))
    reports = validate([tmp_path])
    by_source = {r.source: r for r in reports}
    assert by_source[str(good)].ok and by_source[str(good)].part_id == "D-good"
    report = by_source[str(bad)]
    assert not report.ok and (report.part_id, report.lot_id, report.frames) == ("D-bad", "L-1", 6)
    assert [(p.camera, p.frame, p.path) for p in report.problems] == [
        ("left", 2, str(bad / "left/000002.png")),
        ("right", 3, str(bad / "right/000003.png")),
    ]


def test_unparsable_manifest_is_a_report(tmp_path):
    scan = kit.make_scan(tmp_path, "p")
    obj = json.loads((scan / "scan.json").read_text())
    obj["frames"] = 0
    kit.write_manifest(scan, obj)
    [report] = validate([scan])
    assert report.part_id is None and not report.ok
    assert report.problems[0].path == str(scan / "scan.json")
    assert "frames" in report.problems[0].message


def test_path_without_scans_is_a_report(tmp_path):
    [report] = validate([tmp_path / "nowhere"])
    assert not report.ok and "no such scan folder" in report.problems[0].message


def test_archive_validates(tmp_path):
    kit.make_scan(tmp_path / "in", "a")
    kit.make_scan(tmp_path / "in", "b", dtype=np.uint16)
    run_ingest([tmp_path / "in"], tmp_path / "a.zarr")
    reports = validate([tmp_path / "a.zarr"])
    assert [(r.part_id, r.ok) for r in reports] == [("D-a", True), ("D-b", True)]
    assert reports[0].source == str(tmp_path / "a.zarr" / "L-1" / "D-a")
