"""Training a learned detector from simulated scans, its artifact, its
registration as a detector and its use in the frame flow."""
from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from flows.cli import app
from flows.learn import build_training_set, register_models, train
from flows.simulate import simulate_lot
from storage.models import load_model, read_trainset, write_model

runner = CliRunner()


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    base = tmp_path_factory.mktemp("learn")
    train_dir = simulate_lot(base / "train", parts=1, frames=3, seed=21, golden=False)
    test_dir = simulate_lot(base / "test", parts=1, frames=2, seed=22, golden=False,
                            layout_seed=5)
    return base, train_dir, test_dir


def test_training_set_is_split_by_image(scans):
    _, train_dir, _ = scans
    ts = build_training_set([str(p) for p in train_dir], frames_per_scan=3)
    assert len(ts) > 1000 and ts.X.shape[1] == 32
    assert np.unique(ts.image).size == 3 * 2  # frames x cameras
    assert (ts.cases != 0).any()  # the special cases are labelled
    tr = train("tree", ts, folds=3)
    assert tr.cv_mae < 1.0 and tr.train_rows == len(ts)


def test_detector_labels_for_scans_without_truth(scans, tmp_path):
    _, train_dir, _ = scans
    ts = build_training_set([str(p) for p in train_dir], frames_per_scan=1, labels="classical")
    assert len(ts) > 300 and ts.labels == "classical"


def test_artifact_refuses_a_swapped_model(tmp_path):
    path = write_model(tmp_path, "learned-x", {"w": 1}, {"model": "x"})
    assert load_model(path) == {"w": 1}
    write_model(tmp_path / "other", "learned-x", {"w": 2}, {"model": "x"})
    other = next((tmp_path / "other").glob("learned-x-*"))
    (path / "model.joblib").write_bytes((other / "model.joblib").read_bytes())
    with pytest.raises(ValueError, match="altered"):
        load_model(path)


def test_train_detector_cli_registers_evaluates_and_runs(scans, tmp_path, monkeypatch):
    base, train_dir, test_dir = scans
    models = tmp_path / "models"
    res = runner.invoke(app, ["train-detector", *map(str, train_dir), "--test", str(test_dir[0]),
                              "--model", "tree", "--out", str(models), "--frames-per-scan", "2"])
    assert res.exit_code == 0, res.output
    assert "detector" in res.output and "classical" in res.output
    ev = pq.read_table(models / "evaluation.parquet").to_pylist()
    levels = {(r["model"], r["level"]) for r in ev}
    assert ("tree", "window") in levels and ("tree", "detector") in levels
    assert ("classical", "detector") in levels
    assert any(r["level"] == "detector:merged" for r in ev)
    (artifact,) = [p for p in models.iterdir() if p.is_dir() and p.name.startswith("learned-")]
    meta = json.loads((artifact / "model.json").read_text())
    assert meta["training_set"]["labels"] == "truth" and meta["model"] == "tree"
    (trainset,) = models.glob("trainset-*.zarr")
    arrays, attrs = read_trainset(trainset)
    assert attrs["sha256"] == meta["training_set"]["sha256"]
    assert arrays["X"].shape[0] == meta["training_set"]["rows"]

    monkeypatch.setenv("STEREOLASER_MODELS", str(models))
    res = runner.invoke(app, ["detectors"])
    assert res.exit_code == 0 and "learned-tree-3-" in res.output
    (spec,) = [s for s in register_models() if s.name == "learned-tree"]
    assert spec.key.split("-")[-1] != ""
    res = runner.invoke(app, ["run", str(test_dir[0]), "--results", str(tmp_path / "r"),
                              "--detector", "learned-tree", "--scheduler", "processes",
                              "--no-progress"])
    # No golden for this detector: an error row, but the frames ran in worker
    # processes with the model loaded there.
    assert res.exit_code == 1 and "no golden reference" in res.output
    store = tmp_path / "r" / "profiles" / spec.key
    assert any(store.rglob("*.zarr"))


def test_train_detector_names_an_unknown_target(tmp_path):
    res = CliRunner().invoke(app, ["train-detector", str(tmp_path / "none"), "--target", "offset"])
    assert res.exit_code == 2, res.output
    assert "unknown learned target 'offset'" in res.output


def test_a_correction_set_refuses_the_extractors_own_labels(tmp_path):
    from stages.frame.detect.learned import WindowParams
    with pytest.raises(ValueError, match="correction of nil"):
        build_training_set([tmp_path], 2, WindowParams(target="correction"), "classical")


def test_an_artifact_from_before_the_line_frame_runs_as_it_was_trained(tmp_path):
    """An artifact whose window predates ``frame``, ``mirror``,
    ``apply_flags`` and ``min_correction_px`` ran on grid windows over every
    row: read so, not with
    today's defaults (its model would be fed windows it never saw)."""
    from flows.learn import spec_for

    old = {"window_px": 32, "smooth_sigma_px": 1.2, "jitter_px": 8.0, "target": "correction"}
    meta = {"model": "knn", "window": old, "training_set": {"rows": 10, "labels": "truth"}}
    window = spec_for(write_model(tmp_path, "learned-knn", {"w": 1}, meta)).params.window
    assert (window.frame, window.mirror, window.apply_flags, window.min_correction_px) == \
        ("grid", False, 0, 0.0)
    assert window.window_px == 32 and window.target == "correction"
    new = {**old, "window_px": 25, "frame": "line", "mirror": True, "apply_flags": 64,
           "min_correction_px": 1.0}
    window = spec_for(write_model(tmp_path / "new", "learned-knn", {"w": 1},
                                  {**meta, "window": new})).params.window
    assert (window.frame, window.mirror, window.apply_flags, window.window_px) == \
        ("line", True, 64, 25)


def test_train_detector_correction_defaults_to_the_line_frame(scans, tmp_path):
    """``--target correction`` without ``--window-px``: a 25 px window in the
    line's frame, mirrored, on clipped rows and corrections of a px or more."""
    _, train_dir, _ = scans
    models = tmp_path / "models"
    res = runner.invoke(app, ["train-detector", *map(str, train_dir), "--model", "tree",
                              "--target", "correction", "--out", str(models),
                              "--frames-per-scan", "1", "--folds", "2"])
    assert res.exit_code == 0, res.output
    (artifact,) = [p for p in models.iterdir() if p.is_dir() and p.name.startswith("learned-")]
    window = json.loads((artifact / "model.json").read_text())["window"]
    assert window["window_px"] == 25 and window["frame"] == "line" and window["mirror"]
    assert window["apply_flags"] == 256 and window["min_correction_px"] == 1.0
    arrays, _ = read_trainset(next(models.glob("trainset-*.zarr")))
    assert arrays["X"].shape[1] == 25
