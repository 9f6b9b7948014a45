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

from schemas.tables import METADATA_KEY, PART_KEY, SCHEMAS, table_metadata, to_table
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
    if not meta.startswith(f"stereolaser.tables.{table}/"):
        raise ValueError(f"{path}: not a stereolaser {table} table (metadata {meta!r})")
    return got.cast(SCHEMAS[table].with_metadata(table_metadata(table)))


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
