"""Two results folders hold the same results: tables, maps, profile and golden stores.

    .venv/bin/python benchmarks/results_equal.py RESULTS_A RESULTS_B [--ignore COL ...]

For a change that must not alter what ``stereolaser run`` computes (a faster
stage, a faster start-up): run the same scan into two fresh results folders,
one with each code, and compare them here.

- every Parquet table (``tables/<table>/.../*.parquet``, matched by path under
  ``tables/``): the same columns and the same rows in the same order, each
  value equal to the bit (floats by their bytes, NaN equal to NaN); columns
  named with ``--ignore`` (default: none) are left out;
- every map (``maps/**``): the same bytes;
- every Zarr array under ``profiles/`` and ``golden/``: the same shape, dtype
  and values to the bit (NaNs in the same places).

A file or array in one folder and not the other is a difference. Prints each
difference and exits 1 if there is any, else prints what was compared.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape, dtype and values; floats compared by their bytes (so NaN
    equals NaN and -0.0 differs from 0.0)."""
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind in "fc":
        return bool(np.array_equal(np.ascontiguousarray(a).view(np.uint8),
                                   np.ascontiguousarray(b).view(np.uint8)))
    if a.dtype.kind == "O":
        return all(_value_equal(x, y) for x, y in zip(a.ravel(), b.ravel()))
    return bool(np.array_equal(a, b))


def _value_equal(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        return np.float64(x).tobytes() == np.float64(y).tobytes()
    if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):
        return len(x) == len(y) and all(_value_equal(u, v) for u, v in zip(x, y))
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_value_equal(x[k], y[k]) for k in x)
    return type(x) is type(y) and x == y


def compare_tables(a: Path, b: Path, ignore: set[str]) -> tuple[list[str], int]:
    import pyarrow.parquet as pq

    problems, n = [], 0
    files_a = {p.relative_to(a) for p in (a / "tables").rglob("*.parquet")}
    files_b = {p.relative_to(b) for p in (b / "tables").rglob("*.parquet")}
    for rel in sorted(files_a ^ files_b):
        problems.append(f"{rel}: only in {'A' if rel in files_a else 'B'}")
    for rel in sorted(files_a & files_b):
        ta, tb = pq.read_table(a / rel), pq.read_table(b / rel)
        cols_a = [c for c in ta.column_names if c not in ignore]
        cols_b = [c for c in tb.column_names if c not in ignore]
        if cols_a != cols_b:
            problems.append(f"{rel}: columns differ: {cols_a} vs {cols_b}")
            continue
        if ta.num_rows != tb.num_rows:
            problems.append(f"{rel}: {ta.num_rows} rows vs {tb.num_rows}")
            continue
        for col in cols_a:
            va, vb = ta.column(col).to_pylist(), tb.column(col).to_pylist()
            bad = [i for i, (x, y) in enumerate(zip(va, vb)) if not _value_equal(x, y)]
            if bad:
                i = bad[0]
                problems.append(f"{rel}: column {col!r} differs in {len(bad)} row(s), first "
                                f"row {i}: {va[i]!r} vs {vb[i]!r}")
        n += 1
    return problems, n


def compare_maps(a: Path, b: Path) -> tuple[list[str], int]:
    problems, n = [], 0
    files_a = {p.relative_to(a) for p in (a / "maps").rglob("*") if p.is_file()}
    files_b = {p.relative_to(b) for p in (b / "maps").rglob("*") if p.is_file()}
    for rel in sorted(files_a ^ files_b):
        problems.append(f"{rel}: only in {'A' if rel in files_a else 'B'}")
    for rel in sorted(files_a & files_b):
        if (a / rel).read_bytes() != (b / rel).read_bytes():
            problems.append(f"{rel}: bytes differ")
        n += 1
    return problems, n


def _arrays(root: Path) -> dict[str, np.ndarray]:
    import zarr

    out = {}
    for store in sorted(p for p in root.rglob("*.zarr") if p.is_dir()):
        group = zarr.open_group(str(store), mode="r")
        for name, arr in group.arrays():
            out[f"{store.relative_to(root)}/{name}"] = arr[...]
    return out


def compare_stores(a: Path, b: Path) -> tuple[list[str], int]:
    problems, n = [], 0
    for sub in ("profiles", "golden"):
        arr_a = _arrays(a / sub) if (a / sub).exists() else {}
        arr_b = _arrays(b / sub) if (b / sub).exists() else {}
        for key in sorted(arr_a.keys() ^ arr_b.keys()):
            problems.append(f"{sub}/{key}: only in {'A' if key in arr_a else 'B'}")
        for key in sorted(arr_a.keys() & arr_b.keys()):
            if not _bits_equal(arr_a[key], arr_b[key]):
                x, y = arr_a[key], arr_b[key]
                detail = f"{x.shape} {x.dtype} vs {y.shape} {y.dtype}"
                if x.shape == y.shape and x.dtype.kind == "f" == y.dtype.kind:
                    with np.errstate(invalid="ignore"):
                        diff = np.nanmax(np.abs(x.astype(np.float64) - y))
                    detail += (f"; NaN places differ: {bool((np.isnan(x) != np.isnan(y)).any())}"
                               f", largest difference {diff:.3g}")
                problems.append(f"{sub}/{key}: values differ ({detail})")
            n += 1
    return problems, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--ignore", nargs="*", default=[],
                    help="table columns left out (e.g. source, when the scans' paths differ)")
    args = ap.parse_args()
    problems, counts = [], {}
    for name, (found, n) in (("tables", compare_tables(args.a, args.b, set(args.ignore))),
                             ("maps", compare_maps(args.a, args.b)),
                             ("arrays", compare_stores(args.a, args.b))):
        problems += found
        counts[name] = n
    for p in problems:
        print("DIFFERS", p)
    print(f"compared {counts['tables']} tables, {counts['maps']} maps, {counts['arrays']} arrays: "
          + ("equal" if not problems else f"{len(problems)} difference(s)"))
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
