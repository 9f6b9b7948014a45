"""Learned-detector artifacts and training sets.

A model artifact is a folder ``<DIR>/<name>-<sha8>/`` holding
``model.joblib`` (the fitted estimator) and ``model.json``
(``stereolaser.model/1``: the model kind, window parameters, the training
set's provenance, the chosen hyper-parameters, the library versions and the
SHA-256 of ``model.joblib``). Built under a staging name and renamed into
place. Loading checks the hash, so a model file swapped under a name is
refused rather than silently used.

A training set is a Zarr group (``stereolaser.trainset/1``): ``X`` (rows,
window) float32, ``y`` (rows,) the centre inside the window, and per row its
``offset``, ``row``, ``image`` (an id: rows of one image share it, so splits
are by image), ``cases`` (the simulator's special-case bits, 0 if unknown),
with the sources and label origin in its attributes.
"""
from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from schemas.formats import MODEL_FORMAT, TRAINSET_FORMAT
from storage.atomic import replace_tree

MODELS_ENV = "STEREOLASER_MODELS"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_model(folder: str | os.PathLike, name: str, model: Any, meta: dict) -> Path:
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    staging = root / f".staging-{name}-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    import joblib  # here, as zarr below: finding and listing models stays quick

    joblib.dump(model, staging / "model.joblib", compress=3)
    sha = _sha256(staging / "model.joblib")
    doc = {"format": MODEL_FORMAT, "name": name, "model_sha256": sha, **meta}
    (staging / "model.json").write_text(json.dumps(doc, indent=1, sort_keys=True))
    return replace_tree(staging, root / f"{name}-{sha[:8]}")


def read_model_meta(artifact: str | os.PathLike) -> dict:
    path = Path(artifact) / "model.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable model description: {exc}") from exc
    if doc.get("format") != MODEL_FORMAT:
        raise ValueError(f"{path}: format {doc.get('format')!r}, expected {MODEL_FORMAT!r}")
    return doc


def load_model(artifact: str | os.PathLike) -> Any:
    """The fitted model of an artifact, after checking its hash."""
    meta = read_model_meta(artifact)
    path = Path(artifact) / "model.joblib"
    if not path.exists():
        raise FileNotFoundError(f"{path}: model file missing")
    sha = _sha256(path)
    if sha != meta["model_sha256"]:
        raise ValueError(f"{path}: sha256 {sha[:12]} does not match model.json "
                         f"({meta['model_sha256'][:12]}); the artifact was altered")
    import joblib

    return joblib.load(path)


def model_dirs() -> list[Path]:
    """Folders searched for model artifacts: ``$STEREOLASER_MODELS`` (paths
    separated by ``os.pathsep``), else ``./models`` if it exists."""
    env = os.environ.get(MODELS_ENV)
    dirs = [Path(p) for p in env.split(os.pathsep) if p] if env else [Path("models")]
    return [d for d in dirs if d.is_dir()]


def find_artifacts() -> list[Path]:
    out = []
    for d in model_dirs():
        for sub in sorted(d.iterdir()):
            if sub.is_dir() and sub.name.startswith("learned-") and (sub / "model.json").exists():
                out.append(sub)
    return out


def write_trainset(path: str | os.PathLike, arrays: dict[str, np.ndarray], attrs: dict) -> Path:
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = final.parent / f".staging-{final.name}-{uuid.uuid4().hex[:8]}"
    import zarr

    root = zarr.open_group(str(staging), mode="w")
    for name, value in arrays.items():
        root.create_array(name, data=np.asarray(value))
    root.attrs.update({"format": TRAINSET_FORMAT, **attrs})
    return replace_tree(staging, final)


def read_trainset(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    import zarr

    root = zarr.open_group(str(path), mode="r")
    if root.attrs.get("format") != TRAINSET_FORMAT:
        raise ValueError(f"{path}: not a {TRAINSET_FORMAT} training set")
    return {name: arr[...] for name, arr in root.arrays()}, dict(root.attrs)


def write_evaluation(folder: str | os.PathLike, rows: list[dict]) -> Path:
    """``<DIR>/evaluation.parquet`` (``model_eval`` schema), written whole."""
    import pyarrow.parquet as pq

    from schemas.tables import to_table
    from storage.atomic import atomic_file

    path = Path(folder) / "evaluation.parquet"
    with atomic_file(path) as tmp:
        pq.write_table(to_table("model_eval", rows), tmp, compression="zstd")
    return path
