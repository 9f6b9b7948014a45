"""storage.scans.ingest: resuming (a current scan skipped, a changed one
rewritten, leftover staging cleaned), and a bad, missing or doubled scan
reported while the others are written. (``test_ingest.py`` is taken by
``flows/ingest.py``'s tests: test files share one namespace.)"""
import importlib.util
import os
from pathlib import Path

import cv2
import numpy as np

from storage.scans.ingest import ingest
from storage.scans.open import open_scans

# The scan writers live in this folder's conftest; load it by path (tests are no package).
_spec = importlib.util.spec_from_file_location("scan_kit", Path(__file__).parent / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)


def test_resume_skips_and_cleans_staging(archived):
    archive, folder = archived
    (archive / ".staging" / "dead-beef" / "left").mkdir(parents=True)
    again = ingest([folder], archive)
    assert (again.written, again.skipped, again.failed) == (0, 1, 0)
    assert again.cleaned == ["dead-beef"]
    assert not (archive / ".staging" / "dead-beef").exists()


def test_changed_scan_is_rewritten(archived):
    archive, folder = archived
    cv2.imwrite(str(folder / "left/000003.png"), np.full((32, 40), 7, np.uint8))
    again = ingest([folder], archive)
    assert again.written == 1
    [scan] = open_scans(archive)
    assert np.all(scan.read("left", 3) == 7) and scan.problems() == []


def test_bad_scan_is_reported_others_written(tmp_path):
    kit.make_scan(tmp_path / "in", "good")
    bad = kit.make_scan(tmp_path / "in", "bad")
    truncated = bad / "right/000004.png"
    truncated.write_bytes(truncated.read_bytes()[:-30])
    (bad / "left/000001.png").unlink()
    summary = ingest([tmp_path / "in"], tmp_path / "a.zarr", workers=2)
    assert (summary.written, summary.failed) == (1, 1)
    [failed] = [o for o in summary.outcomes if o.status == "failed"]
    assert failed.source == str(bad)
    assert {p.path for p in failed.problems} == {str(truncated), str(bad / "left/000001.png")}
    assert str(truncated) in summary.messages[0]
    assert [s.part_id for s in open_scans(tmp_path / "a.zarr")] == ["D-good"]
    assert not os.listdir(tmp_path / "a.zarr" / ".staging")


def test_missing_input_is_a_failure(tmp_path):
    summary = ingest([tmp_path / "nowhere"], tmp_path / "a.zarr")
    assert summary.failed == 1 and "no such scan folder" in summary.messages[0]


def test_same_part_twice_fails_once(tmp_path):
    kit.make_scan(tmp_path / "in", "a", part_id="D-1")
    kit.make_scan(tmp_path / "in", "b", part_id="D-1")
    summary = ingest([tmp_path / "in"], tmp_path / "a.zarr")
    assert (summary.written, summary.failed) == (1, 1)
    [failed] = [o for o in summary.outcomes if o.status == "failed"]
    assert "lot_id/part_id L-1/D-1 is also the scan" in failed.problems[0].message
