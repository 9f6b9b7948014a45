"""The Zarr v3 scan archive (``stereolaser.archive/2``): reading a scan of
it, finding its scans, and writing one into it.

Layout::

    ARCHIVE/                     group, attrs {"format": "stereolaser.archive/2"}
      <lot_id>/<part_id>/        group per scan, attrs manifest, checksums, checksum,
        left   (frames, H, W)      source, complete (written last)
        right  (frames, H, W)    uint8 or uint16, one zstd chunk per frame
      .staging/<uuid>/           scans being written; renamed into place when done

``schemas.formats`` says what each version means; an archive of version 1
is read, and scans added to it keep its checksum (crc32).

A scan is built under ``.staging`` and renamed into place, so a reader never
sees a half-written one (``storage.scans.ingest`` drives it).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
import uuid

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from schemas.errors import SchemaError
from schemas.formats import ARCHIVE_FORMAT, ARCHIVE_FORMATS_READ
from schemas.scan import CAMERAS, ScanManifest, parse_manifest
from storage.atomic import replace_tree
from storage.chunks import FrameChunks
from storage.errors import DamagedArchive, FrameError, ScanError
from storage.fs import Root
from storage.images import FRAME_DTYPES
from storage.scans.check import (DEFAULT_THREADS, Problem, _Reader, _schema_error,
                                 frame_checksum)

__all__ = ["ARCHIVE_FORMAT", "DAMAGED_JSON", "STAGING", "ZSTD_LEVEL", "ArchivedScan",
           "archived_scans", "damaged_archive", "is_archive", "open_archive"]

#: Folder inside an archive where scans are built before they are renamed in.
STAGING = ".staging"

#: zstd level: the lowest. A frame is mostly sensor noise, which no codec
#: or level compresses much, so a higher level buys few bytes for a much
#: slower ingest, while zstd at any level still keeps the archive well under
#: the raw frames (benchmarks/frames.py compares the codecs and levels).
ZSTD_LEVEL = 1
#: Held while a lot's group is made, as scans of one lot are published at once.
_LOT_LOCK = threading.Lock()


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

    def frame_headers(self, threads: int = DEFAULT_THREADS
                      ) -> tuple[dict[str, dict[int, tuple]], list[Problem]]:
        """Each available frame's (shape, dtype) as its camera's array
        declares it (no chunk is read; ``threads`` is unused)."""
        seen: dict[str, dict[int, tuple]] = {cam: {} for cam in CAMERAS}
        for cam in CAMERAS:
            array = self._array(cam)
            if array is not None and array.ndim == 3:
                seen[cam] = dict.fromkeys(self.available(cam), (array.shape[1:], array.dtype))
        return seen, []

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


def open_archive(path: str | os.PathLike, create: bool = True) -> zarr.Group:
    """The archive's root group, created when ``create`` and absent.

    Raises
    ------
    ScanError
        ``path`` is something else (another Zarr group, a non-empty folder).
    """
    path = os.path.normpath(os.fspath(path))
    if os.path.isfile(os.path.join(path, "zarr.json")):
        damage = damaged_archive(path)
        if damage is not None:
            raise DamagedArchive(path, damage, os.path.join(path, "zarr.json"))
        try:
            root = zarr.open_group(path, mode="r+")
        except Exception as exc:  # zarr raises several types for a bad node
            raise ScanError(path, f"not a readable Zarr group: {exc}",
                            os.path.join(path, "zarr.json")) from exc
        if root.attrs.get("format") not in ARCHIVE_FORMATS_READ:
            raise ScanError(path, f"not a stereolaser archive (format "
                                  f"{root.attrs.get('format')!r}, expected one of "
                                  f"{', '.join(map(repr, ARCHIVE_FORMATS_READ))})")
        return root
    if not create:
        raise ScanError(path, "no archive here")
    if os.path.exists(path) and (not os.path.isdir(path) or os.listdir(path)):
        raise ScanError(path, "exists and is not a Zarr archive; refusing to write into it")
    return zarr.open_group(path, mode="w-", attributes={"format": ARCHIVE_FORMAT})


def _clear_staging(archive: str) -> list[str]:
    staging = os.path.join(archive, STAGING)
    if not os.path.isdir(staging):
        return []
    left = sorted(os.listdir(staging))
    shutil.rmtree(staging)
    return left


def _stored(dest: str) -> dict | None:
    """The attributes of a complete scan at ``dest``, else None."""
    if not os.path.isfile(os.path.join(dest, "zarr.json")):
        return None
    try:
        attrs = zarr.open_group(dest, mode="r").attrs.asdict()
    except Exception:  # an unreadable node is overwritten like an incomplete one
        return None
    return attrs if attrs.get("complete") is True else None


class _Staged:
    """A scan being built under ``.staging``: arrays made on the first frame
    of each camera, frames written and checksummed as they are read."""

    def __init__(self, path: str | None, frames: int, checksum: str):
        self.group = zarr.open_group(path, mode="w") if path else None
        self.frames = frames
        self.checksum = checksum
        self.arrays: dict[str, zarr.Array] = {}
        self.sums: dict[str, list[int | None]] = {"left": [None] * frames,
                                                   "right": [None] * frames}
        self._lock = threading.Lock()

    def add(self, camera: str, k: int, image: np.ndarray) -> None:
        self.sums[camera][k] = frame_checksum(image, self.checksum)
        if self.group is None:
            return
        with self._lock:
            if camera not in self.arrays:
                self.arrays[camera] = self.group.create_array(
                    camera, shape=(self.frames, *image.shape), dtype=image.dtype,
                    chunks=(1, *image.shape), compressors=ZstdCodec(level=ZSTD_LEVEL),
                    fill_value=0, dimension_names=("frame", "row", "col"),
                    config={"write_empty_chunks": True})
        array = self.arrays[camera]
        # A frame of another size is reported by scan_frames; it cannot be stored.
        if array.shape[1:] == image.shape and array.dtype == image.dtype:
            array[k] = image


def _publish(root: zarr.Group, archive: str, staging: str, lot_id: str, part_id: str) -> str:
    with _LOT_LOCK:
        root.require_group(lot_id)
    dest = os.path.join(archive, lot_id, part_id)
    # An older scan goes aside into the staging area, which ingest cleans.
    replace_tree(staging, dest, os.path.join(archive, STAGING, f"{uuid.uuid4().hex}.old"))
    return dest
