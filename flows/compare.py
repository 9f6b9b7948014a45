"""``stereolaser compare``: two detectors' results side by side.

Reads the committed rows of both detectors (``storage.tables``), compares
them per part and lot (``stages.lot.compare``) and writes the comparison as
Parquet under ``RESULTS/compare/<A>__<B>/``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stages.lot.compare import compare_lots, compare_parts
from stages.frame.detect.registry import get_detector
from storage.tables import (detectors_in, lots_of, read_committed, write_comparison)


def resolve_key(results: str | Path, name: str) -> str:
    """A detector key with results: the exact key, or a registered detector's
    current key, or the only key of that name with results."""
    present = detectors_in(results)
    if name in present:
        return name
    try:
        key = get_detector(name).key
    except KeyError:
        key = None
    if key in present:
        return key
    named = [k for k in present if k.split("-")[0] == name]
    if len(named) == 1:
        return named[0]
    have = ", ".join(present) or "none"
    raise KeyError(f"no results for detector {name!r} under {results} (results exist for: {have})")


@dataclass
class Comparison:
    a: str
    b: str
    parts: list[dict]
    lots: list[dict]
    folder: Path


def compare(results: str | Path, a: str, b: str, lot: str | None = None) -> Comparison:
    ka, kb = resolve_key(results, a), resolve_key(results, b)
    if ka == kb:
        raise ValueError(f"both detectors are {ka}: nothing to compare")
    lots = sorted(set(lots_of(results, ka)) | set(lots_of(results, kb)))
    if lot is not None:
        if lot not in lots:
            raise KeyError(f"no lot {lot!r} for {ka} or {kb} under {results}")
        lots = [lot]

    def rows(key: str, table: str) -> list[dict]:
        return [r for l in lots for r in read_committed(results, table, key, l).to_pylist()]

    parts = compare_parts(rows(ka, "parts"), rows(kb, "parts"), rows(ka, "defects"),
                          rows(kb, "defects"), holes_a=rows(ka, "holes"),
                          holes_b=rows(kb, "holes"))
    lot_rows = compare_lots(parts)
    folder = write_comparison(results, ka, kb, parts, lot_rows)
    return Comparison(ka, kb, parts, lot_rows, folder)
