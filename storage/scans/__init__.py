"""Recorded scans, wherever their frames live: one reader interface over them.

``check``
    ``ScanReader``, the interface; ``Problem``; ``scan_frames`` and
    ``check_frames``, which find what is wrong with a scan's frames; the
    frame checksum.
``folder``
    ``ScanFolder`` reads a rig's ``<scan_dir>`` (``scan.json``, ``left/``,
    ``right/``); ``ScanFolderWriter`` writes one whole; ``read_truth`` reads a
    simulated scan's ground truth.
``archive``
    The Zarr scan archive: ``ArchivedScan`` reads one scan of it,
    ``archived_scans`` lists its complete scans, ``open_archive`` opens or
    creates it.
``open``
    ``open_scans``: the readers for every scan under a path.
``ingest``
    ``ingest``: scans under any paths into an archive, resuming. It sits
    above ``open`` (it opens its inputs), which sits above ``archive``.

The names below are the package's public face; code inside the repository
imports from the module that defines a name.
"""
from storage.scans.archive import (ARCHIVE_FORMAT, STAGING, ArchivedScan, archived_scans,
                                   damaged_archive, is_archive, open_archive)
from storage.scans.check import (DEFAULT_THREADS, FrameCheck, Problem, Progress, ScanReader,
                                 check_frames, frame_checksum, scan_frames)
from storage.scans.folder import ScanFolder, ScanFolderWriter, load_manifest, read_truth
from storage.scans.ingest import IngestSummary, ScanOutcome, ingest
from storage.scans.open import MAX_DEPTH, open_scans

__all__ = ["ARCHIVE_FORMAT", "DEFAULT_THREADS", "MAX_DEPTH", "STAGING", "ArchivedScan",
           "FrameCheck", "IngestSummary", "Problem", "Progress", "ScanFolder",
           "ScanFolderWriter", "ScanOutcome", "ScanReader", "archived_scans", "check_frames",
           "damaged_archive", "frame_checksum", "ingest", "is_archive", "load_manifest",
           "open_archive", "open_scans", "read_truth", "scan_frames"]
