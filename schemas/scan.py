"""``stereolaser.scan/1``: the manifest a rig writes beside its frames.

``parse_manifest`` turns the JSON object into a typed ``ScanManifest``; the
calibration is inline or, when absent, handed in by the caller (storage reads
``calibration_file``, this module never opens a file).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from schemas.calibration import StereoCalibration, is_integer
from schemas.errors import SchemaError

SCAN_FORMAT = "stereolaser.scan/1"
CAMERAS = ("left", "right")
#: Identifiers become folder names and hive partition values.
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


@dataclass(frozen=True)
class Encoder:
    pulses_per_rev: int
    direction: str  # "ccw" or "cw"

    def to_dict(self) -> dict:
        return {"pulses_per_rev": self.pulses_per_rev, "direction": self.direction}


@dataclass(frozen=True, eq=False)
class ScanManifest:
    """A recorded scan's description.

    ``window[camera]`` is the stored image's top-left corner on the full
    sensor (x, y) in px; ``calibration`` is always resolved.
    """

    part_id: str
    lot_id: str
    product: str
    rig_id: str
    captured_at: str
    encoder: Encoder
    frames: int
    window: dict[str, tuple[int, int]]
    calibration: StereoCalibration
    calibration_file: str | None = None
    extra: dict = field(default_factory=dict)

    def angle_rad(self, k: int) -> float:
        """Turntable angle of frame ``k`` (rad), signed by the encoder direction."""
        sign = 1.0 if self.encoder.direction == "ccw" else -1.0
        return sign * 2.0 * math.pi * k / self.encoder.pulses_per_rev

    def to_dict(self, inline_calibration: bool = True) -> dict:
        out = {
            "format": SCAN_FORMAT,
            "part_id": self.part_id,
            "lot_id": self.lot_id,
            "product": self.product,
            "rig_id": self.rig_id,
            "captured_at": self.captured_at,
            "encoder": self.encoder.to_dict(),
            "frames": self.frames,
            "window": {cam: list(self.window[cam]) for cam in CAMERAS},
        }
        if inline_calibration or not self.calibration_file:
            out["calibration"] = self.calibration.to_dict()
        else:
            out["calibration_file"] = self.calibration_file
        out.update(self.extra)
        return out


def _string(obj: dict, key: str, source: str, identifier: bool = False) -> str:
    if key not in obj:
        raise SchemaError(source, key, "missing")
    value = obj[key]
    if not isinstance(value, str) or not value:
        raise SchemaError(source, key, "expected a non-empty string")
    if identifier and not _ID.fullmatch(value):
        raise SchemaError(source, key, f"{value!r} may hold only letters, digits, '.', '_' "
                                       "and '-' (it names folders and partitions)")
    return value


def _count(value: Any, source: str, path: str, minimum: int = 1) -> int:
    if not is_integer(value) or value < minimum:
        raise SchemaError(source, path, f"expected an integer >= {minimum}, got {value!r}")
    return int(value)


def check_identifier(value: str, name: str) -> str:
    """``value`` if it can be a part, lot or product id (it names folders and
    partitions); ``SchemaError`` naming ``name`` otherwise."""
    return _string({name: value}, name, name, identifier=True)


def readable_ids(obj: Any) -> dict[str, str]:
    """The ``part_id`` and ``lot_id`` of a manifest that may be invalid
    elsewhere, where each is a valid identifier (left out otherwise): an
    error row stays in its own lot."""
    if not isinstance(obj, dict):
        return {}
    return {key: obj[key] for key in ("part_id", "lot_id")
            if isinstance(obj.get(key), str) and _ID.fullmatch(obj[key])}


def parse_manifest(obj: Any, source: str = "<scan.json>",
                   calibration: StereoCalibration | None = None) -> ScanManifest:
    """Validate a ``stereolaser.scan/1`` object.

    Parameters
    ----------
    obj:
        The decoded JSON object.
    source:
        Where it came from, for error messages.
    calibration:
        The calibration read from ``calibration_file`` by the caller, used
        when the manifest has no inline ``calibration``.
    """
    if not isinstance(obj, dict):
        raise SchemaError(source, "", "expected a JSON object")
    fmt = obj.get("format")
    if fmt != SCAN_FORMAT:
        raise SchemaError(source, "format", f"expected {SCAN_FORMAT!r}, got {fmt!r}")
    ids = {key: _string(obj, key, source, identifier=True)
           for key in ("part_id", "lot_id", "product")}
    rig_id = obj.get("rig_id", "unknown")
    captured_at = obj.get("captured_at", "")
    if not isinstance(rig_id, str) or not isinstance(captured_at, str):
        raise SchemaError(source, "rig_id" if not isinstance(rig_id, str) else "captured_at",
                          "expected a string")

    enc = obj.get("encoder")
    if not isinstance(enc, dict):
        raise SchemaError(source, "encoder", "missing or not an object")
    if "pulses_per_rev" not in enc:
        raise SchemaError(source, "encoder.pulses_per_rev", "missing")
    pulses = _count(enc["pulses_per_rev"], source, "encoder.pulses_per_rev")
    direction = enc.get("direction", "ccw")
    if direction not in ("ccw", "cw"):
        raise SchemaError(source, "encoder.direction", f"expected 'ccw' or 'cw', got {direction!r}")
    if "frames" not in obj:
        raise SchemaError(source, "frames", "missing")
    frames = _count(obj["frames"], source, "frames")
    if frames > pulses:
        raise SchemaError(source, "frames", f"{frames} frames exceed one revolution of "
                                            f"{pulses} pulses")

    window_obj = obj.get("window", {cam: [0, 0] for cam in CAMERAS})
    if not isinstance(window_obj, dict):
        raise SchemaError(source, "window", "expected an object with 'left' and 'right'")
    window = {}
    for cam in CAMERAS:
        corner = window_obj.get(cam, [0, 0])
        if (not isinstance(corner, (list, tuple)) or len(corner) != 2
                or not all(is_integer(v) and v >= 0 for v in corner)):
            raise SchemaError(source, f"window.{cam}", "expected [x, y] as two integers >= 0")
        window[cam] = (int(corner[0]), int(corner[1]))

    calib_file = obj.get("calibration_file")
    if calib_file is not None and (not isinstance(calib_file, str) or not calib_file):
        raise SchemaError(source, "calibration_file", "expected a non-empty string (a path)")
    if "calibration" in obj:
        calib = StereoCalibration.from_dict(obj["calibration"], f"{source}: calibration")
    elif calibration is not None:
        calib = calibration
    elif calib_file:
        raise SchemaError(source, "calibration_file", f"{calib_file!r} was not loaded")
    else:
        raise SchemaError(source, "calibration", "missing, and no calibration_file is given")

    known = {"format", "part_id", "lot_id", "product", "rig_id", "captured_at", "encoder",
             "frames", "window", "calibration", "calibration_file"}
    return ScanManifest(
        part_id=ids["part_id"], lot_id=ids["lot_id"], product=ids["product"], rig_id=rig_id,
        captured_at=captured_at, encoder=Encoder(pulses, direction), frames=frames,
        window=window, calibration=calib, calibration_file=calib_file,
        extra={k: v for k, v in obj.items() if k not in known},
    )


def check_window(manifest: ScanManifest, camera: str, shape: tuple[int, int],
                 source: str) -> None:
    """Refuse an image of ``shape`` (rows, cols) that does not fit on the
    sensor at its window corner."""
    x0, y0 = manifest.window[camera]
    width, height = manifest.calibration.image_size
    rows, cols = shape
    if x0 + cols > width or y0 + rows > height:
        raise SchemaError(source, f"window.{camera}",
                          f"a {cols}x{rows} image at ({x0}, {y0}) does not fit the "
                          f"{width}x{height} sensor")
