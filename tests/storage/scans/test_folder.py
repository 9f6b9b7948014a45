"""storage.scans.folder: a rig's scan folder read frame by frame, its
manifest and calibration file, and the errors that name the file."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from storage.errors import FrameError, ScanError
from storage.scans.folder import ScanFolder

# The scan writers live in this folder's conftest; load it by path (tests are no package).
_spec = importlib.util.spec_from_file_location("scan_kit", Path(__file__).parent / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)
CALIBRATION, FRAMES, frame_image, make_scan = (kit.CALIBRATION, kit.FRAMES, kit.frame_image,
                                              kit.make_scan)
_delete, _put, _edit, _truncate, _calibration_file = (
    kit.delete_frame, kit.put_frame, kit.edit_manifest, kit.truncate_frame,
    kit.use_calibration_file)


@pytest.mark.parametrize("dtype, suffix", [(np.uint8, ".png"), (np.uint16, ".png"),
                                           (np.uint8, ".tif"), (np.uint16, ".tiff")])
def test_valid_scan(tmp_path, dtype, suffix):
    scan = ScanFolder(make_scan(tmp_path, dtype=dtype, suffix=suffix))
    assert scan.problems() == []
    assert scan.frames == list(range(FRAMES))
    assert scan.manifest.part_id == "D-scan"
    assert scan.frame_path("right", 2).endswith(f"right/000002{suffix}")
    for camera in ("left", "right"):
        for k in scan.frames:
            image = scan.read(camera, k)
            assert image.dtype == dtype
            assert np.array_equal(image, frame_image(camera, k, dtype))


def test_read_names_file_and_frame(scan_dir):
    _truncate(scan_dir, "right", 2, keep=-12)  # everything but IEND
    scan = ScanFolder(scan_dir)
    with pytest.raises(FrameError) as info:
        scan.read("right", 2)
    path = scan_dir / "right/000002.png"
    assert str(info.value) == f"{path}: frame 2 (right): truncated PNG (no IEND chunk)"
    assert (info.value.scan, info.value.camera, info.value.frame) == (str(scan_dir), "right", 2)
    with pytest.raises(FrameError, match="no such frame"):
        scan.read("left", FRAMES)
    _delete(scan_dir, "left", 1)
    with pytest.raises(FrameError, match="000001.png: frame 1 \\(left\\): cannot read"):
        ScanFolder(scan_dir).read("left", 1)


def test_calibration_file_is_read(scan_dir):
    _calibration_file(scan_dir, CALIBRATION)
    scan = ScanFolder(scan_dir)
    assert scan.manifest.calibration.image_size == (64, 48)
    assert scan.problems() == []


def test_bad_manifest_raises_scan_error_on_use(scan_dir):
    _edit(scan_dir, lambda m: m.pop("part_id"))
    scan = ScanFolder(scan_dir)  # opening never fails
    with pytest.raises(ScanError, match="scan.json: part_id: missing"):
        scan.manifest
