"""The tables read whole with the common Parquet readers (contract section 5):
pandas, pyarrow, DuckDB and polars, over the folder and over ``**/*.parquet``,
with every partition's file of the same column types, lots without rows
included, and partition values that read back as the strings they are."""
from __future__ import annotations

import duckdb
import pandas as pd
import polars as pl
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from schemas.tables import SCHEMAS, file_schema, hive_schema
from storage.tables import (DATA_FILE, partition_dir, read_partition, replace_partition,
                            upsert_part_rows)

DET = "classical-3-abcd1234"
TABLES = ("parts", "defects", "holes", "lots")


def _part(lot: str, part: str, **kw) -> dict:
    return {"lot_id": lot, "part_id": part, "product": "drum", "detector": DET, "frames": 400,
            "valid_fraction": 0.9, "diameter_mm": 495.0, "height_mm": 250.0,
            "roundness_mm": 0.01, "n_defects": 0, "verdict": "pass", "error": None, **kw}


def _results(tmp_path, lots: tuple[str, ...]):
    """A results folder as ``run`` leaves it: the first lot has a defect and
    holes, the others none (their defects and holes partitions are empty)."""
    for i, lot in enumerate(lots):
        ids = {"lot_id": lot, "part_id": "P1", "detector": DET, "run_key": "k"}
        error = _part(lot, "P2", verdict="error", error="frame 3: unreadable",
                      diameter_mm=None, height_mm=None, roundness_mm=None, n_defects=None)
        upsert_part_rows(tmp_path, "parts", DET, lot, ["P1", "P2"],
                         [_part(lot, "P1", n_defects=1 - min(i, 1), run_key="k"), error])
        defects = [] if i else [{**ids, "defect_id": 1, "kind": "dent", "frame_start": 3,
                                 "frame_end": 9, "z_mm": 100.0, "angle_deg": 12.0,
                                 "depth_mm": -0.08, "length_mm": 20.0, "width_mm": 12.0,
                                 "area_mm2": 190.0}]
        holes = [] if i else [{**ids, "hole_id": 0, "angle_deg": 1.0, "z_mm": 28.0,
                               "diameter_mm": 5.0, "offset_mm": 0.01, "status": "ok"}]
        upsert_part_rows(tmp_path, "defects", DET, lot, ["P1", "P2"], defects)
        upsert_part_rows(tmp_path, "holes", DET, lot, ["P1", "P2"], holes)
        replace_partition(tmp_path, "lots", DET, lot, [{"lot_id": lot, "detector": DET,
                                                        "parts": 2, "passed": 1, "failed": 0,
                                                        "errors": 1, "yield": 1.0}])
    return tmp_path / "tables"


def _n_rows(table: str, n_lots: int) -> int:
    return {"parts": 2 * n_lots, "lots": n_lots}.get(table, 1)


LOTS = ("L-2026-12-13-A", "0042")


@pytest.mark.parametrize("table", TABLES)
def test_every_file_has_the_table_s_file_schema_even_empty(tmp_path, table):
    tables = _results(tmp_path, LOTS)
    for lot in LOTS:
        path = partition_dir(tmp_path, table, DET, lot) / DATA_FILE
        assert pq.read_schema(path).equals(file_schema(table), check_metadata=True), path
    assert not list(tables.rglob(".lock")), "locks live outside the datasets"


@pytest.mark.parametrize("table", TABLES)
def test_pandas_and_pyarrow_read_the_folder(tmp_path, table):
    tables = _results(tmp_path, LOTS)
    frame = pd.read_parquet(tables / table)
    assert len(frame) == _n_rows(table, len(LOTS))
    assert sorted(frame["lot_id"].astype(str).unique()) == sorted(
        LOTS if table in ("parts", "lots") else LOTS[:1])
    assert set(frame["detector"].astype(str)) == {DET}
    got = pq.read_table(tables / table)
    assert set(SCHEMAS[table].names) <= set(got.column_names)
    assert got.num_rows == _n_rows(table, len(LOTS))
    plain = ds.dataset(tables / table, partitioning="hive").to_table()
    assert sorted(set(plain.column("lot_id").to_pylist())) == sorted(
        LOTS if table in ("parts", "lots") else LOTS[:1])


@pytest.mark.parametrize("table", TABLES)
@pytest.mark.parametrize("over", ["glob", "folder"])
def test_duckdb_reads_with_hive_partitioning(tmp_path, table, over):
    tables = _results(tmp_path, LOTS)
    where = f"{tables / table}/**/*.parquet" if over == "glob" else f"{tables / table}"
    rows = duckdb.sql(f"SELECT lot_id, typeof(lot_id), detector FROM read_parquet('{where}', "
                      f"hive_partitioning = true)").fetchall()
    assert len(rows) == _n_rows(table, len(LOTS))
    assert {r[1] for r in rows} == {"VARCHAR"} and {r[2] for r in rows} == {DET}
    assert {r[0] for r in rows} <= set(LOTS)


@pytest.mark.parametrize("table", TABLES)
@pytest.mark.parametrize("over", ["glob", "folder"])
def test_polars_reads_with_hive_partitioning(tmp_path, table, over):
    tables = _results(tmp_path, LOTS)
    where = f"{tables / table}/**/*.parquet" if over == "glob" else str(tables / table)
    frame = pl.read_parquet(where, hive_partitioning=True)
    assert frame.height == _n_rows(table, len(LOTS))
    assert frame.schema["lot_id"] == pl.String and frame.schema["detector"] == pl.String
    assert set(frame["lot_id"].to_list()) <= set(LOTS)


def test_lots_that_look_like_numbers_read_back_as_strings(tmp_path):
    """Our reader always; DuckDB by itself; pyarrow and polars (which infer
    integers from such paths) with the published ``hive_schema``; and no
    reader fails."""
    tables = _results(tmp_path, ("0042",))
    assert read_partition(tmp_path, "parts", DET, "0042").column("lot_id").to_pylist() == \
        ["0042", "0042"]
    rows = duckdb.sql(f"SELECT DISTINCT lot_id FROM read_parquet('{tables}/parts/**/*.parquet',"
                      f" hive_partitioning = true)").fetchall()
    assert rows == [("0042",)]
    part = ds.partitioning(hive_schema(), flavor="hive")
    assert set(pq.read_table(tables / "parts", partitioning=part).column("lot_id").to_pylist()) \
        == {"0042"}
    assert set(pd.read_parquet(tables / "parts", partitioning=part)["lot_id"]) == {"0042"}
    frame = pl.read_parquet(str(tables / "parts"), hive_partitioning=True,
                            hive_schema={n: pl.String for n in hive_schema().names})
    assert set(frame["lot_id"].to_list()) == {"0042"}
    for reader in (lambda p: pd.read_parquet(p), lambda p: pq.read_table(p),
                   lambda p: pl.read_parquet(str(p), hive_partitioning=True)):
        assert len(reader(tables / "parts")) == 2  # read, if as a number


def test_version_2_files_with_partition_columns_still_read(tmp_path):
    old = pa.table({"lot_id": ["L1"], "part_id": ["P1"], "detector": [DET], "verdict": ["pass"]},
                   schema=pa.schema([("lot_id", pa.string()), ("part_id", pa.string()),
                                     ("detector", pa.string()), ("verdict", pa.string())],
                                    metadata={b"stereolaser.table": b"stereolaser.tables.parts/2"}))
    folder = partition_dir(tmp_path, "parts", DET, "L1")
    folder.mkdir(parents=True)
    pq.write_table(old, folder / DATA_FILE)
    got = read_partition(tmp_path, "parts", DET, "L1").to_pylist()
    assert [(r["lot_id"], r["detector"], r["part_id"]) for r in got] == [("L1", DET, "P1")]
