"""What a scan reader is, and how a scan is checked.

``ScanReader`` is the one interface over recorded scans, wherever their
frames live (``folder.ScanFolder``, ``archive.ArchivedScan``); ``_Reader`` is
what both share. ``scan_frames`` reads every frame and reports the unreadable
ones and those whose size or bit depth differs from their camera's;
``check_frames`` does the same from headers only. ``Problem`` is one thing
wrong, naming the file; ``frame_checksum`` is how a frame's samples are
checksummed.
"""
from __future__ import annotations

import zlib
from collections import Counter
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Callable, Protocol

import google_crc32c
import numpy as np

from schemas.errors import SchemaError
from schemas.formats import FRAME_CHECKSUM
from schemas.scan import CAMERAS, ScanManifest, check_window
from storage.errors import FrameError, ScanError

#: Threads reading one scan's frames (decoders release the GIL).
DEFAULT_THREADS = 4

Consumer = Callable[[str, int, np.ndarray], None]
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a scan; ``camera``/``frame`` are None for the scan
    (or camera) as a whole, and ``path`` is the file to look at."""

    source: str
    camera: str | None
    frame: int | None
    path: str
    message: str

    def __str__(self) -> str:
        if self.frame is not None:
            return f"{self.path}: frame {self.frame} ({self.camera}): {self.message}"
        if self.camera is not None:
            return f"{self.path} ({self.camera}): {self.message}"
        return f"{self.path}: {self.message}"

    @classmethod
    def from_error(cls, exc: FrameError | ScanError) -> "Problem":
        if isinstance(exc, FrameError):
            return cls(exc.scan, exc.camera, exc.frame, exc.path, exc.message)
        return cls(exc.scan, None, None, exc.path, exc.message)


class ScanReader(Protocol):
    """What every scan reader gives (``folder.ScanFolder``,
    ``archive.ArchivedScan``); ``frame_headers`` is each available frame's
    (shape, dtype) by camera without a pixel decoded, and the frames whose
    header cannot be read."""

    source: str

    @property
    def manifest(self) -> ScanManifest: ...
    @property
    def frames(self) -> list[int]: ...
    def read(self, camera: str, k: int) -> np.ndarray: ...
    def read_checked(self, camera: str, k: int) -> tuple[np.ndarray, int, str]: ...
    @property
    def checksum(self) -> str: ...
    def frame_path(self, camera: str, k: int) -> str: ...
    def available(self, camera: str) -> list[int]: ...
    def check_structure(self) -> list[Problem]: ...
    def frame_headers(self, threads: int = DEFAULT_THREADS
                      ) -> tuple[dict[str, dict[int, tuple]], list[Problem]]: ...
    def problems(self, threads: int = DEFAULT_THREADS) -> list[Problem]: ...
    def fingerprint(self) -> str: ...


def frame_checksum(image: np.ndarray, algorithm: str = FRAME_CHECKSUM) -> int:
    """The checksum of a frame's samples as little-endian bytes (the
    archive's order): ``"crc32c"`` (hardware CRC-32C) or ``"crc32"`` (zlib,
    what ``stereolaser.archive/1`` recorded)."""
    data = np.ascontiguousarray(image, dtype=image.dtype.newbyteorder("<"))
    if algorithm == "crc32c":
        return int(google_crc32c.value(data.reshape(-1).view(np.uint8)))
    if algorithm == "crc32":
        return zlib.crc32(data)
    raise ValueError(f"unknown frame checksum {algorithm!r} (crc32c or crc32)")


def _runs(indices: list[int]) -> list[tuple[int, int]]:
    """Sorted indices as (first, last) runs of consecutive values."""
    runs: list[tuple[int, int]] = []
    for k in indices:
        if runs and k == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], k)
        else:
            runs.append((k, k))
    return runs


def _describe(shape: tuple[int, ...], dtype: np.dtype) -> str:
    return f"{shape[1]}x{shape[0]} px {8 * np.dtype(dtype).itemsize}-bit"


def _consistency(reader: ScanReader, seen: dict[str, dict[int, tuple]]) -> list[Problem]:
    """Frames whose size or bit depth differs from their camera's (or the
    other camera's) usual one, and usual sizes that do not fit the sensor."""
    manifest, problems, usual = reader.manifest, [], {}
    for cam in CAMERAS:
        if not seen[cam]:
            continue
        order = sorted(seen[cam])
        ref, count = Counter(seen[cam][k] for k in order).most_common(1)[0]
        usual[cam] = (ref, next(k for k in order if seen[cam][k] == ref))
        for k in order:
            if seen[cam][k] != ref:
                problems.append(Problem(
                    reader.source, cam, k, reader.frame_path(cam, k),
                    f"{_describe(*seen[cam][k])}, while the other {count} {cam} frames are "
                    f"{_describe(*ref)}"))
        first = usual[cam][1]
        try:
            check_window(manifest, cam, ref[0], reader.frame_path(cam, first))
        except SchemaError as exc:
            problems.append(Problem(reader.source, cam, first, reader.frame_path(cam, first),
                                    f"{exc.field}: {exc.message} (all {count} {cam} frames)"))
    if len(usual) == 2 and usual["left"][0] != usual["right"][0]:
        k = usual["right"][1]
        problems.append(Problem(reader.source, "right", k, reader.frame_path("right", k),
                                f"right frames are {_describe(*usual['right'][0])}, left "
                                f"frames {_describe(*usual['left'][0])}"))
    return problems


def scan_frames(reader: ScanReader, consume: Consumer | None = None,
                threads: int = DEFAULT_THREADS, progress: Progress | None = None
                ) -> list[Problem]:
    """Read every available frame of both cameras in parallel.

    Parameters
    ----------
    reader:
        The scan.
    consume:
        Called as ``consume(camera, k, image)`` for each frame read (from worker
        threads); an exception it raises stops the scan and propagates.
    threads:
        Frames read at once.
    progress:
        Called as ``progress(source, frames_done, frames_total)``.

    Returns
    -------
    list[Problem]
        Unreadable frames, then frames differing in size or bit depth, then
        sizes that do not fit the sensor at their window.
    """
    jobs = [(cam, k) for cam in CAMERAS for k in reader.available(cam)]
    seen: dict[str, dict[int, tuple]] = {cam: {} for cam in CAMERAS}
    failed: list[Problem] = []

    def one(cam: str, k: int) -> tuple:
        image = reader.read(cam, k)
        if consume is not None:
            consume(cam, k, image)
        return image.shape, image.dtype

    with ThreadPoolExecutor(max(1, threads)) as pool:
        futures = {pool.submit(one, cam, k): (cam, k) for cam, k in jobs}
        for done, future in enumerate(as_completed(futures), 1):
            cam, k = futures[future]
            try:
                seen[cam][k] = future.result()
            except FrameError as exc:
                failed.append(Problem.from_error(exc))
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            if progress is not None:
                progress(reader.source, done, len(jobs))
    failed.sort(key=lambda p: (CAMERAS.index(p.camera), p.frame))
    return failed + _consistency(reader, seen)


@dataclass(frozen=True)
class FrameCheck:
    """What ``check_frames`` found: ``problems`` (validate's, for what a
    header shows), and each camera's usual frame shape (rows, cols) and
    sample type."""

    problems: list[Problem]
    sizes: dict[str, tuple[tuple[int, int], np.dtype]]

    def describe(self, camera: str) -> str:
        return _describe(*self.sizes[camera])


def check_frames(reader: ScanReader, threads: int = DEFAULT_THREADS) -> FrameCheck:
    """The checks of ``stereolaser validate`` that need no pixel decoded:
    the structure (manifest, names, missing and extra frames), then each
    frame's size and bit depth from its header (an archive's from its
    arrays) against its camera's usual ones and the sensor, with the same
    messages. Processing reads and verifies the pixels itself."""
    structure = reader.check_structure()
    try:
        reader.manifest
    except ScanError:
        return FrameCheck(structure, {})
    seen, failed = reader.frame_headers(threads)
    sizes = {cam: Counter(seen[cam].values()).most_common(1)[0][0]
             for cam in CAMERAS if seen[cam]}
    return FrameCheck(structure + failed + _consistency(reader, seen), sizes)


def _schema_error(scan: str, path: str, exc: SchemaError) -> ScanError:
    where = exc.source[len(path):].lstrip(": ") if exc.source.startswith(path) else ""
    field = ": ".join(part for part in (where, exc.field) if part)
    return ScanError(scan, f"{field}: {exc.message}" if field else exc.message, path)


class _Reader:
    """What both readers share: frame range checks and ``problems``."""

    source: str

    @property
    def frames(self) -> list[int]:
        return list(range(self.manifest.frames))  # type: ignore[attr-defined]

    def _check_index(self, camera: str, k: int) -> None:
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        n = self.manifest.frames  # type: ignore[attr-defined]
        if not 0 <= k < n:
            raise FrameError(self.source, camera, k, self.frame_path(camera, k),  # type: ignore
                             f"no such frame: the scan has {n} frames (0..{n - 1})")

    def ids(self) -> dict[str, str]:
        """``part_id`` and ``lot_id`` as far as they can be read, even from a
        manifest that is invalid elsewhere (empty where nothing is readable)."""
        return {}

    @property
    def checksum(self) -> str:
        """The frame checksum ``read_checked`` gives (``frame_checksum``)."""
        return FRAME_CHECKSUM

    def read_checked(self, camera: str, k: int) -> tuple[np.ndarray, int, str]:
        """Frame ``k`` of ``camera``, its checksum and the checksum's name:
        a frame whose reader verified it against a recorded checksum gives
        that one, else it is computed here, once."""
        image = self.read(camera, k)  # type: ignore[attr-defined]
        return image, frame_checksum(image), FRAME_CHECKSUM

    def problems(self, threads: int = DEFAULT_THREADS) -> list[Problem]:
        """Every problem found reading every frame header and pixel block; a
        problem with the manifest stops there (nothing else can be judged)."""
        structure = self.check_structure()  # type: ignore[attr-defined]
        try:
            self.manifest  # type: ignore[attr-defined]
        except ScanError:
            return structure
        return structure + scan_frames(self, threads=threads)  # type: ignore[arg-type]
