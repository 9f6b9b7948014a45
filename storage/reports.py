"""HTML reports: ``RESULTS/reports/report.html`` (all lots) or
``RESULTS/reports/report-<lot_id>.html``, written atomically and only when
their content changed."""
from __future__ import annotations

import os
from pathlib import Path

from storage.fs import Root, as_root

Results = str | os.PathLike | Root


def _report_parts(lot_id: str | None) -> tuple[str, str]:
    return ("reports", "report.html" if lot_id is None else f"report-{lot_id}.html")


def report_path(results: Results, lot_id: str | None = None) -> Path | str:
    return as_root(results).show(*_report_parts(lot_id))


def write_report(results: Results, lot_id: str | None, html: str) -> Path | str:
    """Write the report atomically; an identical file is left alone."""
    root = as_root(results)
    root.write_if_changed(_report_parts(lot_id), html.encode("utf-8"))
    return root.show(*_report_parts(lot_id))
