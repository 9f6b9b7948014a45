"""Parquet partitions: typed, versioned, upserted atomically, idempotent."""
from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from schemas.tables import METADATA_KEY, TABLE_VERSION
from storage.tables import (DATA_FILE, partition_dir, read_partition, read_table,
                            replace_partition, upsert_part_rows)


def part_row(part_id: str, verdict: str = "pass", **kw) -> dict:
    row = {"lot_id": "L1", "part_id": part_id, "product": "drum", "detector": "det-1-abc",
           "frames": 10, "valid_fraction": 1.0, "diameter_mm": 495.0, "height_mm": 250.0,
           "roundness_mm": 0.01, "n_defects": 0, "verdict": verdict, "error": None}
    row.update(kw)
    return row


def test_upsert_replaces_a_part_and_keeps_others(tmp_path):
    assert upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"], [part_row("P1")])
    assert upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P2"], [part_row("P2")])
    assert upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"],
                            [part_row("P1", "fail")])
    rows = read_partition(tmp_path, "parts", "det-1-abc", "L1").to_pylist()
    assert [(r["part_id"], r["verdict"]) for r in rows] == [("P1", "fail"), ("P2", "pass")]


def test_same_rows_again_write_nothing(tmp_path):
    upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"], [part_row("P1")])
    path = partition_dir(tmp_path, "parts", "det-1-abc", "L1") / DATA_FILE
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    assert not upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"], [part_row("P1")])
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before


def test_files_carry_their_version_and_partitions_stay_apart(tmp_path):
    upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"], [part_row("P1")])
    upsert_part_rows(tmp_path, "parts", "det-2-def", "L1", ["P1"],
                     [part_row("P1", detector="det-2-def")])
    path = partition_dir(tmp_path, "parts", "det-1-abc", "L1") / DATA_FILE
    assert pq.read_schema(path).metadata[METADATA_KEY] == f"stereolaser.tables.parts/{TABLE_VERSION}".encode()
    assert read_table(tmp_path, "parts").num_rows == 2
    assert not list(partition_dir(tmp_path, "parts", "det-1-abc", "L1").glob("*.tmp"))


def test_bad_rows_are_refused(tmp_path):
    with pytest.raises(ValueError, match="verdict"):
        upsert_part_rows(tmp_path, "parts", "d", "L1", ["P1"], [part_row("P1", "maybe")])
    with pytest.raises(ValueError, match="no column"):
        upsert_part_rows(tmp_path, "parts", "d", "L1", ["P1"], [part_row("P1", colour="red")])
    assert read_table(tmp_path, "parts").num_rows == 0


def test_lot_partition_replaced_whole(tmp_path):
    row = {"lot_id": "L1", "detector": "d", "parts": 2, "passed": 1, "failed": 1, "errors": 0,
           "yield": 0.5, "defects_per_unit": 0.5}
    assert replace_partition(tmp_path, "lots", "d", "L1", [row])
    assert not replace_partition(tmp_path, "lots", "d", "L1", [row])
    assert read_table(tmp_path, "lots").to_pylist()[0]["yield"] == 0.5


def test_parquet_is_never_read_through_a_python_file(tmp_path, monkeypatch):
    """Arrow reads a Python file object from its IO threads; one still reading
    at interpreter exit aborts the process (exit 134). Every read and write of
    a partition goes through Arrow buffers instead."""
    import io

    import storage.tables as tables

    sources = []
    real_read, real_write = pq.read_table, pq.write_table

    def read(source, *a, **kw):
        sources.append(source)
        return real_read(source, *a, **kw)

    def write(table, where, *a, **kw):
        sources.append(where)
        return real_write(table, where, *a, **kw)

    monkeypatch.setattr(tables.pq, "read_table", read)
    monkeypatch.setattr(tables.pq, "write_table", write)
    upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"], [part_row("P1")])
    upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P2"], [part_row("P2")])
    replace_partition(tmp_path, "lots", "det-1-abc", "L1",
                      [{"lot_id": "L1", "detector": "det-1-abc", "parts": 2}])
    assert read_partition(tmp_path, "parts", "det-1-abc", "L1").num_rows == 2
    assert sources, "no Parquet read or written"
    import pyarrow as pa
    assert not [s for s in sources if isinstance(s, io.IOBase)
                and not isinstance(s, pa.NativeFile)]


def test_parquet_is_read_from_a_buffer_arrow_owns(tmp_path, monkeypatch):
    """No Arrow object keeps the Python bytes alive: Arrow would free them
    from its own threads, taking the GIL there (an abort at exit)."""
    import sys

    import pyarrow as pa

    import storage.tables as tables

    upsert_part_rows(tmp_path, "parts", "det-1-abc", "L1", ["P1"], [part_row("P1")])
    blob = (partition_dir(tmp_path, "parts", "det-1-abc", "L1") / DATA_FILE).read_bytes()
    given = []
    real = pa.BufferReader
    monkeypatch.setattr(tables.pa, "BufferReader", lambda src: given.append(src) or real(src))
    before = sys.getrefcount(blob)
    table = tables.parquet_table(blob)
    assert table.num_rows == 1 and given
    assert sys.getrefcount(blob) == before  # what Arrow holds is not the bytes
