"""``ingest``: scans wherever they are into a Zarr scan archive, resuming
where a previous run stopped.

Each scan is read, checked and checksummed frame by frame, written under the
archive's ``.staging`` and renamed into place when whole
(``storage.scans.archive``); a scan already there with the same manifest and
checksums is skipped, and a scan with any problem is reported and not
written. One ``ingest`` per archive at a time: it clears ``.staging`` when
it starts.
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

import zarr

from schemas.formats import ARCHIVE_CHECKSUM
from storage.errors import ScanError
from storage.scans.archive import (STAGING, _clear_staging, _publish, _Staged, _stored,
                                   open_archive)
from storage.scans.check import DEFAULT_THREADS, Problem, Progress, ScanReader, scan_frames
from storage.scans.open import open_scans

__all__ = ["IngestSummary", "ScanOutcome", "ingest"]

#: Guards the claims of one ``ingest`` call (which scan took which lot_id/part_id).
_CLAIMS_LOCK = threading.Lock()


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


def _json(obj: object) -> object:
    """``obj`` as it reads back from a zarr.json (lists, floats)."""
    return json.loads(json.dumps(obj))


def _ingest_one(reader: ScanReader, root: zarr.Group, archive: str, claims: dict,
                threads: int, progress: Progress | None) -> ScanOutcome:
    structure = reader.check_structure()
    try:
        manifest = reader.manifest
    except ScanError:
        return ScanOutcome(reader.source, "failed", problems=structure)
    key = (manifest.lot_id, manifest.part_id)
    with _CLAIMS_LOCK:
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
