"""Defect map images: ``RESULTS/maps/<detector>/<lot_id>/<part_id>.png``."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from storage.fs import Root, as_root

Results = str | os.PathLike | Root


def _map_parts(detector: str, lot_id: str, part_id: str) -> tuple[str, ...]:
    return ("maps", detector, lot_id, f"{part_id}.png")


def map_path(results: Results, detector: str, lot_id: str, part_id: str) -> Path | str:
    return as_root(results).show(*_map_parts(detector, lot_id, part_id))


def map_exists(results: Results, detector: str, lot_id: str, part_id: str) -> bool:
    return as_root(results).exists(*_map_parts(detector, lot_id, part_id))


def read_map(results: Results, detector: str, lot_id: str, part_id: str) -> bytes | None:
    """A defect map's PNG bytes, or None if it is not there."""
    return as_root(results).read_bytes(*_map_parts(detector, lot_id, part_id))


def write_map(results: Results, detector: str, lot_id: str, part_id: str,
              image: np.ndarray) -> Path | str:
    """Write a BGR image as PNG atomically; an identical file is left alone."""
    root, parts = as_root(results), _map_parts(detector, lot_id, part_id)
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"{root.show(*parts)}: PNG encoding failed")
    root.write_if_changed(parts, data.tobytes())
    return root.show(*parts)
