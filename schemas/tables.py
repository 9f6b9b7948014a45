"""The Parquet tables of the contract (section 5), with their versions.

Each table has a pyarrow schema; the named contract columns come first with
their meanings and units, extra columns after. Every file carries its
table's format and version in the Parquet key-value metadata under
``stereolaser.table``. Partition columns (``detector``, ``lot_id``) are
columns of the data too, so a single file reads whole.
"""
from __future__ import annotations

import pyarrow as pa

TABLE_VERSION = 1
METADATA_KEY = b"stereolaser.table"

_STR, _F64, _I64 = pa.string(), pa.float64(), pa.int64()

SCHEMAS: dict[str, pa.Schema] = {
    "parts": pa.schema([
        ("lot_id", _STR), ("part_id", _STR), ("product", _STR), ("detector", _STR),
        ("frames", _I64), ("valid_fraction", _F64), ("diameter_mm", _F64),
        ("height_mm", _F64), ("roundness_mm", _F64), ("n_defects", _I64),
        ("verdict", _STR), ("error", _STR),
        # extras
        ("reasons", _STR), ("registration_fitness", _F64), ("registration_rmse_mm", _F64),
        ("noise_mm", _F64), ("inspected_fraction", _F64), ("source", _STR), ("inputs_sha256", _STR), ("code_version", _STR),
    ]),
    "defects": pa.schema([
        ("lot_id", _STR), ("part_id", _STR), ("detector", _STR), ("defect_id", _I64),
        ("kind", _STR), ("frame_start", _I64), ("frame_end", _I64), ("z_mm", _F64),
        ("angle_deg", _F64), ("depth_mm", _F64), ("length_mm", _F64), ("width_mm", _F64),
        ("area_mm2", _F64),
    ]),
    "holes": pa.schema([
        ("lot_id", _STR), ("part_id", _STR), ("detector", _STR), ("hole_id", _I64),
        ("angle_deg", _F64), ("z_mm", _F64), ("diameter_mm", _F64), ("offset_mm", _F64),
        ("status", _STR),
    ]),
    "lots": pa.schema([
        ("lot_id", _STR), ("detector", _STR), ("parts", _I64), ("passed", _I64),
        ("failed", _I64), ("errors", _I64), ("yield", _F64),
        ("defects_per_unit", _F64),
    ]),
}

#: Rows of a part, by table: the key that a rerun of the same part replaces.
PART_KEY = ("lot_id", "part_id", "detector")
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
