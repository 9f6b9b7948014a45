"""Tiny scan folders written with cv2, small enough to reason about in an
assertion; the edits that break them; an archive holding one.

``make_scan`` is a plain function too, so that tests outside this folder can
load this file and call it.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from storage.scans.ingest import ingest

FRAMES = 6
WIDTH, HEIGHT = 40, 32
#: Sensor larger than the stored images, so a window can be tested.
SENSOR = [64, 48]
K = [[80.0, 0.0, 32.0], [0.0, 80.0, 24.0], [0.0, 0.0, 1.0]]
CALIBRATION = {
    "format": "stereolaser.calibration/1",
    "image_size": SENSOR,
    "left": {"K": K, "dist": [-0.08, 0.1, 0, 0, 0]},
    "right": {"K": K, "dist": [-0.08, 0.1, 0, 0, 0]},
    "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    "T": [-130.0, 0.0, 0.0],
    "turntable": {"origin": [65.0, 135.0, 697.5], "axis": [0.0, -1.0, 0.0]},
    "reprojection_error_px": 0.3,
}


def frame_image(camera: str, k: int, dtype=np.uint8, size=(WIDTH, HEIGHT)) -> np.ndarray:
    """The pixels ``make_scan`` writes for one frame (distinct per camera and frame)."""
    rng = np.random.default_rng(1000 * (camera == "right") + k)
    return rng.integers(0, np.iinfo(dtype).max, (size[1], size[0]), dtype=dtype, endpoint=True)


def manifest(part_id: str = "D-000001", lot_id: str = "L-1", frames: int = FRAMES,
             calibration: dict | None = None) -> dict:
    return {
        "format": "stereolaser.scan/1", "part_id": part_id, "lot_id": lot_id,
        "product": "drum", "rig_id": "rig-1", "captured_at": "2026-12-13T08:00:00Z",
        "encoder": {"pulses_per_rev": 2500, "direction": "ccw"}, "frames": frames,
        "window": {"left": [0, 0], "right": [0, 0]},
        "calibration": copy.deepcopy(calibration or CALIBRATION),
    }


def write_manifest(scan_dir: Path, obj: dict) -> None:
    (scan_dir / "scan.json").write_text(json.dumps(obj, indent=1))


def make_scan(root: Path, name: str = "scan", dtype=np.uint8, suffix: str = ".png",
              part_id: str | None = None, lot_id: str = "L-1", frames: int = FRAMES) -> Path:
    """Write ``root/name`` as a valid scan folder and return its path."""
    scan_dir = Path(root) / name
    for camera in ("left", "right"):
        (scan_dir / camera).mkdir(parents=True)
        for k in range(frames):
            cv2.imwrite(str(scan_dir / camera / f"{k:06d}{suffix}"), frame_image(camera, k, dtype))
    write_manifest(scan_dir, manifest(part_id or f"D-{name}", lot_id, frames))
    return scan_dir


@pytest.fixture
def scan_dir(tmp_path: Path) -> Path:
    """A valid 8-bit PNG scan: 6 frames of 40x32 px per camera."""
    return make_scan(tmp_path)


@pytest.fixture
def scan_dir16(tmp_path: Path) -> Path:
    """A valid 16-bit PNG scan."""
    return make_scan(tmp_path, "scan16", dtype=np.uint16)


def delete_frame(scan, cam, k):
    """Remove one frame file."""
    (scan / cam / f"{k:06d}.png").unlink()


def put_frame(scan, cam, k, image):
    """Write ``image`` as one frame file."""
    cv2.imwrite(str(scan / cam / f"{k:06d}.png"), image)


def edit_manifest(scan, change):
    """Apply ``change`` to the scan's ``scan.json``."""
    obj = json.loads((scan / "scan.json").read_text())
    change(obj)
    write_manifest(scan, obj)


def truncate_frame(scan, cam, k, keep=-40):
    """Cut a frame file short by ``-keep`` bytes."""
    path = scan / cam / f"{k:06d}.png"
    path.write_bytes(path.read_bytes()[:keep])


def use_calibration_file(scan, calibration):
    """Move the calibration out of ``scan.json`` into ``rig.json`` (left
    unwritten when ``calibration`` is None)."""
    edit_manifest(scan, lambda m: (m.pop("calibration"), m.update(calibration_file="rig.json")))
    if calibration is not None:
        (scan / "rig.json").write_text(json.dumps(calibration))


@pytest.fixture
def archived(tmp_path: Path) -> tuple[Path, Path]:
    """An archive holding one 8-bit PNG scan, and that scan's folder."""
    folder = make_scan(tmp_path / "in", "p1")
    summary = ingest([folder], tmp_path / "archive.zarr")
    assert (summary.written, summary.skipped, summary.failed) == (1, 0, 0), summary.messages
    return tmp_path / "archive.zarr", folder
