"""Results and scan archives in an S3-compatible object store (moto's server
on loopback): the same commands, the same code paths, the same bytes as on a
local disk, also with Dask workers writing the profile chunks."""
from __future__ import annotations

import io
import posixpath
import shutil
from pathlib import Path

import fsspec
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from flows.cli import app
from flows.ingest import run_ingest
from flows.simulate import simulate_lot
from storage.profiles import open_profiles

from result_files import result_files

runner = CliRunner()
PULSES = 60


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.output


def remote_result_files(url: str) -> dict[str, bytes]:
    """``result_files`` of a results root at a URL."""
    fs, root = fsspec.core.url_to_fs(url)
    fs.invalidate_cache()
    out = {}
    for sub in ("tables", "maps"):
        for path in sorted(fs.find(posixpath.join(root, sub))):
            rel = posixpath.relpath(path, root)
            if not posixpath.basename(rel).startswith("."):
                out[rel] = fs.cat_file(path)
    return out


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    base = tmp_path_factory.mktemp("objstore")
    simulate_lot(base / "scans", parts=1, pulses_per_rev=PULSES, seed=9, highlights=False)
    return base


def test_results_in_an_object_store_match_a_local_run_byte_for_byte(scans, s3_store, tmp_path):
    golden_scan = str(scans / "scans" / "G-000009")
    local = tmp_path / "local"
    _ok(["golden", golden_scan, "--results", str(local), "--scheduler", "synchronous"])
    _ok(["run", str(scans / "scans"), "--results", str(local), "--scheduler", "synchronous",
         "--no-progress"])

    remote = s3_store() + "/results"
    _ok(["golden", golden_scan, "--results", remote, "--scheduler", "synchronous"])
    out = _ok(["run", str(scans / "scans"), "--results", remote, "--scheduler", "synchronous",
               "--no-progress"])
    assert f"tables in {remote}/tables" in out
    want = result_files(local)
    assert remote_result_files(remote) == want
    assert any(k.startswith("maps/") for k in want) and any(k.startswith("tables/lots") for k in want)

    # the profile store is whole and readable where the contract puts it
    fs, root = fsspec.core.url_to_fs(remote)
    stores = fs.glob(posixpath.join(root, "profiles", "*", "*", "*.zarr"))
    assert len(stores) == 2
    assert open_profiles("s3://" + stores[0]).attrs["complete"] is True
    assert not fs.glob(posixpath.join(root, "profiles", "*", "*", ".staging-*"))

    # a rerun finds both parts current and changes nothing
    before = {p: fs.info(p)["LastModified"] for p in fs.find(posixpath.join(root, "tables"))}
    out = _ok(["run", str(scans / "scans"), "--results", remote, "--no-progress"])
    assert "(2 already current)" in out
    fs.invalidate_cache()
    assert {p: fs.info(p)["LastModified"]
            for p in fs.find(posixpath.join(root, "tables"))} == before

    _ok(["report", "--results", remote])
    assert fs.exists(posixpath.join(root, "reports", "report.html"))


def test_an_archive_in_an_object_store_runs_on_dask_workers_writing_there(scans, s3_store,
                                                                           tmp_path):
    pytest.importorskip("distributed")
    archive = tmp_path / "archive.zarr"
    summary = run_ingest([str(p) for p in sorted((scans / "scans").iterdir())], str(archive))
    assert summary.failed == 0
    lot = next(p.name for p in archive.iterdir() if p.is_dir() and not p.name.startswith("."))
    local = tmp_path / "local"
    _ok(["golden", str(archive / lot / "G-000009"), "--results", str(local),
         "--scheduler", "synchronous"])
    _ok(["run", str(archive), "--results", str(local), "--scheduler", "synchronous",
         "--no-progress"])

    bucket = s3_store()
    fs, _ = fsspec.core.url_to_fs(bucket)
    fs.put(str(archive), bucket.split("://")[1] + "/archive.zarr", recursive=True)
    remote_archive, remote = bucket + "/archive.zarr", bucket + "/results"
    out = _ok(["validate", remote_archive])
    _ok(["golden", f"{remote_archive}/{lot}/G-000009", "--results", remote,
         "--scheduler", "synchronous"])
    _ok(["run", remote_archive, "--results", remote, "--workers", "2", "--no-progress"])
    got, want = remote_result_files(remote), result_files(local)
    assert sorted(got) == sorted(want), out
    parts = next(k for k in want if k.startswith("tables/parts/"))
    # the parts table names each scan's source: there the two runs must differ
    a, b = (pq.read_table(io.BytesIO(x[parts])) for x in (got, want))
    assert all(s.startswith(remote_archive + "/") for s in a.column("source").to_pylist())
    assert a.drop_columns(["source"]).equals(b.drop_columns(["source"]))
    assert {k: v for k, v in got.items() if k != parts} == {k: v for k, v in want.items()
                                                           if k != parts}
    # the nightly job over the bucket's archive finds nothing to do
    out = _ok(["reprocess", remote_archive, "--results", remote, "--no-progress"])
    assert "2 already current" in out, out
    shutil.rmtree(local)
