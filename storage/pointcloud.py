"""Point clouds on disk: binary little-endian PLY that open3d, CloudCompare
and MeshLab read. Written to a temporary file beside the target and moved
into place with ``os.replace`` so a reader never sees half a file."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from storage.atomic import write_bytes_atomic


def write_ply(path: str | os.PathLike, points: np.ndarray,
              normals: np.ndarray | None = None) -> Path:
    """Write ``points`` (n, 3) mm, and optionally unit ``normals`` (n, 3), as
    a binary little-endian PLY of float32 vertices; return the path."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got shape {pts.shape} for {path}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != pts.shape:
            raise ValueError(f"normals shape {nrm.shape} != points shape {pts.shape} for {path}")
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    rec = np.empty(pts.shape[0], dtype=fields)
    rec["x"], rec["y"], rec["z"] = pts.T
    if normals is not None:
        rec["nx"], rec["ny"], rec["nz"] = nrm.T
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {pts.shape[0]}"]
    header += [f"property float {name}" for name, _ in fields]
    header += ["end_header"]
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    return write_bytes_atomic(target, ("\n".join(header) + "\n").encode("ascii") + rec.tobytes())
