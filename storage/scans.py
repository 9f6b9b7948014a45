"""One reader interface over recorded scans, wherever their frames live.

``ScanFolder`` reads a rig's ``<scan_dir>`` (``scan.json``, ``left/``,
``right/``); ``ArchivedScan`` reads one scan of a Zarr scan archive. Both give
``manifest``, ``source``, ``frames``, ``read``, ``frame_path``, ``available``,
``check_structure`` and ``problems``; ``open_scans`` finds them under a path.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import zlib
from collections import Counter
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Callable, Protocol

import google_crc32c
import numpy as np
import zarr

from schemas.calibration import StereoCalibration
from schemas.formats import ARCHIVE_FORMAT, ARCHIVE_FORMATS_READ, FRAME_CHECKSUM
from schemas.errors import SchemaError
from schemas.scan import CAMERAS, ScanManifest, check_window, parse_manifest, readable_ids
from storage.errors import DamagedArchive, FrameError, ImageError, ScanError
from storage.chunks import FrameChunks
from storage.fs import Root
from storage.images import FRAME_DTYPES, frame_header, read_image

#: Folder inside an archive where scans are built before they are renamed in.
STAGING = ".staging"
#: Threads reading one scan's frames (decoders release the GIL).
DEFAULT_THREADS = 4
#: How deep ``open_scans`` looks for scan folders below the path it is given.
MAX_DEPTH = 8
_FRAME_FILE = re.compile(r"^(\d{6,})\.(png|tif|tiff)$", re.IGNORECASE)
_IMAGE_SUFFIXES = (".png", ".tif", ".tiff")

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
    seen: dict[str, dict[int, tuple]] = {cam: {} for cam in CAMERAS}
    failed: list[Problem] = []
    if isinstance(reader, ArchivedScan):
        for cam in CAMERAS:
            array = reader._array(cam)
            if array is not None and array.ndim == 3:
                seen[cam] = dict.fromkeys(reader.available(cam), (array.shape[1:], array.dtype))
    else:
        def one(cam: str, k: int) -> None:
            try:
                seen[cam][k] = frame_header(reader.frame_path(cam, k))
            except ImageError as exc:
                failed.append(Problem(reader.source, cam, k, exc.path, exc.message))

        with ThreadPoolExecutor(max(1, threads)) as pool:
            list(pool.map(lambda job: one(*job),
                          [(cam, k) for cam in CAMERAS for k in reader.available(cam)]))
        failed.sort(key=lambda p: (CAMERAS.index(p.camera), p.frame))
    sizes = {cam: Counter(seen[cam].values()).most_common(1)[0][0]
             for cam in CAMERAS if seen[cam]}
    return FrameCheck(structure + failed + _consistency(reader, seen), sizes)


def _read_json(path: str, scan: str, what: str) -> object:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise ScanError(scan, f"{what} not found", path) from None
    except OSError as exc:
        raise ScanError(scan, f"cannot read {what}: {exc.strerror or exc}", path) from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScanError(scan, f"{what} is not valid JSON: {exc}", path) from exc


def _schema_error(scan: str, path: str, exc: SchemaError) -> ScanError:
    where = exc.source[len(path):].lstrip(": ") if exc.source.startswith(path) else ""
    field = ": ".join(part for part in (where, exc.field) if part)
    return ScanError(scan, f"{field}: {exc.message}" if field else exc.message, path)


def load_manifest(scan_dir: str | os.PathLike) -> ScanManifest:
    """Parse ``<scan_dir>/scan.json``, reading ``calibration_file`` (relative to
    ``scan_dir``) when the calibration is not inline.

    Raises
    ------
    ScanError
        Naming ``scan.json`` or the calibration file, and what is wrong.
    """
    scan_dir = os.path.normpath(os.fspath(scan_dir))
    path = os.path.join(scan_dir, "scan.json")
    obj = _read_json(path, scan_dir, "scan.json")
    calibration = None
    if isinstance(obj, dict) and "calibration" not in obj and obj.get("calibration_file"):
        name = obj["calibration_file"]
        if not isinstance(name, str):
            raise ScanError(scan_dir, "calibration_file: expected a path string", path)
        cal_path = os.path.normpath(os.path.join(scan_dir, name))
        cal_obj = _read_json(cal_path, scan_dir, f"calibration_file {name!r}")
        try:
            calibration = StereoCalibration.from_dict(cal_obj, cal_path)
        except SchemaError as exc:
            raise _schema_error(scan_dir, cal_path, exc) from exc
    try:
        return parse_manifest(obj, path, calibration)
    except SchemaError as exc:
        raise _schema_error(scan_dir, path, exc) from exc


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


class ScanFolder(_Reader):
    """A rig's scan folder: ``scan.json``, ``left/%06d.png|.tif|.tiff``, ``right/...``.

    The manifest is read on first use (a bad one raises ``ScanError`` then, so
    a folder can always be opened and its problems listed); the frame listing
    is taken once.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = os.path.normpath(os.fspath(path))
        self.source = self.path
        self._manifest: ScanManifest | None = None
        self._listing: dict[str, tuple[dict[int, list[str]], list[str]] | None] | None = None

    def __repr__(self) -> str:
        return f"ScanFolder({self.path!r})"

    @property
    def manifest(self) -> ScanManifest:
        if self._manifest is None:
            self._manifest = load_manifest(self.path)
        return self._manifest

    def ids(self) -> dict[str, str]:
        try:
            return {"part_id": self.manifest.part_id, "lot_id": self.manifest.lot_id}
        except ScanError:
            pass
        try:
            return readable_ids(_read_json(os.path.join(self.path, "scan.json"), self.path,
                                           "scan.json"))
        except ScanError:
            return {}

    def _files(self, camera: str) -> tuple[dict[int, list[str]], list[str]] | None:
        """Frame files by index and misnamed image files, or None without a folder."""
        if self._listing is None:
            listing = {}
            for cam in CAMERAS:
                try:
                    names = sorted(os.listdir(os.path.join(self.path, cam)))
                except (FileNotFoundError, NotADirectoryError):
                    listing[cam] = None
                    continue
                files: dict[int, list[str]] = {}
                misnamed = []
                for name in names:
                    match = _FRAME_FILE.match(name)
                    if match and match.group(1) == f"{int(match.group(1)):06d}":
                        files.setdefault(int(match.group(1)), []).append(name)
                    elif name.lower().endswith(_IMAGE_SUFFIXES) and not name.startswith("."):
                        misnamed.append(name)
                listing[cam] = (files, misnamed)
            self._listing = listing
        return self._listing[camera]

    def frame_path(self, camera: str, k: int) -> str:
        """The file holding frame ``k`` (the expected ``%06d.png`` if none does)."""
        entry = self._files(camera)
        if entry is not None and k in entry[0]:
            return os.path.join(self.path, camera, entry[0][k][0])
        return os.path.join(self.path, camera, f"{k:06d}.png")

    def available(self, camera: str) -> list[int]:
        entry = self._files(camera)
        return [] if entry is None else sorted(k for k in entry[0] if k < self.manifest.frames)

    def fingerprint(self) -> str:
        """What the scan is, cheaply: a hash of ``scan.json`` (and its
        calibration file) and every frame file's name, size and mtime. A
        rerun that finds the same fingerprint has the same inputs; a frame
        rewritten in place changes its mtime and so the fingerprint."""
        h = hashlib.sha256()
        names = ["scan.json"]
        cal = self.manifest.calibration_file
        if cal:
            names.append(cal)
        for name in names:
            with open(os.path.join(self.path, name), "rb") as fh:
                h.update(name.encode() + b"\0" + fh.read() + b"\0")
        for cam in CAMERAS:
            entry = self._files(cam)
            for k, files in sorted((entry[0] if entry else {}).items()):
                for name in files:
                    st = os.stat(os.path.join(self.path, cam, name))
                    h.update(f"{cam}/{name}:{st.st_size}:{st.st_mtime_ns}\n".encode())
        return h.hexdigest()

    def read(self, camera: str, k: int) -> np.ndarray:
        """Frame ``k`` of ``camera`` as a 2D uint8/uint16 array; ``FrameError``
        names the file when it is missing or cannot be used."""
        self._check_index(camera, k)
        path = self.frame_path(camera, k)
        try:
            return read_image(path)
        except ImageError as exc:
            raise FrameError(self.source, camera, k, path, exc.message) from exc

    def check_structure(self) -> list[Problem]:
        """Manifest, camera folders, missing, extra and misnamed frame files
        (no image is opened)."""
        try:
            n = self.manifest.frames
        except ScanError as exc:
            return [Problem.from_error(exc)]
        problems = []
        for cam in CAMERAS:
            folder = os.path.join(self.path, cam)
            entry = self._files(cam)
            if entry is None:
                problems.append(Problem(self.source, cam, None, folder, "missing camera folder"))
                continue
            files, misnamed = entry
            problems += [Problem(self.source, cam, None, os.path.join(folder, name),
                                 "image file not named as a frame (%06d.png, .tif or .tiff)")
                         for name in misnamed]
            problems += [Problem(self.source, cam, k, os.path.join(folder, names[0]),
                                 f"{len(names)} files for one frame: {', '.join(names)}")
                         for k, names in sorted(files.items()) if len(names) > 1]
            for first, last in _runs([k for k in range(n) if k not in files]):
                what = ("missing file" if first == last else
                        f"missing files for frames {first} to {last} ({last - first + 1} frames)")
                problems.append(Problem(self.source, cam, first, self.frame_path(cam, first), what))
            for first, last in _runs(sorted(k for k in files if k >= n)):
                what = "extra frame" if first == last else f"extra frames {first} to {last}"
                problems.append(Problem(self.source, cam, first, self.frame_path(cam, first),
                                        f"{what}: the manifest has {n} frames (0..{n - 1})"))
        return problems


class ArchivedScan(_Reader):
    """One complete scan of a Zarr scan archive, at ``ARCHIVE/<lot_id>/<part_id>``.

    Every frame read is checked against the checksum recorded at ingest
    (``checksum``).
    """

    def __init__(self, archive: str | os.PathLike, lot_id: str, part_id: str,
                 group: zarr.Group | None = None, damage: str | None = None):
        self.damage = damage  # why its zarr.json cannot be read, if it cannot
        self.archive = _norm(archive)
        self.lot_id, self.part_id = lot_id, part_id
        self.source = _join(self.archive, lot_id, part_id)
        self._root = Root(self.archive)
        self._group = group
        self._manifest: ScanManifest | None = None
        self._arrays: dict[str, zarr.Array] = {}
        self._chunks: dict[str, FrameChunks | None] = {}
        self._attrs: dict | None = None

    def __getstate__(self) -> dict:
        # Open Zarr nodes stay in the process that opened them.
        return {**self.__dict__, "_group": None, "_arrays": {}, "_chunks": {}}

    def __repr__(self) -> str:
        return f"ArchivedScan({self.archive!r}, {self.lot_id!r}, {self.part_id!r})"

    def ids(self) -> dict[str, str]:
        return {"part_id": self.part_id, "lot_id": self.lot_id}

    @property
    def group(self) -> zarr.Group:
        if self.damage is not None:
            raise ScanError(self.source, self.damage, _join(self.source, "zarr.json"))
        if self._group is None:
            try:
                self._group = zarr.open_group(
                    self._root.zarr_store(self.lot_id, self.part_id, read_only=True), mode="r")
            except Exception as exc:  # zarr raises several types for a bad node
                raise ScanError(self.source, f"cannot open scan group: {exc}",
                                _join(self.source, "zarr.json")) from exc
        return self._group

    @property
    def attrs(self) -> dict:
        if self._attrs is None:
            self._attrs = self.group.attrs.asdict()
        return self._attrs

    @property
    def manifest(self) -> ScanManifest:
        if self._manifest is None:
            path = _join(self.source, "zarr.json")
            try:
                self._manifest = parse_manifest(self.attrs.get("manifest"), path)
            except SchemaError as exc:
                raise _schema_error(self.source, path, exc) from exc
        return self._manifest

    def fingerprint(self) -> str:
        """What the scan is: a hash of its manifest and the checksum of every
        frame recorded at ingest (no pixel is read)."""
        doc = {"manifest": self.attrs.get("manifest"), "checksums": self.attrs.get("checksums")}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def frame_path(self, camera: str, k: int) -> str:
        """The chunk file holding frame ``k`` of ``camera``."""
        return _join(self.source, camera, "c", str(k), "0", "0")

    def _array(self, camera: str) -> zarr.Array | None:
        if camera not in self._arrays:
            try:
                node = self.group[camera]
            except KeyError:
                return None
            self._arrays[camera] = node
        return self._arrays[camera]

    def available(self, camera: str) -> list[int]:
        return self.frames if self._array(camera) is not None else []

    @property
    def checksum(self) -> str:
        """The scan's recorded frame checksum: named in its attributes, else
        that of its archive's version (``stereolaser.archive/1``: crc32)."""
        return str(self.attrs.get("checksum") or "crc32")

    def read(self, camera: str, k: int) -> np.ndarray:
        """Frame ``k`` of ``camera``; ``FrameError`` names the chunk when it is
        missing, cannot be decoded or fails its checksum."""
        return self.read_checked(camera, k)[0]

    def read_checked(self, camera: str, k: int) -> tuple[np.ndarray, int, str]:
        """``read``, and the recorded checksum the frame was verified
        against (and its name): the frame's one checksum computation."""
        self._check_index(camera, k)
        path = self.frame_path(camera, k)
        array = self._array(camera)
        if array is None:
            raise FrameError(self.source, camera, k, path, f"no {camera!r} array in the scan")
        if camera not in self._chunks:
            self._chunks[camera] = FrameChunks.for_array(
                self._root, (self.lot_id, self.part_id, camera), array)
        chunks = self._chunks[camera]
        if chunks is not None:
            # The chunk's object read and decoded here (see storage.chunks).
            try:
                image = chunks.read(k)
            except Exception as exc:  # codecs raise several types for a bad chunk
                raise FrameError(self.source, camera, k, path,
                                 f"unreadable chunk: {exc}") from exc
            if image is None:
                raise FrameError(self.source, camera, k, path, "chunk file missing")
        else:
            # A missing chunk reads as the fill value, which fails its
            # checksum; only then is the chunk's existence asked (one
            # request fewer per frame in an object store).
            try:
                image = array[k]
            except Exception as exc:  # codecs raise several types for a bad chunk
                self._raise_if_missing(camera, k, path)
                raise FrameError(self.source, camera, k, path,
                                 f"unreadable chunk: {exc}") from exc
        try:
            expected = int(self.attrs["checksums"][camera][k])
        except (KeyError, IndexError, TypeError, ValueError):
            raise FrameError(self.source, camera, k, path, "no checksum recorded") from None
        algorithm = self.checksum
        try:
            actual = frame_checksum(image, algorithm)
        except ValueError as exc:
            raise FrameError(self.source, camera, k, path, str(exc)) from None
        if actual != expected:
            self._raise_if_missing(camera, k, path)
            raise FrameError(self.source, camera, k, path,
                             f"checksum mismatch ({algorithm} {actual:08x}, recorded "
                             f"{expected:08x})")
        return image, expected, algorithm

    def _raise_if_missing(self, camera: str, k: int, path: str) -> None:
        if not self._root.exists(self.lot_id, self.part_id, camera, "c", str(k), "0", "0"):
            raise FrameError(self.source, camera, k, path, "chunk file missing")

    def check_structure(self) -> list[Problem]:
        """Manifest, completeness, and each camera array's shape, type and checksums."""
        try:
            n = self.manifest.frames
            attrs = self.attrs
        except ScanError as exc:
            return [Problem.from_error(exc)]
        meta = _join(self.source, "zarr.json")
        problems = []
        if attrs.get("complete") is not True:
            problems.append(Problem(self.source, None, None, meta, "scan is not complete"))
        for cam in CAMERAS:
            array = self._array(cam)
            where = _join(self.source, cam)
            sums = (attrs.get("checksums") or {}).get(cam)
            if array is None:
                problems.append(Problem(self.source, cam, None, where, f"no {cam!r} array"))
            elif array.ndim != 3 or array.shape[0] != n or array.dtype not in FRAME_DTYPES:
                problems.append(Problem(self.source, cam, None, where,
                                        f"array is {array.shape} {array.dtype}; expected "
                                        f"({n}, rows, cols) uint8 or uint16"))
            if not isinstance(sums, list) or len(sums) != n:
                problems.append(Problem(self.source, cam, None, meta,
                                        f"checksums.{cam}: expected {n} checksums"))
        return problems


def _is_url(path: str | os.PathLike) -> bool:
    return "://" in os.fspath(path)


def _norm(path: str | os.PathLike) -> str:
    path = os.fspath(path)
    return path.rstrip("/") if _is_url(path) else os.path.normpath(path)


def _join(base: str, *parts: str) -> str:
    return "/".join((base,) + parts) if _is_url(base) else os.path.join(base, *parts)


#: What a ``zarr.json`` that is not valid JSON is called in a problem.
DAMAGED_JSON = "zarr.json is damaged: not valid JSON (cut short or garbled)"


def _group_meta(root: Root, *parts: str) -> tuple[dict | None, str | None]:
    """A Zarr group's attributes read from its ``zarr.json``, and what is
    wrong with that file if it is there but cannot be read as JSON: (None,
    None) where there is no ``zarr.json`` or it is another kind of node."""
    blob = root.read_bytes(*parts, "zarr.json")
    if blob is None:
        return None, None
    try:
        meta = json.loads(blob)
    except ValueError:  # also UnicodeDecodeError
        return None, DAMAGED_JSON
    if not isinstance(meta, dict):
        return None, "zarr.json is damaged: not a JSON object"
    if meta.get("node_type") != "group":
        return None, None
    attrs = meta.get("attributes")
    return (attrs if isinstance(attrs, dict) else {}), None


def _group_attrs(root: Root, *parts: str) -> dict | None:
    """A Zarr group's attributes read from its ``zarr.json`` (None if it is
    not a readable group)."""
    return _group_meta(root, *parts)[0]


def damaged_archive(path: str | os.PathLike) -> str | None:
    """Why the ``zarr.json`` at the root of ``path`` cannot be read (cut
    short or garbled), or None if it is absent or reads."""
    try:
        return _group_meta(Root(path))[1]
    except Exception:  # an unreachable location is no damaged archive
        return None


def is_archive(path: str | os.PathLike) -> bool:
    """Whether ``path`` (a folder or an fsspec URL) is the root group of a
    stereolaser Zarr scan archive."""
    try:
        attrs = _group_attrs(Root(path))
    except Exception:  # an unreachable location is no archive
        return False
    return attrs is not None and attrs.get("format") in ARCHIVE_FORMATS_READ


def archived_scans(archive: str | os.PathLike) -> list[ArchivedScan]:
    """Every complete scan of an archive (half-written or staged ones are not scans)."""
    archive = _norm(archive)
    root = Root(archive)
    scans = []
    for lot in root.children():
        if lot.startswith(".") or lot == "zarr.json":
            continue
        for part in root.children(lot):
            attrs, damage = _group_meta(root, lot, part)
            if damage is not None:  # renamed in whole, damaged since: an invalid scan
                scans.append(ArchivedScan(archive, lot, part, damage=damage))
            elif attrs is not None and attrs.get("complete") is True:
                scans.append(ArchivedScan(archive, lot, part))
    return scans


def _discover(path: str, depth: int) -> list[ScanReader]:
    if os.path.isfile(os.path.join(path, "scan.json")):
        return [ScanFolder(path)]
    if is_archive(path):
        return list(archived_scans(path))
    zarr_node = os.path.isfile(os.path.join(path, "zarr.json"))
    damage = damaged_archive(path) if zarr_node else None
    if damage is not None:
        raise DamagedArchive(path, damage, os.path.join(path, "zarr.json"))
    if not zarr_node and any(os.path.isdir(os.path.join(path, cam)) for cam in CAMERAS):
        return [ScanFolder(path)]  # frames without scan.json: an invalid scan, not nothing
    if depth >= MAX_DEPTH:
        return []
    found: list[ScanReader] = []
    for entry in sorted(os.scandir(path), key=lambda e: e.name):
        if entry.is_dir() and not entry.name.startswith("."):
            found += _discover(entry.path, depth + 1)
    return found


def open_scans(path: str | os.PathLike) -> list[ScanReader]:
    """Readers for every scan at ``path``.

    Parameters
    ----------
    path:
        A scan folder (or its ``scan.json``), a Zarr scan archive (all its
        complete scans; or one lot ``ARCHIVE/<lot_id>``, or one scan
        ``ARCHIVE/<lot_id>/<part_id>``), or a folder holding scan folders or
        archives, at any depth up to ``MAX_DEPTH``.

    Raises
    ------
    ScanError
        ``path`` does not exist or holds no scan; ``DamagedArchive`` where
        the root ``zarr.json`` of an archive under it cannot be read.
    """
    if _is_url(path):
        return _open_remote(_norm(path))
    path = os.path.normpath(os.fspath(path))
    if os.path.isfile(path) and os.path.basename(path) == "scan.json":
        path = os.path.dirname(path) or "."
    if not os.path.isdir(path):
        raise ScanError(path, "no such scan folder or archive")
    found = []
    for archive in (os.path.dirname(path), os.path.dirname(os.path.dirname(path))):
        if not found and is_archive(archive):  # a lot or a scan inside an archive
            found = [s for s in archived_scans(archive)
                     if s.source == path or s.source.startswith(path + os.sep)]
    if not found:
        found = _discover(path, 0)
    if not found:
        what = ("the archive holds no complete scan" if is_archive(path) else
                "no scan found (expected a scan folder with scan.json, a stereolaser Zarr "
                "archive, or a folder holding scan folders)")
        raise ScanError(path, what)
    return found


def _open_remote(url: str) -> list[ScanReader]:
    """Readers for an archive, a lot of it or one scan of it, at an fsspec URL
    (scan folders are the rig's local output and are read from disk)."""
    found: list[ScanReader] = []
    base = url
    for _ in range(3):
        if is_archive(base):
            found = [s for s in archived_scans(base)
                     if s.source == url or s.source.startswith(url + "/")]
            break
        base = base.rsplit("/", 1)[0]
        if "://" not in base or base.endswith(":/"):
            break
    if not found:
        what = ("the archive holds no complete scan" if is_archive(url) else
                "no stereolaser Zarr scan archive at this URL")
        raise ScanError(url, what)
    return found
