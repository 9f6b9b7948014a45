"""storage.scans.open: the scans under a path (folders at any depth, an
archive, one lot or one scan of it), and what is said when there are none."""
import importlib.util
from pathlib import Path

import pytest

from storage.errors import ScanError
from storage.scans.archive import open_archive
from storage.scans.open import open_scans

# The scan writers live in this folder's conftest; load it by path (tests are no package).
_spec = importlib.util.spec_from_file_location("scan_kit", Path(__file__).parent / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)
make_scan = kit.make_scan


def test_open_scans_finds_folders(tmp_path):
    make_scan(tmp_path / "lot-a", "p1")
    make_scan(tmp_path / "lot-a", "p2")
    make_scan(tmp_path / "lot-b" / "deeper", "p3")
    found = open_scans(tmp_path)
    assert [s.source for s in found] == [str(tmp_path / "lot-a/p1"), str(tmp_path / "lot-a/p2"),
                                         str(tmp_path / "lot-b/deeper/p3")]
    assert [s.source for s in open_scans(tmp_path / "lot-a/p1")] == [str(tmp_path / "lot-a/p1")]
    assert len(open_scans(tmp_path / "lot-a/p1/scan.json")) == 1


def test_open_scans_nothing_found(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ScanError, match="no scan found"):
        open_scans(tmp_path / "empty")
    with pytest.raises(ScanError, match="no such scan folder"):
        open_scans(tmp_path / "absent")


def test_empty_archive_has_no_scans(tmp_path):
    open_archive(tmp_path / "a.zarr")
    with pytest.raises(ScanError, match="holds no complete scan"):
        open_scans(tmp_path / "a.zarr")


def test_open_one_lot_or_scan_of_an_archive(archived):
    archive, _ = archived
    for path in (archive / "L-1", archive / "L-1" / "D-p1"):
        assert [s.source for s in open_scans(path)] == [str(archive / "L-1" / "D-p1")]
