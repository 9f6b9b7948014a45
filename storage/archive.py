"""The Zarr v3 scan archive (``stereolaser.archive/2``) and ``ingest`` into it.

Layout::

    ARCHIVE/                     group, attrs {"format": "stereolaser.archive/2"}
      <lot_id>/<part_id>/        group per scan, attrs manifest, checksums, checksum,
        left   (frames, H, W)      source, complete (written last)
        right  (frames, H, W)    uint8 or uint16, one zstd chunk per frame

``schemas.formats`` says what each version means; an archive of version 1
is read, and scans added to it keep its checksum (crc32).
      .staging/<uuid>/           scans being written; renamed into place when done

A scan is built under ``.staging`` and renamed into place, so a reader never
sees a half-written one. One ``ingest`` per archive at a time: it clears
``.staging`` when it starts.
"""
from __future__ import annotations

import json
import os
import shutil
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from schemas.formats import ARCHIVE_CHECKSUM, ARCHIVE_FORMATS_READ
from storage.atomic import replace_tree
from storage.errors import DamagedArchive, ScanError
from storage.scans import (ARCHIVE_FORMAT, DEFAULT_THREADS, STAGING, Problem, Progress,
                           ScanReader, damaged_archive, frame_checksum, open_scans,
                           scan_frames)

__all__ = ["ARCHIVE_FORMAT", "IngestSummary", "ScanOutcome", "ingest", "open_archive"]

#: zstd level. On thesis frames (2 x 3008 x 480 px, 8-bit; benchmarks/frames.py
#: measures all of these in one run) level 1 stores 5 % more bytes than 3 and
#: encodes several times faster; lz4 and blosc save only 5-30 % of the raw
#: bytes (the sensor noise does not compress), and raw doubles the archive.
ZSTD_LEVEL = 1
_LOT_LOCK = threading.Lock()


@dataclass(frozen=True)
class ScanOutcome:
    """What ``ingest`` did with one scan: ``status`` is "written", "skipped"
    (already in the archive with the same checksums) or "failed"."""

    source: str
    status: str
    location: str | None = None
    problems: list[Problem] = field(default_factory=list)

    def __str__(self) -> str:
        if self.status == "failed":
            return f"failed: {self.source}: " + "; ".join(str(p) for p in self.problems)
        return f"{self.status}: {self.source} -> {self.location}"


@dataclass
class IngestSummary:
    """The outcome of every scan handed to ``ingest``, in order, and the
    leftover staging entries it removed."""

    archive: str
    outcomes: list[ScanOutcome]
    cleaned: list[str] = field(default_factory=list)

    def _count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def written(self) -> int:
        return self._count("written")

    @property
    def skipped(self) -> int:
        return self._count("skipped")

    @property
    def failed(self) -> int:
        return self._count("failed")

    @property
    def messages(self) -> list[str]:
        return [str(o) for o in self.outcomes]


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


def _json(obj: object) -> object:
    """``obj`` as it reads back from a zarr.json (lists, floats)."""
    return json.loads(json.dumps(obj))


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


def _ingest_one(reader: ScanReader, root: zarr.Group, archive: str, claims: dict,
                threads: int, progress: Progress | None) -> ScanOutcome:
    structure = reader.check_structure()
    try:
        manifest = reader.manifest
    except ScanError:
        return ScanOutcome(reader.source, "failed", problems=structure)
    key = (manifest.lot_id, manifest.part_id)
    with _LOT_LOCK:
        other = claims.setdefault(key, reader.source)
    if other != reader.source:
        return ScanOutcome(reader.source, "failed", problems=[Problem(
            reader.source, None, None, reader.source,
            f"lot_id/part_id {key[0]}/{key[1]} is also the scan {other}")])
    if structure:  # report every problem, write nothing
        return ScanOutcome(reader.source, "failed",
                           problems=structure + scan_frames(reader, threads=threads))
    dest = os.path.join(archive, *key)
    meta = _json(manifest.to_dict(inline_calibration=True))
    checksum = ARCHIVE_CHECKSUM[root.attrs["format"]]
    stored = _stored(dest)
    if stored is not None:
        sums = _Staged(None, manifest.frames, str(stored.get("checksum") or "crc32"))
        problems = scan_frames(reader, sums.add, threads, progress)
        if problems:
            return ScanOutcome(reader.source, "failed", problems=problems)
        if stored.get("checksums") == sums.sums and stored.get("manifest") == meta:
            return ScanOutcome(reader.source, "skipped", dest)
    staging = os.path.join(archive, STAGING, uuid.uuid4().hex)
    os.makedirs(staging)
    try:
        staged = _Staged(staging, manifest.frames, checksum)
        problems = scan_frames(reader, staged.add, threads, progress)
        if problems:
            return ScanOutcome(reader.source, "failed", problems=problems)
        staged.group.attrs.update({"manifest": meta, "checksums": staged.sums,
                                   "checksum": checksum,
                                   "source": os.path.abspath(reader.source)})
        staged.group.attrs["complete"] = True  # last: its presence means the rest is there
        return ScanOutcome(reader.source, "written",
                           _publish(root, archive, staging, *key))
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def ingest(scan_dirs: Iterable[str | os.PathLike], archive_path: str | os.PathLike,
           workers: int = 2, progress: Progress | None = None,
           threads: int = DEFAULT_THREADS) -> IngestSummary:
    """Convert scans into the archive, resuming where a previous run stopped.

    Parameters
    ----------
    scan_dirs:
        Scan folders, folders holding scan folders, or other archives (see
        ``open_scans``).
    archive_path:
        The archive; created if absent.
    workers:
        Scans converted at once.
    progress:
        Called as ``progress(source, frames_done, frames_total)`` from worker
        threads.
    threads:
        Frames of one scan read, compressed and written at once.

    Returns
    -------
    IngestSummary
        A scan already complete in the archive with the same manifest and
        checksums is skipped; a scan with any problem is failed and not
        written, and the others proceed.

    Raises
    ------
    ScanError
        ``archive_path`` is not an archive and cannot become one.
    """
    archive = os.path.normpath(os.fspath(archive_path))
    root = open_archive(archive)
    cleaned = _clear_staging(archive)
    items: list[ScanReader | ScanOutcome] = []
    sources: set[str] = set()
    for path in scan_dirs:
        try:
            found = open_scans(path)
        except ScanError as exc:
            items.append(ScanOutcome(str(path), "failed", problems=[Problem.from_error(exc)]))
            continue
        items += [r for r in found if r.source not in sources]  # named twice: once
        sources.update(r.source for r in found)
    claims: dict = {}

    def run(item: ScanReader | ScanOutcome) -> ScanOutcome:
        if isinstance(item, ScanOutcome):
            return item
        try:
            return _ingest_one(item, root, archive, claims, threads, progress)
        except (OSError, ValueError, RuntimeError) as exc:  # disk full, codec failure
            return ScanOutcome(item.source, "failed", problems=[Problem(
                item.source, None, None, item.source, f"could not be written: {exc}")])

    with ThreadPoolExecutor(max(1, workers)) as pool:
        outcomes = list(pool.map(run, items))
    return IngestSummary(archive, outcomes, cleaned)
