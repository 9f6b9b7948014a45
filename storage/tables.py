"""Parquet datasets under ``RESULTS/tables/<table>/detector=<..>/lot_id=<..>/``.

One file per partition (``data.parquet``). A part's rows are upserted: the
partition is read, the part's old rows replaced, and the whole partition
written to a temporary file that is renamed over the old one, under an
exclusive lock so that two runs writing the same lot serialise instead of
losing rows. A reader therefore sees the partition before or after, never
half of it; an unchanged partition is not rewritten at all, so rerunning the
same inputs changes no byte.

A partition always has its file, with the table's whole file schema even
when it has no row (a lot without defects), so that readers that take the
schema from the files find every column in every file. The files hold no
partition column (``schemas.tables``); the locks live under
``RESULTS/locks/``, outside the datasets, where no glob over a table meets
them.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from schemas.tables import (METADATA_KEY, PART_KEY, PARTITION_COLUMNS, PARTITIONED, SCHEMAS,
                            TABLE_VERSION, file_schema, table_metadata, to_table)
from storage.fs import Root, as_root

DATA_FILE = "data.parquet"
#: Where the partitions' locks live, outside ``tables/``.
LOCKS = "locks"

Results = str | os.PathLike | Root


def _partition(table: str, detector: str, lot_id: str) -> tuple[str, ...]:
    return ("tables", table, f"detector={detector}", f"lot_id={lot_id}")


def _lock_name(folder: tuple[str, ...]) -> tuple[str, ...]:
    return (LOCKS,) + folder


def partition_dir(results: Results, table: str, detector: str, lot_id: str) -> Path | str:
    return as_root(results).show(*_partition(table, detector, lot_id))


def read_partition(results: Results, table: str, detector: str,
                   lot_id: str) -> pa.Table:
    """A partition's rows (an empty table if there is none)."""
    root = as_root(results)
    parts = _partition(table, detector, lot_id) + (DATA_FILE,)
    path = root.show(*parts)
    blob = root.read_bytes(*parts)
    if blob is None:
        return to_table(table, [])
    got = parquet_table(blob)
    meta = (got.schema.metadata or {}).get(METADATA_KEY, b"").decode()
    prefix = f"stereolaser.tables.{table}/"
    if not meta.startswith(prefix):
        raise ValueError(f"{path}: not a stereolaser {table} table (metadata {meta!r})")
    version = meta[len(prefix):]
    if not version.isdigit() or int(version) > TABLE_VERSION:
        raise ValueError(f"{path}: {table} table version {version!r} is newer than this "
                         f"stereolaser reads ({TABLE_VERSION}); upgrade stereolaser")
    schema = SCHEMAS[table]
    if table in PARTITIONED:
        # The path's values, as strings (version 2 files held them too).
        values = dict(zip(PARTITION_COLUMNS, (detector, lot_id)))
        got = got.drop_columns([c for c in PARTITION_COLUMNS if c in got.column_names])
        for name, value in values.items():
            got = got.append_column(name, pa.array([value] * got.num_rows, pa.string()))
    # An older version lacks only extra columns: they read as null.
    for name in schema.names:
        if name not in got.column_names:
            got = got.append_column(name, pa.nulls(got.num_rows, schema.field(name).type))
    return got.select(schema.names).cast(schema.with_metadata(table_metadata(table)))


def read_committed(results: Results, table: str, detector: str,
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


def parquet_table(blob: bytes) -> pa.Table:
    """A Parquet file's table from its bytes.

    Arrow reads from a buffer it owns, a copy: neither a Python file object
    nor a view of the Python bytes. Arrow reads a file on its own IO threads
    (pre-buffering) and frees a buffer on whichever thread drops it last;
    either, on a Python object, takes the GIL from an Arrow thread, and one
    doing so while the interpreter exits is killed there, which aborts the
    process (``terminate called without an active exception``, exit 134)
    after the command has done its work.
    """
    owned = pa.allocate_buffer(len(blob))
    memoryview(owned).cast("B")[:] = blob
    return pq.read_table(pa.BufferReader(owned))


def _parquet_bytes(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def _write_partition(root: Root, table: str, folder: tuple[str, ...], rows: list[dict],
                     old: pa.Table) -> bool:
    """Write a partition's rows (sorted) unless the file already holds them."""
    new = to_table(table, sorted(rows, key=_sort_key(table)))
    if _same(new, old) and root.exists(*folder, DATA_FILE):
        return False
    schema = file_schema(table)
    root.write_bytes(folder + (DATA_FILE,), _parquet_bytes(new.select(schema.names).cast(schema)))
    return True


def upsert_part_rows(results: Results, table: str, detector: str, lot_id: str,
                     part_ids: list[str], rows: list[dict],
                     keep_run_key: str | None = None) -> bool:
    """Replace the rows of ``part_ids`` in a partition by ``rows``.

    With ``keep_run_key``, those parts' rows of that run (the committed one)
    stay beside the new rows, so that the committed view is the old run's
    until the new parts row lands; ``prune_part_rows`` drops them after.
    Returns whether the partition changed (False: nothing was written).
    """
    root = as_root(results)
    folder = _partition(table, detector, lot_id)
    with root.lock(*_lock_name(folder)):
        old = read_partition(root, table, detector, lot_id)
        keep = [r for r in old.to_pylist() if r["part_id"] not in set(part_ids)
                or (keep_run_key is not None and r.get("run_key") == keep_run_key)]
        return _write_partition(root, table, folder, keep + rows, old)


def prune_part_rows(results: Results, table: str, detector: str, lot_id: str,
                    part_id: str, run_key: str | None) -> bool:
    """Drop a part's rows of any run but ``run_key`` (its committed one);
    False, and nothing written, where there are none."""
    root = as_root(results)
    folder = _partition(table, detector, lot_id)
    with root.lock(*_lock_name(folder)):
        old = read_partition(root, table, detector, lot_id)
        rows = old.to_pylist()
        keep = [r for r in rows if r["part_id"] != part_id or r.get("run_key") == run_key]
        if len(keep) == len(rows):
            return False
        return _write_partition(root, table, folder, keep, old)


def _same(a: pa.Table, b: pa.Table) -> bool:
    """Equal rows, NaN equal to NaN (``Table.equals`` says NaN != NaN)."""
    def norm(t: pa.Table) -> list:
        return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                 for k, v in row.items()} for row in t.to_pylist()]
    return a.schema.equals(b.schema) and norm(a) == norm(b)


def replace_partition(results: Results, table: str, detector: str, lot_id: str,
                      rows: list[dict]) -> bool:
    """Write a whole partition (e.g. a lot's summary row); False if unchanged."""
    root = as_root(results)
    folder = _partition(table, detector, lot_id)
    with root.lock(*_lock_name(folder)):
        old = read_partition(root, table, detector, lot_id)
        return _write_partition(root, table, folder, rows, old)


def _sort_key(table: str):
    id_col = {"defects": "defect_id", "holes": "hole_id"}.get(table)

    def key(row: dict):
        return tuple(str(row.get(k) or "") for k in PART_KEY) + ((row.get(id_col) or 0,)
                                                                 if id_col else ())
    return key


def _keys(names: list[str], prefix: str) -> list[str]:
    return [n[len(prefix):] for n in names if n.startswith(prefix)]


def read_table(results: Results, table: str) -> pa.Table:
    """Every partition of a table, concatenated (empty if none)."""
    root = as_root(results)
    parts = [read_partition(root, table, d, lot)
             for d in _keys(root.children("tables", table), "detector=")
             for lot in _keys(root.children("tables", table, f"detector={d}"), "lot_id=")
             if root.exists(*_partition(table, d, lot), DATA_FILE)]
    return pa.concat_tables(parts) if parts else to_table(table, [])


def detectors_in(results: Results) -> list[str]:
    """The detector keys that have a ``parts`` partition under ``results``."""
    return _keys(as_root(results).children("tables", "parts"), "detector=")


def lots_of(results: Results, detector: str) -> list[str]:
    root = as_root(results)
    return [lot for lot in _keys(root.children("tables", "parts", f"detector={detector}"),
                                 "lot_id=")
            if root.exists(*_partition("parts", detector, lot), DATA_FILE)]


def comparison_dir(results: Results, a: str, b: str) -> Path | str:
    return as_root(results).show("compare", f"{a}__{b}")


def write_comparison(results: Results, a: str, b: str, parts: list[dict],
                     lots: list[dict]) -> Path | str:
    """``RESULTS/compare/<A>__<B>/{parts,lots}.parquet`` (each written whole,
    atomically; an unchanged file is left alone)."""
    root = as_root(results)
    folder = ("compare", f"{a}__{b}")
    with root.lock(*_lock_name(folder)):
        for table, rows in (("compare_parts", parts), ("compare_lots", lots)):
            new = to_table(table, [{"detector_a": a, "detector_b": b, **r} for r in rows])
            name = folder + (f"{table.split('_', 1)[1]}.parquet",)
            blob = root.read_bytes(*name)
            if blob is not None and _same(new, parquet_table(blob).cast(new.schema)):
                continue
            root.write_bytes(name, _parquet_bytes(new))
    return root.show(*folder)
