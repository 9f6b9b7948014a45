"""Defect map images: ``RESULTS/maps/<detector>/<lot_id>/<part_id>.png``."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from storage.atomic import write_bytes_atomic


def map_path(results: str | os.PathLike, detector: str, lot_id: str, part_id: str) -> Path:
    return Path(results) / "maps" / detector / lot_id / f"{part_id}.png"


def write_map(path: Path, image: np.ndarray) -> Path:
    """Write a BGR image as PNG atomically; an identical file is left alone."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    blob = data.tobytes()
    if path.exists() and path.read_bytes() == blob:
        return path
    return write_bytes_atomic(path, blob)
