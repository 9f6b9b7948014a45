"""``stereolaser.calibration/1`` (a stereo rig) and ``stereolaser.camera/1``
(one camera over a measurement plane): typed, validated, round-trippable.

Conventions are OpenCV's: pinhole ``K``, distortion ``k1 k2 p1 p2 [k3 [k4 k5
k6]]``, ``X_right = R @ X_left + T``; lengths in mm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.errors import SchemaError

CALIBRATION_FORMAT = "stereolaser.calibration/1"
CAMERA_FORMAT = "stereolaser.camera/1"

#: How far a rotation may be from orthonormal (max abs of R R^T - I).
ROTATION_TOLERANCE = 1e-6
#: How far a stated unit axis may be from length 1 before it is refused.
UNIT_TOLERANCE = 1e-3
_DIST_LENGTHS = (4, 5, 8)


def _require(obj: dict, key: str, source: str, path: str) -> Any:
    if not isinstance(obj, dict):
        raise SchemaError(source, path, "expected an object")
    if key not in obj:
        raise SchemaError(source, f"{path}.{key}" if path else key, "missing")
    return obj[key]


def _numbers_only(value: Any) -> bool:
    """JSON numbers (not booleans, not strings) in nested lists."""
    if isinstance(value, (list, tuple)):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _matrix(value: Any, shape: tuple[int, ...], source: str, path: str) -> np.ndarray:
    if not _numbers_only(value):
        raise SchemaError(source, path, f"expected numbers of shape {list(shape)}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SchemaError(source, path, f"expected numbers of shape {shape}") from None
    if arr.shape != shape:
        raise SchemaError(source, path, f"expected shape {list(shape)}, got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise SchemaError(source, path, "holds a non-finite number (NaN or infinity)")
    return arr


def _rotation(value: Any, source: str, path: str) -> np.ndarray:
    rot = _matrix(value, (3, 3), source, path)
    err = float(np.abs(rot @ rot.T - np.eye(3)).max())
    if err > ROTATION_TOLERANCE or np.linalg.det(rot) < 0:
        raise SchemaError(
            source, path,
            f"is not a rotation (|R R^T - I| = {err:.2e}, det = {np.linalg.det(rot):.6f})",
        )
    return rot


def _intrinsics(value: Any, source: str, path: str) -> np.ndarray:
    k = _matrix(value, (3, 3), source, path)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SchemaError(source, path, "focal lengths fx, fy must be positive")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0 or k[2, 0] != 0:
        raise SchemaError(source, path, "must be upper triangular with last row [0, 0, 1]")
    return k


def _distortion(value: Any, source: str, path: str) -> np.ndarray:
    if isinstance(value, (list, tuple)) and len(value) == 1 and isinstance(value[0], (list, tuple)):
        value = value[0]  # OpenCV writes distortion as one row: [[k1, k2, ...]]
    if not isinstance(value, (list, tuple)) or not _numbers_only(value) or \
            any(isinstance(v, (list, tuple)) for v in value):
        raise SchemaError(source, path, "expected a flat list of numbers")
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise SchemaError(source, path, "expected a list of numbers") from None
    if arr.size not in _DIST_LENGTHS:
        raise SchemaError(source, path, f"expected 4, 5 or 8 coefficients, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise SchemaError(source, path, "holds a non-finite number (NaN or infinity)")
    return arr


def is_integer(value: Any) -> bool:
    """A JSON integer: an int, or a float with no fraction (JSON Schema's rule)."""
    if isinstance(value, bool):
        return False
    return isinstance(value, int) or (isinstance(value, float) and value.is_integer())


def _image_size(value: Any, source: str, path: str) -> tuple[int, int]:
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or not all(is_integer(v) for v in value)):
        raise SchemaError(source, path, "expected [width, height] as two integers")
    if value[0] <= 0 or value[1] <= 0:
        raise SchemaError(source, path, "width and height must be positive")
    return int(value[0]), int(value[1])


def _unit(value: Any, source: str, path: str) -> np.ndarray:
    vec = _matrix(value, (3,), source, path)
    norm = float(np.linalg.norm(vec))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise SchemaError(source, path, f"must be a unit vector, its length is {norm:.6f}")
    return vec / norm


@dataclass(frozen=True, eq=False)
class Camera:
    """One camera's intrinsics: ``K`` (px) and distortion (OpenCV order)."""

    K: np.ndarray
    dist: np.ndarray

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.tolist()}


@dataclass(frozen=True, eq=False)
class Turntable:
    """The rotation axis in the left camera's frame (mm): ``origin`` on the
    axis in the table-top plane, ``axis`` the unit vector pointing up."""

    origin: np.ndarray
    axis: np.ndarray

    def to_dict(self) -> dict:
        return {"origin": self.origin.tolist(), "axis": self.axis.tolist()}


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A calibrated stereo rig with its turntable (``stereolaser.calibration/1``)."""

    image_size: tuple[int, int]
    left: Camera
    right: Camera
    R: np.ndarray
    T: np.ndarray
    turntable: Turntable
    reprojection_error_px: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))

    def to_dict(self) -> dict:
        out = {
            "format": CALIBRATION_FORMAT,
            "image_size": list(self.image_size),
            "left": self.left.to_dict(),
            "right": self.right.to_dict(),
            "R": self.R.tolist(),
            "T": self.T.tolist(),
            "turntable": self.turntable.to_dict(),
        }
        if self.reprojection_error_px is not None:
            out["reprojection_error_px"] = self.reprojection_error_px
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, obj: Any, source: str = "<calibration>") -> "StereoCalibration":
        if not isinstance(obj, dict):
            raise SchemaError(source, "", "expected a JSON object")
        fmt = obj.get("format", CALIBRATION_FORMAT)
        if fmt != CALIBRATION_FORMAT:
            raise SchemaError(source, "format", f"expected {CALIBRATION_FORMAT!r}, got {fmt!r}")
        size = _image_size(_require(obj, "image_size", source, ""), source, "image_size")
        cams = {}
        for side in ("left", "right"):
            cam = _require(obj, side, source, "")
            cams[side] = Camera(
                K=_intrinsics(_require(cam, "K", source, side), source, f"{side}.K"),
                dist=_distortion(_require(cam, "dist", source, side), source, f"{side}.dist"),
            )
        rot = _rotation(_require(obj, "R", source, ""), source, "R")
        trans = _matrix(_require(obj, "T", source, ""), (3,), source, "T")
        if np.linalg.norm(trans) <= 0:
            raise SchemaError(source, "T", "baseline is zero")
        table = _require(obj, "turntable", source, "")
        turntable = Turntable(
            origin=_matrix(_require(table, "origin", source, "turntable"), (3,), source,
                           "turntable.origin"),
            axis=_unit(_require(table, "axis", source, "turntable"), source, "turntable.axis"),
        )
        rms = obj.get("reprojection_error_px")
        if rms is not None:
            if (not isinstance(rms, (int, float)) or isinstance(rms, bool)
                    or not math.isfinite(rms) or rms < 0):
                raise SchemaError(source, "reprojection_error_px",
                                  "must be a finite non-negative number")
            rms = float(rms)
        known = {"format", "image_size", "left", "right", "R", "T", "turntable",
                 "reprojection_error_px"}
        return cls(size, cams["left"], cams["right"], rot, trans, turntable, rms,
                   {k: v for k, v in obj.items() if k not in known})


@dataclass(frozen=True, eq=False)
class PlaneCamera:
    """One camera over a measurement plane (``stereolaser.camera/1``):
    ``X_cam = R @ X_plane + t``, the plane being Z = 0 of its own frame."""

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def to_dict(self) -> dict:
        return {
            "format": CAMERA_FORMAT,
            "image_size": list(self.image_size),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "plane": {"R": self.R.tolist(), "t": self.t.tolist()},
        }

    @classmethod
    def from_dict(cls, obj: Any, source: str = "<camera>") -> "PlaneCamera":
        if not isinstance(obj, dict):
            raise SchemaError(source, "", "expected a JSON object")
        fmt = obj.get("format", CAMERA_FORMAT)
        if fmt != CAMERA_FORMAT:
            raise SchemaError(source, "format", f"expected {CAMERA_FORMAT!r}, got {fmt!r}")
        plane = _require(obj, "plane", source, "")
        return cls(
            image_size=_image_size(_require(obj, "image_size", source, ""), source, "image_size"),
            K=_intrinsics(_require(obj, "K", source, ""), source, "K"),
            dist=_distortion(_require(obj, "dist", source, ""), source, "dist"),
            R=_rotation(_require(plane, "R", source, "plane"), source, "plane.R"),
            t=_matrix(_require(plane, "t", source, "plane"), (3,), source, "plane.t"),
        )
