"""What a reader of RESULTS sees, for tests that compare runs byte for byte."""
from __future__ import annotations

from pathlib import Path


def result_files(results: Path) -> dict[str, bytes]:
    """Every table and map file under ``results`` by relative path (hidden
    staging, temporary and lock files left out)."""
    return {str(p.relative_to(results)): p.read_bytes()
            for sub in ("tables", "maps") for p in sorted((results / sub).rglob("*"))
            if p.is_file() and not p.name.startswith(".")}
