"""Writing a recorded-scan folder (``stereolaser.scan/1``) atomically.

A scan is assembled in a staging folder beside its destination and renamed
into place when every frame is on disk, so a reader never finds a half-written
scan under its final name. Frames may be written from many tasks at once.
"""
from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

import numpy as np
import zarr

from schemas.scan import CAMERAS, ScanManifest
from storage.atomic import interrupts_deferred
from storage.images import write_image

TRUTH_DIR = "truth"


class ScanFolderWriter:
    """Stage a scan folder under ``parent`` and commit it as ``parent/name``.

    Parameters
    ----------
    parent:
        Folder that will hold the scan folder.
    name:
        The scan folder's name (usually the part id).
    manifest:
        What ``scan.json`` will say.
    ext:
        Frame file extension, ``.png`` or ``.tif``.
    """

    def __init__(self, parent: str | os.PathLike, name: str, manifest: ScanManifest,
                 ext: str = ".png"):
        self.parent = Path(parent)
        self.final = self.parent / name
        self.staging = self.parent / f".staging-{name}-{uuid.uuid4().hex[:8]}"
        self.manifest = manifest
        self.ext = ext

    def open(self) -> "ScanFolderWriter":
        if self.final.exists():
            raise FileExistsError(f"{self.final}: a scan is already there")
        for cam in CAMERAS:
            (self.staging / cam).mkdir(parents=True, exist_ok=False)
        return self

    def frame_path(self, camera: str, k: int) -> Path:
        return self.staging / camera / f"{k:06d}{self.ext}"

    def write_frame(self, camera: str, k: int, image: np.ndarray) -> None:
        write_image(self.frame_path(camera, k), image)

    # -- ground truth (simulated scans only) ----------------------------------
    def create_truth(self, description: dict, arrays: dict[str, tuple[tuple, str]]) -> None:
        """Create ``truth/truth.json`` and ``truth/rows.zarr`` with one chunk
        per frame for each ``name: (shape, dtype)``."""
        folder = self.staging / TRUTH_DIR
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "truth.json").write_text(json.dumps(description, indent=1, sort_keys=True))
        with interrupts_deferred():  # see storage.atomic
            root = zarr.open_group(str(folder / "rows.zarr"), mode="w")
            for name, (shape, dtype) in arrays.items():
                fill = np.nan if np.dtype(dtype).kind == "f" else 0
                root.create_array(name, shape=shape, chunks=(1,) + tuple(shape[1:]),
                                  dtype=dtype, fill_value=fill)

    def write_truth(self, k: int, rows: dict[str, np.ndarray]) -> None:
        root = zarr.open_group(str(self.staging / TRUTH_DIR / "rows.zarr"), mode="r+")
        for name, value in rows.items():
            root[name][k] = value

    def commit(self) -> Path:
        """Write ``scan.json`` last and move the scan into place."""
        text = json.dumps(self.manifest.to_dict(), indent=1)
        (self.staging / "scan.json").write_text(text)
        os.replace(self.staging, self.final)
        return self.final

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)


def read_truth(scan_dir: str | os.PathLike) -> tuple[dict, zarr.Group]:
    """The simulator's ground truth beside a scan: its description and the
    per-row arrays (``centre_left`` ... ``points_left``)."""
    folder = Path(scan_dir) / TRUTH_DIR
    path = folder / "truth.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: this scan has no ground truth (not simulated?)")
    return json.loads(path.read_text()), zarr.open_group(str(folder / "rows.zarr"), mode="r")
