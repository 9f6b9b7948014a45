"""Parquet datasets under ``RESULTS/tables/<table>/detector=<..>/lot_id=<..>/``.

One file per partition (``data.parquet``). A part's rows are upserted: the
partition is read, the part's old rows replaced, and the whole partition
written to a temporary file that is renamed over the old one, under an
exclusive lock so that two runs writing the same lot serialise instead of
losing rows. A reader therefore sees the partition before or after, never
half of it; an unchanged partition is not rewritten at all, so rerunning the
same inputs changes no byte.
"""
from __future__ import annotations

import fcntl
import math
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pyarrow as pa
import pyarrow.parquet as pq

from schemas.tables import (METADATA_KEY, PART_KEY, SCHEMAS, TABLE_VERSION, table_metadata,
                            to_table)
from storage.atomic import atomic_file

DATA_FILE = "data.parquet"


def partition_dir(results: str | os.PathLike, table: str, detector: str, lot_id: str) -> Path:
    return Path(results) / "tables" / table / f"detector={detector}" / f"lot_id={lot_id}"


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def read_partition(results: str | os.PathLike, table: str, detector: str,
                   lot_id: str) -> pa.Table:
    """A partition's rows (an empty table if there is none)."""
    path = partition_dir(results, table, detector, lot_id) / DATA_FILE
    if not path.exists():
        return to_table(table, [])
    got = pq.read_table(path)
    meta = (got.schema.metadata or {}).get(METADATA_KEY, b"").decode()
    prefix = f"stereolaser.tables.{table}/"
    if not meta.startswith(prefix):
        raise ValueError(f"{path}: not a stereolaser {table} table (metadata {meta!r})")
    version = meta[len(prefix):]
    if not version.isdigit() or int(version) > TABLE_VERSION:
        raise ValueError(f"{path}: {table} table version {version!r} is newer than this "
                         f"stereolaser reads ({TABLE_VERSION}); upgrade stereolaser")
    schema = SCHEMAS[table]
    # An older version lacks only extra columns: they read as null.
    for name in schema.names:
        if name not in got.column_names:
            got = got.append_column(name, pa.nulls(got.num_rows, schema.field(name).type))
    return got.select(schema.names).cast(schema.with_metadata(table_metadata(table)))


def read_committed(results: str | os.PathLike, table: str, detector: str,
                   lot_id: str) -> pa.Table:
    """A partition's rows that belong to the committed run of their part.

    A part's defect and hole rows are written before its parts row (the
    commit point); a run killed between them leaves rows whose ``run_key``
    no parts row has. Those are not results yet and are left out.
    """
    rows = read_partition(results, table, detector, lot_id)
    if table not in ("defects", "holes"):
        return rows
    parts = read_partition(results, "parts", detector, lot_id).to_pylist()
    committed = {(p["part_id"], p.get("run_key")) for p in parts}
    keep = [r for r in rows.to_pylist() if (r["part_id"], r.get("run_key")) in committed]
    return rows if len(keep) == rows.num_rows else to_table(table, keep)


def _write_atomic(path: Path, table: pa.Table) -> None:
    with atomic_file(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def upsert_part_rows(results: str | os.PathLike, table: str, detector: str, lot_id: str,
                     part_ids: list[str], rows: list[dict]) -> bool:
    """Replace the rows of ``part_ids`` in a partition by ``rows``.

    Returns whether the partition changed (False: nothing was written).
    """
    folder = partition_dir(results, table, detector, lot_id)
    with _locked(folder):
        old = read_partition(results, table, detector, lot_id)
        keep = [r for r in old.to_pylist() if r["part_id"] not in set(part_ids)]
        merged = sorted(keep + rows, key=_sort_key(table))
        new = to_table(table, merged)
        if _same(new, old):
            return False
        _write_atomic(folder / DATA_FILE, new)
        return True


def _same(a: pa.Table, b: pa.Table) -> bool:
    """Equal rows, NaN equal to NaN (``Table.equals`` says NaN != NaN)."""
    def norm(t: pa.Table) -> list:
        return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                 for k, v in row.items()} for row in t.to_pylist()]
    return a.schema.equals(b.schema) and norm(a) == norm(b)


def replace_partition(results: str | os.PathLike, table: str, detector: str, lot_id: str,
                      rows: list[dict]) -> bool:
    """Write a whole partition (e.g. a lot's summary row); False if unchanged."""
    folder = partition_dir(results, table, detector, lot_id)
    with _locked(folder):
        old = read_partition(results, table, detector, lot_id)
        new = to_table(table, sorted(rows, key=_sort_key(table)))
        if _same(new, old):
            return False
        _write_atomic(folder / DATA_FILE, new)
        return True


def _sort_key(table: str):
    id_col = {"defects": "defect_id", "holes": "hole_id"}.get(table)

    def key(row: dict):
        return tuple(str(row.get(k) or "") for k in PART_KEY) + ((row.get(id_col) or 0,)
                                                                 if id_col else ())
    return key


def read_table(results: str | os.PathLike, table: str) -> pa.Table:
    """Every partition of a table, concatenated (empty if none)."""
    root = Path(results) / "tables" / table
    parts = [read_partition(results, table, d.name.split("=", 1)[1], l.name.split("=", 1)[1])
             for d in sorted(root.glob("detector=*")) for l in sorted(d.glob("lot_id=*"))
             if (l / DATA_FILE).exists()]
    return pa.concat_tables(parts) if parts else to_table(table, [])


def detectors_in(results: str | os.PathLike) -> list[str]:
    """The detector keys that have a ``parts`` partition under ``results``."""
    root = Path(results) / "tables" / "parts"
    return sorted(d.name.split("=", 1)[1] for d in root.glob("detector=*") if d.is_dir())


def lots_of(results: str | os.PathLike, detector: str) -> list[str]:
    root = Path(results) / "tables" / "parts" / f"detector={detector}"
    return sorted(l.name.split("=", 1)[1] for l in root.glob("lot_id=*")
                  if (l / DATA_FILE).exists())


def comparison_dir(results: str | os.PathLike, a: str, b: str) -> Path:
    return Path(results) / "compare" / f"{a}__{b}"


def write_comparison(results: str | os.PathLike, a: str, b: str, parts: list[dict],
                     lots: list[dict]) -> Path:
    """``RESULTS/compare/<A>__<B>/{parts,lots}.parquet`` (each written whole,
    atomically; an unchanged file is left alone)."""
    folder = comparison_dir(results, a, b)
    with _locked(folder):
        for table, rows in (("compare_parts", parts), ("compare_lots", lots)):
            new = to_table(table, [{"detector_a": a, "detector_b": b, **r} for r in rows])
            path = folder / f"{table.split('_', 1)[1]}.parquet"
            if path.exists() and _same(new, pq.read_table(path).cast(new.schema)):
                continue
            _write_atomic(path, new)
    return folder
