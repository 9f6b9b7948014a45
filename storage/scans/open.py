"""Opening a path as scans: a scan folder, a Zarr scan archive (or one lot
or scan of it), or a folder holding any of them; a URL names an archive.
"""
from __future__ import annotations

import os

from schemas.scan import CAMERAS
from storage.errors import DamagedArchive, ScanError
from storage.scans.archive import (_is_url, _norm, archived_scans, damaged_archive,
                                   is_archive)
from storage.scans.check import ScanReader
from storage.scans.folder import ScanFolder

#: How deep ``open_scans`` looks for scan folders below the path it is given.
MAX_DEPTH = 8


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
