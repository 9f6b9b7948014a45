import importlib.util
import threading
from pathlib import Path

import numpy as np

from flows.ingest import run_ingest
from flows.validate import validate
from storage.scans.folder import ScanFolder
from storage.scans.open import open_scans

_spec = importlib.util.spec_from_file_location(
    "scan_kit", Path(__file__).parents[1] / "storage" / "scans" / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)


def test_ingest_then_validate_then_resume(tmp_path):
    folders = [kit.make_scan(tmp_path / "in", name, dtype=dtype, suffix=suffix)
               for name, dtype, suffix in [("a", np.uint8, ".png"), ("b", np.uint16, ".png"),
                                           ("c", np.uint16, ".tif")]]
    seen, lock = [], threading.Lock()

    def progress(source, done, total):
        with lock:
            seen.append((source, done, total))

    summary = run_ingest([tmp_path / "in"], tmp_path / "a.zarr", workers=2, progress=progress)
    assert (summary.written, summary.skipped, summary.failed) == (3, 0, 0)
    assert {(s, d) for s, d, t in seen if d == t} == {(str(f), 12) for f in folders}

    assert all(r.ok for r in validate([tmp_path / "a.zarr"]))
    for archived, folder in zip(open_scans(tmp_path / "a.zarr"), folders):
        source = ScanFolder(folder)
        for camera in ("left", "right"):
            for k in source.frames:
                assert np.array_equal(archived.read(camera, k), source.read(camera, k))

    again = run_ingest([str(f) for f in folders], tmp_path / "a.zarr")
    assert (again.written, again.skipped, again.failed) == (0, 3, 0)
    assert all(m.startswith("skipped: ") for m in again.messages)
