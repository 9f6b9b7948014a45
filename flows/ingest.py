"""``stereolaser ingest``: image folders -> Zarr scan archive.

Route: folders -> readers -> frames read, checksummed and written in parallel
-> each scan renamed into the archive when whole (``storage.scans.ingest.ingest``).
"""
from __future__ import annotations

import os

from storage.scans.check import DEFAULT_THREADS, Progress
from storage.scans.ingest import IngestSummary, ingest


def run_ingest(scan_dirs: list[str | os.PathLike], archive: str | os.PathLike,
               workers: int = 2, progress: Progress | None = None,
               threads: int = DEFAULT_THREADS) -> IngestSummary:
    """Ingest ``scan_dirs`` into ``archive``; see ``storage.scans.ingest.ingest``.

    Returns the summary (``written``, ``skipped``, ``failed``, ``messages``);
    raises ``storage.errors.ScanError`` only when ``archive`` cannot be used.
    """
    return ingest(scan_dirs, archive, workers=workers, progress=progress, threads=threads)
