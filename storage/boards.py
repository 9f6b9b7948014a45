"""Board image folders and calibration files on disk.

A board folder holds one image per view (PNG, TIFF, JPEG, BMP). Views of
the two cameras are paired by a key: the file name without its suffix and
without the camera's name, so ``left/007.png`` pairs with ``right/007.png``
and ``left07.jpg`` with ``right07.jpg`` (both in one folder).

Calibration files (``stereolaser.calibration/1``, ``stereolaser.camera/1``)
are written atomically: a temporary file beside the target, then a rename.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np

from schemas.calibration import PlaneCamera, StereoCalibration
from schemas.errors import SchemaError
from storage.atomic import write_bytes_atomic
from storage.errors import ImageError
from storage.images import write_image

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")


class BoardFolderError(ValueError):
    """A board image folder cannot be used: missing, not a folder, empty.

    Parameters
    ----------
    path:
        The folder.
    message:
        What is wrong, in words.
    """

    def __init__(self, path: str, message: str):
        self.path = str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}")


def _key(name: str, side: str | None) -> str:
    stem = Path(name).stem
    if side:
        stem = re.sub(re.escape(side), "", stem, flags=re.IGNORECASE)
    return stem.strip("_-. ") or Path(name).stem


def list_board_images(folder: str | os.PathLike, side: str | None = None) -> dict[str, Path]:
    """The board images of a folder, by view key, in name order.

    Parameters
    ----------
    folder:
        The folder (not searched recursively).
    side:
        ``"left"`` or ``"right"``: when some file names contain this word
        (any case), only those are taken and the word is left out of the key;
        otherwise every image is taken.

    Raises
    ------
    BoardFolderError
        The folder is missing, not a folder, or holds no images (of that side).
    """
    path = Path(folder)
    if not path.exists():
        raise BoardFolderError(str(path), "no such folder")
    if not path.is_dir():
        raise BoardFolderError(str(path), "not a folder")
    files = sorted(p for p in path.iterdir()
                   if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith("."))
    if side:
        named = [p for p in files if side.lower() in p.name.lower()]
        if named:
            files = named
    if not files:
        what = f" ({side} camera)" if side else ""
        raise BoardFolderError(str(path), f"holds no board images{what} "
                                          f"({', '.join(IMAGE_SUFFIXES)})")
    out: dict[str, Path] = {}
    for p in files:
        key = _key(p.name, side if side and side.lower() in p.name.lower() else None)
        if key in out:
            raise BoardFolderError(str(path), f"two images for view {key!r}: {out[key].name} and "
                                              f"{p.name}")
        out[key] = p
    return out


def read_board_image(path: str | os.PathLike) -> np.ndarray:
    """Read one board image as a single-channel array (colour is converted).

    Returns
    -------
    numpy.ndarray
        2D uint8 or uint16 (rows, cols), px.

    Raises
    ------
    ImageError
        The file is missing, empty or cannot be decoded.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageError(path, "no such file")
    if os.path.getsize(path) == 0:
        raise ImageError(path, "empty file (0 bytes)")
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(path, "cannot be decoded as an image")
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    elif image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3:
        image = image[:, :, 0]
    if image.dtype not in (np.uint8, np.uint16):
        raise ImageError(path, f"sample type {image.dtype}; expected 8- or 16-bit")
    return image


def write_board_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write one (simulated) board image atomically, creating its folder."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_image(path, image)


def write_overlay_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write a colour (rows, cols, 3) uint8 BGR picture as a PNG atomically,
    creating its folder: a drawing for people to look at, not a frame."""
    path = os.fspath(path)
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ImageError(path, f"an overlay is (rows, cols, 3) uint8, got {image.shape} {image.dtype}")
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise ImageError(path, "png encoding failed")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, encoded.tobytes())


def write_json(path: str | os.PathLike, obj: dict) -> None:
    """Write a JSON document atomically (temporary file beside it, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(obj, indent=2, allow_nan=False) + "\n"
    write_bytes_atomic(path, text.encode("utf-8"))


def write_calibration(path: str | os.PathLike, calibration: StereoCalibration) -> None:
    """Write a ``stereolaser.calibration/1`` file atomically."""
    write_json(path, calibration.to_dict())


def write_plane_camera(path: str | os.PathLike, camera: PlaneCamera) -> None:
    """Write a ``stereolaser.camera/1`` file atomically."""
    write_json(path, camera.to_dict())


def _read_json(path: str | os.PathLike) -> object:
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except OSError as exc:
        raise SchemaError(path, "", f"cannot read: {exc.strerror or exc}") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SchemaError(path, "", f"not valid JSON: {exc}") from exc


def read_calibration(path: str | os.PathLike) -> StereoCalibration:
    """Read a ``stereolaser.calibration/1`` file.

    Raises
    ------
    SchemaError
        Unreadable, not JSON, or not a valid calibration; names the file.
    """
    return StereoCalibration.from_dict(_read_json(path), source=os.fspath(path))


def read_plane_camera(path: str | os.PathLike) -> PlaneCamera:
    """Read a ``stereolaser.camera/1`` file.

    Raises
    ------
    SchemaError
        Unreadable, not JSON, or not a valid camera file; names the file.
    """
    return PlaneCamera.from_dict(_read_json(path), source=os.fspath(path))
