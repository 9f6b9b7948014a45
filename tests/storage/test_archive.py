import importlib.util
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import zarr

from storage.errors import FrameError, ScanError
from storage.scans.archive import ARCHIVE_FORMAT, ArchivedScan, open_archive
from storage.scans.folder import ScanFolder
from storage.scans.ingest import ingest
from storage.scans.open import open_scans

_spec = importlib.util.spec_from_file_location("scan_kit", Path(__file__).parent / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)


@pytest.fixture
def archived(tmp_path):
    """An archive holding one 8-bit PNG scan, and that scan's folder."""
    folder = kit.make_scan(tmp_path / "in", "p1")
    summary = ingest([folder], tmp_path / "archive.zarr")
    assert (summary.written, summary.skipped, summary.failed) == (1, 0, 0), summary.messages
    return tmp_path / "archive.zarr", folder


def _same_pixels(a, b):
    for camera in ("left", "right"):
        for k in a.frames:
            x, y = a.read(camera, k), b.read(camera, k)
            assert x.dtype == y.dtype and np.array_equal(x, y), (camera, k)


def test_layout(archived):
    archive, folder = archived
    root = zarr.open_group(archive, mode="r")
    assert root.attrs["format"] == ARCHIVE_FORMAT
    group = zarr.open_group(archive / "L-1" / "D-p1", mode="r")
    attrs = group.attrs.asdict()
    assert attrs["complete"] is True
    assert attrs["source"] == str(folder)
    assert attrs["manifest"]["calibration"]["image_size"] == kit.SENSOR
    assert len(attrs["checksums"]["left"]) == kit.FRAMES
    left = group["left"]
    assert (left.shape, left.chunks, left.dtype) == ((6, 32, 40), (1, 32, 40), np.uint8)
    assert type(left.compressors[0]).__name__ == "ZstdCodec"
    assert not os.path.exists(archive / ".staging") or not os.listdir(archive / ".staging")


@pytest.mark.parametrize("dtype, suffix", [(np.uint8, ".png"), (np.uint16, ".png"),
                                           (np.uint16, ".tif")])
def test_round_trip_is_exact(tmp_path, dtype, suffix):
    folder = kit.make_scan(tmp_path, "p", dtype=dtype, suffix=suffix)
    ingest([folder], tmp_path / "a.zarr")
    [scan] = open_scans(tmp_path / "a.zarr")
    assert isinstance(scan, ArchivedScan) and scan.problems() == []
    assert scan.manifest.to_dict() == ScanFolder(folder).manifest.to_dict()
    _same_pixels(scan, ScanFolder(folder))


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


def _chunk(archive, camera, k):
    return archive / "L-1" / "D-p1" / camera / "c" / str(k) / "0" / "0"


@pytest.mark.parametrize("damage, words", [
    (lambda a: _chunk(a, "left", 2).write_bytes(_chunk(a, "left", 3).read_bytes()),
     "checksum mismatch"),
    (lambda a: _chunk(a, "left", 2).write_bytes(b"\x00garbage"), "unreadable chunk"),
    (lambda a: _chunk(a, "left", 2).unlink(), "chunk file missing"),
])
def test_damaged_chunk_is_detected(archived, damage, words):
    archive, _ = archived
    damage(archive)
    [scan] = open_scans(archive)
    [problem] = scan.problems()
    assert (problem.camera, problem.frame, problem.path) == ("left", 2,
                                                              str(_chunk(archive, "left", 2)))
    assert words in problem.message
    with pytest.raises(FrameError, match=words):
        scan.read("left", 2)


def test_readers_ignore_incomplete_and_staged_scans(archived):
    archive, _ = archived
    shutil.copytree(archive / "L-1" / "D-p1", archive / ".staging" / "x")
    shutil.copytree(archive / "L-1" / "D-p1", archive / "L-1" / "D-half")
    meta = archive / "L-1" / "D-half" / "zarr.json"
    obj = json.loads(meta.read_text())
    obj["attributes"]["complete"] = False
    meta.write_text(json.dumps(obj))
    assert [s.part_id for s in open_scans(archive)] == ["D-p1"]


def test_open_archive_refuses_other_folders(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file.txt").write_text("hi")
    with pytest.raises(ScanError, match="not a Zarr archive"):
        open_archive(tmp_path / "x")
    zarr.open_group(tmp_path / "other.zarr", mode="w")
    with pytest.raises(ScanError, match="not a stereolaser archive"):
        ingest([], tmp_path / "other.zarr")


def test_empty_archive_has_no_scans(tmp_path):
    open_archive(tmp_path / "a.zarr")
    with pytest.raises(ScanError, match="holds no complete scan"):
        open_scans(tmp_path / "a.zarr")


def test_open_one_lot_or_scan_of_an_archive(archived):
    archive, _ = archived
    for path in (archive / "L-1", archive / "L-1" / "D-p1"):
        assert [s.source for s in open_scans(path)] == [str(archive / "L-1" / "D-p1")]


def _as_version_1(archive: Path) -> None:
    """Turn an archive into what ``stereolaser.archive/1`` wrote: zlib crc32
    checksums, no ``checksum`` attribute, the old root format."""
    import zlib
    root = zarr.open_group(archive, mode="r+")
    root.attrs["format"] = "stereolaser.archive/1"
    for lot in root.group_keys():
        for part in root[lot].group_keys():
            group = root[lot][part]
            attrs = group.attrs.asdict()
            attrs["checksums"] = {cam: [zlib.crc32(np.ascontiguousarray(group[cam][k]))
                                        for k in range(group[cam].shape[0])]
                                  for cam in ("left", "right")}
            del attrs["checksum"]
            group.attrs.put(attrs)


def test_new_archives_record_crc32c(archived):
    import google_crc32c
    archive, folder = archived
    assert ARCHIVE_FORMAT == "stereolaser.archive/2"
    [scan] = open_scans(archive)
    assert scan.checksum == "crc32c" and scan.attrs["checksum"] == "crc32c"
    image, crc, name = scan.read_checked("left", 2)
    assert name == "crc32c" and crc == google_crc32c.value(image.tobytes())
    assert crc == scan.attrs["checksums"]["left"][2]


def test_version_1_archives_still_read_and_grow_with_crc32(archived, tmp_path):
    import zlib
    archive, folder = archived
    _as_version_1(archive)
    [scan] = open_scans(archive)
    assert scan.checksum == "crc32" and scan.problems() == []
    _same_pixels(scan, ScanFolder(folder))
    image, crc, name = scan.read_checked("right", 4)
    assert (name, crc) == ("crc32", zlib.crc32(image.tobytes()))
    # a damaged frame still fails its (old) checksum
    group = zarr.open_group(archive / "L-1" / "D-p1", mode="r+")
    group["left"][1] = group["left"][1] ^ 1
    with pytest.raises(FrameError, match="checksum mismatch"):
        open_scans(archive)[0].read("left", 1)
    # a scan added to it keeps the archive's checksum; the first is skipped as current
    other = kit.make_scan(tmp_path / "in2", "p2")
    summary = ingest([other], archive)
    assert summary.written == 1, summary.messages
    added = [s for s in open_scans(archive) if s.part_id == "D-p2"][0]
    assert added.checksum == "crc32" and added.problems() == []
    assert zarr.open_group(archive, mode="r").attrs["format"] == "stereolaser.archive/1"
