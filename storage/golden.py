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

from schemas.formats import GOLDEN_FORMAT
from storage.atomic import interrupts_deferred
from storage.fs import Root, as_root
from storage.profiles import hold_staging, release_staging, remove_if_stale


Results = str | os.PathLike | Root


def _golden_parts(product: str, detector: str) -> tuple[str, ...]:
    return ("golden", product, detector, "golden.zarr")


def golden_path(results: Results, product: str, detector: str) -> Path | str:
    return as_root(results).show(*_golden_parts(product, detector))


def golden_detectors(results: Results, product: str) -> list[str]:
    """The detectors that have a golden for ``product``."""
    base = as_root(results)
    return [d for d in base.children("golden", product)
            if base.exists("golden", product, d, "golden.zarr", "zarr.json")]


def write_golden(results: Results, product: str, detector: str,
                 arrays: dict[str, np.ndarray], attrs: dict) -> Path | str:
    base = as_root(results)
    final = _golden_parts(product, detector)
    base.makedirs(*final[:-1])
    # A staged golden that no live process holds was left by a killed run.
    for name in base.children(*final[:-1]):
        if name.startswith(".staging-"):
            remove_if_stale(base, *final[:-1], name)
    staging = final[:-1] + (f".staging-{uuid.uuid4().hex[:8]}.zarr",)
    held = None
    try:
        with interrupts_deferred():  # see storage.atomic
            # held before anything goes in: see storage.profiles
            if base.local:
                base.makedirs(*staging)
                held = hold_staging(base.path(*staging))
            root = zarr.open_group(base.zarr_store(*staging), mode="w-")
            digest = hashlib.sha256()
            for name in sorted(arrays):
                value = np.ascontiguousarray(arrays[name])
                digest.update(f"{name}:{value.dtype}:{value.shape}".encode() + value.tobytes())
            for name, value in arrays.items():
                root.create_array(name, data=np.asarray(value))
            root.attrs.update({"format": GOLDEN_FORMAT, "product": product, "detector": detector,
                               "golden_id": digest.hexdigest()[:16], **attrs, "complete": True})
            base.replace_tree(staging, final)
    except BaseException:
        base.remove_tree(*staging)
        raise
    finally:
        release_staging(held)
    return base.show(*final)


def _open_golden(results: Results, product: str, detector: str) -> zarr.Group | None:
    base = as_root(results)
    path = base.show(*_golden_parts(product, detector))
    if not base.exists(*_golden_parts(product, detector), "zarr.json"):
        return None
    root = zarr.open_group(base.zarr_store(*_golden_parts(product, detector), read_only=True),
                           mode="r")
    if root.attrs.get("format") != GOLDEN_FORMAT or not root.attrs.get("complete"):
        raise ValueError(f"{path}: not a complete {GOLDEN_FORMAT} store")
    return root


def read_golden(results: Results, product: str,
                detector: str) -> tuple[dict[str, np.ndarray], dict] | None:
    """The golden's arrays and attributes, or None if there is none."""
    root = _open_golden(results, product, detector)
    if root is None:
        return None
    return {name: arr[...] for name, arr in root.arrays()}, dict(root.attrs)


def golden_attrs(results: Results, product: str, detector: str) -> dict | None:
    """The golden's attributes (``golden_id``, ``sources``), no array read;
    None if there is none."""
    root = _open_golden(results, product, detector)
    return None if root is None else dict(root.attrs)
