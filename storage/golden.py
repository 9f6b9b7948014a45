"""Golden references per product and detector:
``RESULTS/golden/<product>/<detector>/golden.zarr``, built under a staging
name and renamed into place (an older golden is replaced whole)."""
from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path

import numpy as np
import zarr

from storage.atomic import replace_tree

GOLDEN_FORMAT = "stereolaser.golden/1"


def golden_path(results: str | os.PathLike, product: str, detector: str) -> Path:
    return Path(results) / "golden" / product / detector / "golden.zarr"


def write_golden(results: str | os.PathLike, product: str, detector: str,
                 arrays: dict[str, np.ndarray], attrs: dict) -> Path:
    final = golden_path(results, product, detector)
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = final.parent / f".staging-{uuid.uuid4().hex[:8]}.zarr"
    root = zarr.open_group(str(staging), mode="w")
    digest = hashlib.sha256()
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{value.dtype}:{value.shape}".encode() + value.tobytes())
    for name, value in arrays.items():
        root.create_array(name, data=np.asarray(value))
    root.attrs.update({"format": GOLDEN_FORMAT, "product": product, "detector": detector,
                       "golden_id": digest.hexdigest()[:16], **attrs, "complete": True})
    return replace_tree(staging, final)


def _open_golden(results: str | os.PathLike, product: str, detector: str) -> zarr.Group | None:
    path = golden_path(results, product, detector)
    if not path.exists():
        return None
    root = zarr.open_group(str(path), mode="r")
    if root.attrs.get("format") != GOLDEN_FORMAT or not root.attrs.get("complete"):
        raise ValueError(f"{path}: not a complete {GOLDEN_FORMAT} store")
    return root


def read_golden(results: str | os.PathLike, product: str,
                detector: str) -> tuple[dict[str, np.ndarray], dict] | None:
    """The golden's arrays and attributes, or None if there is none."""
    root = _open_golden(results, product, detector)
    if root is None:
        return None
    return {name: arr[...] for name, arr in root.arrays()}, dict(root.attrs)


def golden_attrs(results: str | os.PathLike, product: str, detector: str) -> dict | None:
    """The golden's attributes (``golden_id``, ``sources``), no array read;
    None if there is none."""
    root = _open_golden(results, product, detector)
    return None if root is None else dict(root.attrs)
