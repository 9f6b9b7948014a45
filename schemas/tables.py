"""The Parquet tables of the contract (section 5), with their versions.

Each table has a pyarrow schema; the named contract columns come first with
their meanings and units, extra columns after. Every file carries its
table's format and version in the Parquet key-value metadata under
``stereolaser.table``.

The hive-partitioned tables (``parts``, ``defects``, ``holes``, ``lots``)
keep their partition columns (``detector``, ``lot_id``) in the folder names
only, as Spark, pyarrow's ``write_to_dataset``, DuckDB and polars write
them: a file that also held them would clash with the partition field that
pandas and pyarrow infer from the path ("incompatible types: string vs
dictionary", or "string vs int32" for a lot named ``0042``). Readers that
know the layout (``storage.tables``) add them back as strings from the path.
"""
from __future__ import annotations

import pyarrow as pa

#: The characteristics with limits that ``lots`` summarises (parts columns).
CHARACTERISTICS = ("diameter_mm", "height_mm", "roundness_mm")
#: Defect kinds and hole findings counted in the lots Pareto.
PARETO_KINDS = ("dent", "bump", "scratch", "hole_missing", "hole_extra")

#: 3: the partition columns are in the path only (2 also held them in the file).
TABLE_VERSION = 3
METADATA_KEY = b"stereolaser.table"

_STR, _F64, _I64 = pa.string(), pa.float64(), pa.int64()

SCHEMAS: dict[str, pa.Schema] = {
    "parts": pa.schema([
        ("lot_id", _STR), ("part_id", _STR), ("product", _STR), ("detector", _STR),
        ("frames", _I64), ("valid_fraction", _F64), ("diameter_mm", _F64),
        ("height_mm", _F64), ("roundness_mm", _F64), ("n_defects", _I64),
        ("verdict", _STR), ("error", _STR),
        # extras
        ("reasons", _STR), ("notes", _STR), ("registration_fitness", _F64), ("registration_rmse_mm", _F64),
        ("noise_mm", _F64), ("inspected_fraction", _F64), ("source", _STR), ("inputs_sha256", _STR), ("code_version", _STR),
        ("run_key", _STR), ("golden_id", _STR),
        # the part is (one of the scans of) its product's golden: listed,
        # but not counted in its lot's yield and statistics
        ("golden", pa.bool_()),
    ]),
    "defects": pa.schema([
        ("lot_id", _STR), ("part_id", _STR), ("detector", _STR), ("defect_id", _I64),
        ("kind", _STR), ("frame_start", _I64), ("frame_end", _I64), ("z_mm", _F64),
        ("angle_deg", _F64), ("depth_mm", _F64), ("length_mm", _F64), ("width_mm", _F64),
        ("area_mm2", _F64),
        # extras
        ("run_key", _STR),
    ]),
    "holes": pa.schema([
        ("lot_id", _STR), ("part_id", _STR), ("detector", _STR), ("hole_id", _I64),
        ("angle_deg", _F64), ("z_mm", _F64), ("diameter_mm", _F64), ("offset_mm", _F64),
        ("status", _STR),
        # extras
        ("run_key", _STR),
    ]),
    "lots": pa.schema([
        ("lot_id", _STR), ("detector", _STR), ("parts", _I64), ("passed", _I64),
        ("failed", _I64), ("errors", _I64), ("yield", _F64),
        # extras: defects per measured part, the Pareto of defect kinds and
        # hole findings, capability of each characteristic with limits
        ("defects_per_unit", _F64),
        *[(f"n_{k}", _I64) for k in PARETO_KINDS], ("pareto", _STR),
        *[(f"{c}_{s}", _I64 if s == "n" else _F64) for c in CHARACTERISTICS
          for s in ("n", "mean", "sigma", "cp", "cpk")],
        ("small_sample", pa.bool_()), ("parts_digest", _STR),
    ]),
}

_SHIFTED = ("diameter_mm", "height_mm", "roundness_mm", "valid_fraction")
#: ``stereolaser compare``'s outputs: one row per part and per lot.
SCHEMAS["compare_parts"] = pa.schema([
    ("detector_a", _STR), ("detector_b", _STR), ("lot_id", _STR), ("part_id", _STR),
    ("verdict_a", _STR), ("verdict_b", _STR), ("verdict_changed", pa.bool_()),
    ("n_defects_a", _I64), ("n_defects_b", _I64), ("defects_matched", _I64),
    ("defects_found", _I64), ("defects_lost", _I64), ("found", _STR), ("lost", _STR),
    ("depth_shift_mm_max", _F64),
    *[(f"holes_{s}_{side}", _I64) for s in ("missing", "extra") for side in "ab"],
    ("holes_changed", _I64), ("hole_diameter_shift_mm_max", _F64),
    *[(f"{n}_shift", _F64) for n in _SHIFTED],
])
SCHEMAS["compare_lots"] = pa.schema([
    ("detector_a", _STR), ("detector_b", _STR), ("lot_id", _STR), ("parts_a", _I64),
    ("parts_b", _I64), ("parts_both", _I64), ("verdicts_changed", _I64), ("pass_to_fail", _I64),
    ("fail_to_pass", _I64), ("to_error", _I64), ("from_error", _I64), ("defects_found", _I64),
    ("defects_lost", _I64), ("holes_changed", _I64), ("yield_a", _F64), ("yield_b", _F64),
    *[(f"{n}_shift_mean", _F64) for n in _SHIFTED],
])

#: ``stereolaser train-detector``'s evaluation: one row per model, level
#: (``window``, ``detector``, or either with ``:<special case>``) and test set.
SCHEMAS["model_eval"] = pa.schema([
    ("test_set", _STR), ("model", _STR), ("level", _STR), ("n", _I64), ("mae", _F64),
    ("rmse", _F64), ("msle", _F64), ("r2", _F64), ("within_1px", _F64), ("within_2px", _F64),
    ("rows_per_s", _F64), ("artifact", _STR),
])

#: Rows of a part, by table: the key that a rerun of the same part replaces.
PART_KEY = ("lot_id", "part_id", "detector")
#: The hive partition columns, outermost first, and the tables partitioned by them.
PARTITION_COLUMNS = ("detector", "lot_id")
PARTITIONED = ("parts", "defects", "holes", "lots")
VERDICTS = ("pass", "fail", "error")


def table_metadata(table: str) -> dict[bytes, bytes]:
    return {METADATA_KEY: f"stereolaser.tables.{table}/{TABLE_VERSION}".encode()}


def to_table(table: str, rows: list[dict]) -> pa.Table:
    """Rows (dicts) as a typed pyarrow Table of ``table``'s schema; a missing
    column is null, an unknown one is an error (it would be lost)."""
    schema = SCHEMAS[table]
    names = set(schema.names)
    for row in rows:
        extra = set(row) - names
        if extra:
            raise ValueError(f"table {table!r} has no column(s) {sorted(extra)}")
    if table == "parts":
        for row in rows:
            if row.get("verdict") not in VERDICTS:
                raise ValueError(f"verdict must be one of {VERDICTS}, got {row.get('verdict')!r}")
    cols = {name: [row.get(name) for row in rows] for name in schema.names}
    return pa.table(cols, schema=schema.with_metadata(table_metadata(table)))


def file_schema(table: str) -> pa.Schema:
    """The schema of a partitioned table's files: its columns without the
    partition columns, with its metadata. Every file of the table has it,
    an empty one too."""
    schema = SCHEMAS[table]
    if table in PARTITIONED:
        schema = pa.schema([f for f in schema if f.name not in PARTITION_COLUMNS])
    return schema.with_metadata(table_metadata(table))


def hive_schema() -> pa.Schema:
    """The partition fields, both strings: pass it as
    ``pyarrow.dataset.partitioning(hive_schema(), flavor="hive")`` (or
    polars' ``hive_schema``) where every lot id looks like a number, which
    those readers would otherwise infer as integers."""
    return pa.schema([(name, _STR) for name in PARTITION_COLUMNS])
