"""``stereolaser validate``: check scans without processing them.

Route: path -> readers (``storage.scans.open.open_scans``) -> every problem of each
scan (``reader.problems``) -> one ``ScanReport`` per scan.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from storage.errors import ScanError
from storage.scans.check import DEFAULT_THREADS, Problem, ScanReader
from storage.scans.open import open_scans


@dataclass
class ScanReport:
    """One scan's verdict: valid when ``problems`` is empty.

    ``part_id``, ``lot_id`` and ``frames`` are None when the manifest cannot
    be read (its problem is then in ``problems``).
    """

    source: str
    part_id: str | None
    lot_id: str | None
    frames: int | None
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def check_scan(reader: ScanReader, threads: int = DEFAULT_THREADS) -> ScanReport:
    """Read every frame of one scan and report what is wrong with it."""
    problems = reader.problems(threads=threads)
    try:
        manifest = reader.manifest
    except ScanError:
        return ScanReport(reader.source, None, None, None, problems)
    return ScanReport(reader.source, manifest.part_id, manifest.lot_id, manifest.frames,
                      problems)


def validate(paths: list[str | os.PathLike],
             threads: int = DEFAULT_THREADS) -> list[ScanReport]:
    """Check every scan found under ``paths`` (scan folders, archives, folders
    holding either).

    A path holding no scan (or not existing) becomes a report with that
    problem; nothing is raised for a bad scan.
    """
    reports = []
    for path in paths:
        try:
            readers = open_scans(path)
        except ScanError as exc:
            reports.append(ScanReport(os.fspath(path), None, None, None,
                                      [Problem.from_error(exc)]))
            continue
        reports += [check_scan(reader, threads) for reader in readers]
    return reports
