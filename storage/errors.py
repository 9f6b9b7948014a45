"""Errors raised by ``storage``, each naming the scan, the frame and the file."""
from __future__ import annotations


class ImageError(ValueError):
    """One image file cannot be used: unreadable, truncated, colour or empty.

    Parameters
    ----------
    path:
        The image file.
    message:
        What is wrong, in words.
    """

    def __init__(self, path: str, message: str):
        self.path = str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}")


class FrameError(Exception):
    """One frame of one scan cannot be read.

    Parameters
    ----------
    scan:
        The scan folder, or the scan inside an archive (``ARCHIVE/lot/part``).
    camera:
        ``"left"`` or ``"right"``.
    frame:
        The frame index.
    path:
        The file (image, or Zarr chunk) holding the frame.
    message:
        What is wrong, in words.
    """

    def __init__(self, scan: str, camera: str, frame: int, path: str, message: str):
        self.scan = str(scan)
        self.camera = camera
        self.frame = int(frame)
        self.path = str(path)
        self.message = message
        super().__init__(f"{self.path}: frame {self.frame} ({camera}): {message}")


class ScanError(Exception):
    """A scan as a whole cannot be used: bad manifest, missing camera folder,
    nothing found at a path.

    Parameters
    ----------
    scan:
        The scan folder, archive or path concerned.
    message:
        What is wrong, in words.
    path:
        The file at fault (``scan.json``, a calibration file), when there is one;
        defaults to ``scan``.
    """

    def __init__(self, scan: str, message: str, path: str | None = None):
        self.scan = str(scan)
        self.path = str(path) if path is not None else self.scan
        self.message = message
        super().__init__(f"{self.path}: {message}")


class DamagedArchive(ScanError):
    """A Zarr archive whose root ``zarr.json`` cannot be read (cut short or
    garbled): none of its scans can be found."""
