"""HTML reports: ``RESULTS/reports/report.html`` (all lots) or
``RESULTS/reports/report-<lot_id>.html``, written atomically and only when
their content changed."""
from __future__ import annotations

import os
from pathlib import Path

from storage.atomic import write_bytes_atomic


def report_path(results: str | os.PathLike, lot_id: str | None = None) -> Path:
    name = "report.html" if lot_id is None else f"report-{lot_id}.html"
    return Path(results) / "reports" / name


def write_report(path: Path, html: str) -> Path:
    blob = html.encode("utf-8")
    if path.exists() and path.read_bytes() == blob:
        return path
    return write_bytes_atomic(path, blob)


def read_map_png(path: Path) -> bytes | None:
    """A defect map's PNG bytes, or None if it is not there."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        return None
