"""storage.scans.archive: the archive's layout, exact round trips, damaged
chunks named, half-written and staged scans unseen, and version 1 archives
read and grown with their own checksum."""
import importlib.util
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from storage.errors import FrameError, ScanError
from storage.scans.archive import ARCHIVE_FORMAT, ArchivedScan, open_archive
from storage.scans.folder import ScanFolder
from storage.scans.ingest import ingest
from storage.scans.open import open_scans

# The scan writers live in this folder's conftest; load it by path (tests are no package).
_spec = importlib.util.spec_from_file_location("scan_kit", Path(__file__).parent / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)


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
