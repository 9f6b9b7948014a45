"""``storage.fs.Root``: the same operations on a local folder, fsspec's
in-memory file system and an S3-compatible server on loopback."""
from __future__ import annotations

import pickle
import threading
import uuid

import numpy as np
import pytest
import zarr

import storage.fs as fsmod
from storage.fs import Root
from storage.profiles import ProfileWriter, open_profiles
from storage.tables import read_partition, upsert_part_rows


@pytest.fixture(params=["local", "memory", "s3"])
def root(request, tmp_path):
    if request.param == "local":
        return Root(tmp_path / "results")
    if request.param == "memory":
        return Root(f"memory://stereolaser-test-{uuid.uuid4().hex[:8]}/results")
    return Root(request.getfixturevalue("s3_store")() + "/results")


def test_whole_files_read_back_and_absent_ones_are_none(root):
    assert root.read_bytes("a", "b.bin") is None
    assert not root.exists("a", "b.bin")
    root.write_bytes(("a", "b.bin"), b"one")
    assert root.read_bytes("a", "b.bin") == b"one"
    assert root.write_if_changed(("a", "b.bin"), b"one") is False
    assert root.write_if_changed(("a", "b.bin"), b"two") is True
    assert root.read_bytes("a", "b.bin") == b"two"
    assert root.children("a") == ["b.bin"]
    assert root.children("nowhere") == []
    # no temporary file is left beside it
    assert [n for n in root.children("a") if n.startswith(".")] == []


def test_a_root_survives_pickling(root):
    root.write_bytes(("x",), b"1")
    again = pickle.loads(pickle.dumps(root))
    assert again == root and again.read_bytes("x") == b"1"


def _store(root: Root, name: str, value: float, extra: bool) -> None:
    g = zarr.open_group(root.zarr_store("s", name), mode="w")
    g.create_array("a", data=np.full((3, 2), value))
    if extra:
        g.create_array("gone", data=np.zeros(2))
    g.attrs["complete"] = True


def test_replace_tree_swaps_a_whole_store_and_drops_stale_objects(root):
    _store(root, "final.zarr", 1.0, extra=True)
    _store(root, ".staging.zarr", 2.0, extra=False)
    root.replace_tree(("s", ".staging.zarr"), ("s", "final.zarr"))
    got = zarr.open_group(root.zarr_store("s", "final.zarr", read_only=True), mode="r")
    np.testing.assert_array_equal(got["a"][...], np.full((3, 2), 2.0))
    assert "gone" not in list(got.keys())
    assert root.children("s") == ["final.zarr"]


def test_profile_store_commits_on_any_root_and_a_staged_one_is_refused(root):
    writer = ProfileWriter(root, "det-1", "L-1", "P-1", frames=5, rows=5, block=2).open({"x": 1})
    for start in (0, 2, 4):                      # the last block is one frame
        n = min(2, 5 - start)
        writer.write_block(start, {"xyz": np.arange(start, start + n, dtype=np.float32)
                                   [:, None, None] * np.ones((n, 5, 3), np.float32)})
    with pytest.raises(FileNotFoundError):
        open_profiles(writer.staging)  # staged: not complete
    path = writer.commit({"done": True})
    got = open_profiles(path)
    assert got.attrs["done"] is True
    assert got["xyz"][3, 0, 0] == 3 and got["xyz"][4, 4, 2] == 4
    assert got["xyz"].chunks == (2, 5, 3)
    clone = pickle.loads(pickle.dumps(writer))
    assert clone.root == writer.root


def _row(part: str) -> dict:
    return {"lot_id": "L-1", "part_id": part, "product": "drum", "detector": "d",
            "frames": 1, "valid_fraction": 1.0, "verdict": "pass"}


def test_concurrent_upserts_of_one_partition_lose_no_row(root):
    parts = [f"P-{i}" for i in range(6)]
    errors = []

    def put(part: str) -> None:
        try:
            upsert_part_rows(root, "parts", "d", "L-1", [part], [_row(part)])
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=put, args=(p,)) for p in parts]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    got = read_partition(root, "parts", "d", "L-1").column("part_id").to_pylist()
    assert got == parts


def test_a_dead_runs_lock_object_is_broken_after_its_lease(s3_store, monkeypatch):
    root = Root(s3_store() + "/results")
    root.write_bytes(("locks", "tables", "parts", "detector=d", "lot_id=L-1", ".lock"),
                     b"dead run")
    monkeypatch.setattr(fsmod, "LEASE_S", 0.0)
    upsert_part_rows(root, "parts", "d", "L-1", ["P-1"], [_row("P-1")])
    assert read_partition(root, "parts", "d", "L-1").num_rows == 1
    assert not root.exists("locks", "tables", "parts", "detector=d", "lot_id=L-1", ".lock")


def test_a_held_lock_object_makes_the_second_writer_wait(s3_store):
    root = Root(s3_store() + "/results")
    order = []

    def second() -> None:
        with root.lock("t"):
            order.append("b")

    with root.lock("t"):
        t = threading.Thread(target=second)
        t.start()
        t.join(0.5)
        order.append("a")
    t.join(10)
    assert order == ["a", "b"]
    assert not root.exists("t", ".lock")
