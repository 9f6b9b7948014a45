"""Learned detectors: training sets from scans, cross-validated models,
artifacts that register as detectors, and the thesis's evaluation.

Route: ``build_training_set`` (scans -> rows of windows with labels; truth
from the simulator where a scan folder has it, else a chosen detector's
centres) -> ``train`` (per model kind a grid search with cross-validation
grouped by image, so no image's rows are on both sides of a fold) ->
``storage.models.write_model`` -> ``register_models`` (each artifact found
under ``$STEREOLASER_MODELS`` or ``./models`` becomes the detector
``learned-<kind>``) -> ``evaluate`` (window- and detector-level metrics,
per special case, inference speed; the classical detector on the same rows
as the yardstick).
"""
from __future__ import annotations

import hashlib
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from stages.frame.detect import flags as F
from stages.frame.detect.classical import ClassicalParams, detect_line
from stages.frame.detect.learned import (LEGACY_WINDOW, LearnedFactory, LearnedParams,
                                         WindowParams, detect_learned, predict,
                                         regression_metrics, training_rows)
from stages.frame.detect.registry import DetectorSpec, get_detector, register
from storage.models import (find_artifacts, load_model, read_model_meta, write_model,
                            write_trainset)

#: Rows a label from a detector may not come from: untrusted centres.
_UNTRUSTED = F.HELD | F.OUTLIER | F.HOLE | F.BLINDED


@dataclass
class TrainingSet:
    X: np.ndarray
    y: np.ndarray
    image: np.ndarray      # image id per row (the split unit)
    cases: np.ndarray      # simulator case bits per row (0: none or unknown)
    sources: list[str] = field(default_factory=list)
    labels: str = "truth"
    target: str = "centre"   # WindowParams.target: what y is

    def __len__(self) -> int:
        return int(self.y.size)


def _frames(n_frames: int, per_scan: int) -> list[int]:
    if per_scan >= n_frames:
        return list(range(n_frames))
    return sorted({int(round(v)) for v in np.linspace(0, n_frames - 1, per_scan)})


def _labels(cam: str, k: int, image: np.ndarray, truth, labeller):
    """Centre and case bits per row: simulator truth, else the labeller's."""
    if truth is not None:
        return (np.asarray(truth[f"centre_{cam}"][k], float),
                np.asarray(truth[f"cases_{cam}"][k], np.uint8))
    det = labeller(image)
    centre = np.where((det.flags & _UNTRUSTED) == 0, det.centre, np.nan)
    return centre, np.zeros(centre.size, np.uint8)


def _truth_of(reader):
    try:
        from storage.scans.folder import read_truth

        return read_truth(reader.source)[1]
    except (FileNotFoundError, OSError, ValueError):
        return None


def build_training_set(scans: list[str | Path], frames_per_scan: int = 6,
                       window: WindowParams = WindowParams(), labels: str = "truth",
                       seed: int = 0) -> TrainingSet:
    """Rows of ``frames_per_scan`` evenly spaced frames of each scan, both
    cameras. ``labels``: ``"truth"`` (simulator truth, which a scan must
    have) or a detector name whose centres are the labels (the thesis's way,
    for real scans)."""
    rng = np.random.default_rng(seed)
    if window.target == "correction" and labels.startswith("classical"):
        raise ValueError(f"labels {labels!r} would teach a correction of nil to the extractor "
                         "they come from: use truth labels (simulated scans) or another detector")
    labeller = None if labels == "truth" else get_detector(labels).build()
    Xs, ys, imgs, cases, sources = [], [], [], [], []
    from storage.scans.open import open_scans

    extractor = ClassicalParams()       # LearnedParams.tracker's default
    readers = [r for s in scans for r in open_scans(s)]
    for si, reader in enumerate(readers):
        truth = _truth_of(reader) if labeller is None else None
        if labeller is None and truth is None:
            raise ValueError(f"{reader.source}: no simulator truth; use --labels classical "
                             "to label real scans with a detector")
        sources.append(str(reader.source))
        for k in _frames(reader.manifest.frames, frames_per_scan):
            for ci, cam in enumerate(("left", "right")):
                image = reader.read(cam, k)
                centre, case = _labels(cam, k, image, truth, labeller)
                track = (detect_line(image, extractor).centre
                         if window.target == "correction" else None)
                X, y, rows = training_rows(image, centre, window, rng, track)
                Xs.append(X)
                ys.append(y)
                imgs.append(np.full(y.size, (si * 1_000_000 + k) * 2 + ci, np.int64))
                cases.append(case[rows])
    if not Xs:
        raise ValueError("no scans given")
    return TrainingSet(np.concatenate(Xs), np.concatenate(ys), np.concatenate(imgs),
                       np.concatenate(cases), sources, labels, window.target)


# --- models -----------------------------------------------------------------

def model_grid(kind: str, threads: int = 1):
    """(estimator, parameter grid, most training rows) of a model kind; the
    grids are small versions of the thesis's searches (Table 8.x)."""
    from sklearn.ensemble import HistGradientBoostingRegressor, RandomForestRegressor
    from sklearn.neighbors import KNeighborsRegressor
    from sklearn.neural_network import MLPRegressor
    from sklearn.svm import SVR
    from sklearn.tree import DecisionTreeRegressor

    grids = {
        "knn": (KNeighborsRegressor(weights="distance"), {"n_neighbors": [5, 15, 50]}, 30_000),
        "svr": (SVR(kernel="rbf", gamma="scale"), {"C": [3.0, 30.0], "epsilon": [0.05]}, 4_000),
        "tree": (DecisionTreeRegressor(random_state=0),
                 {"max_depth": [12, 20, 28], "min_samples_leaf": [2, 4]}, None),
        "forest": (RandomForestRegressor(n_estimators=20, random_state=0, n_jobs=threads),
                   {"max_depth": [20, 28], "min_samples_leaf": [1, 2]}, 60_000),
        "mlp": (MLPRegressor(max_iter=300, early_stopping=True, random_state=0),
                {"hidden_layer_sizes": [(64, 32), (128, 64)], "alpha": [1e-4]}, 80_000),
        "hgb": (HistGradientBoostingRegressor(max_iter=300, random_state=0),
                {"learning_rate": [0.1, 0.2], "max_leaf_nodes": [63]}, None),
    }
    if kind not in grids:
        raise KeyError(f"unknown model kind {kind!r}; choose from {sorted(grids)} or 'all'")
    return grids[kind]


MODEL_KINDS = ("knn", "svr", "tree", "forest", "mlp", "hgb")


@dataclass
class Trained:
    kind: str
    model: object
    best_params: dict
    cv_mae: float
    train_rows: int
    seconds: float
    cv_within_1px: float = float("nan")


def train(kind: str, ts: TrainingSet, folds: int = 3, seed: int = 0,
          threads: int = 1) -> Trained:
    """Grid search with ``folds``-fold cross-validation grouped by image,
    choosing by the share of rows within 1 px (within 0.25 px for a
    correction of the extractor's centre, which is there for its sub-pixel
    precision: 0.25 px is about 0.1 mm of depth on the thesis rig), then a
    refit on the (possibly subsampled) training rows."""
    from sklearn.metrics import make_scorer
    from sklearn.model_selection import GridSearchCV, GroupKFold

    est, grid, cap = model_grid(kind, threads)
    idx = np.arange(len(ts))
    if cap is not None and idx.size > cap:
        idx = np.sort(np.random.default_rng(seed).choice(idx, cap, replace=False))
    t0 = time.perf_counter()
    # Hyper-parameters are chosen by what the detector is judged on: the
    # share of rows within 1 px (the MAE is reported beside it).
    tolerance = CORRECTION_TOLERANCE_PX if ts.target == "correction" else 1.0
    search = GridSearchCV(est, grid, cv=GroupKFold(n_splits=folds),
                          scoring={"within": make_scorer(_within, tolerance=tolerance),
                                   "within_1px": make_scorer(_within),
                                   "mae": "neg_mean_absolute_error"},
                          refit="within", n_jobs=threads)
    search.fit(ts.X[idx], ts.y[idx], groups=ts.image[idx])
    mae = float(-search.cv_results_["mean_test_mae"][search.best_index_])
    return Trained(kind, search.best_estimator_, dict(search.best_params_), mae,
                   int(idx.size), time.perf_counter() - t0,
                   float(search.cv_results_["mean_test_within_1px"][search.best_index_]))


#: The tolerance a correction model's hyper-parameters are chosen by (px).
CORRECTION_TOLERANCE_PX = 0.25


def _within(y_true: np.ndarray, y_pred: np.ndarray, tolerance: float = 1.0) -> float:
    return float(np.mean(np.abs(np.asarray(y_pred) - np.asarray(y_true)) <= tolerance))


def trainset_sha(ts: TrainingSet) -> str:
    return hashlib.sha256(ts.X.tobytes() + ts.y.tobytes()).hexdigest()


def save_trainset(ts: TrainingSet, window: WindowParams, out: str | Path) -> Path:
    """The training set as ``<out>/trainset-<sha8>.zarr`` (storage.models)."""
    sha = trainset_sha(ts)
    return write_trainset(Path(out) / f"trainset-{sha[:8]}.zarr",
                          {"X": ts.X, "y": ts.y, "image": ts.image, "cases": ts.cases},
                          {"sources": ts.sources, "labels": ts.labels, "sha256": sha,
                           "window": window.to_dict()})


def save(trained: Trained, ts: TrainingSet, window: WindowParams, out: str | Path) -> Path:
    import sklearn

    meta = {"model": trained.kind, "window": window.to_dict(), "best_params":
            {k: (list(v) if isinstance(v, tuple) else v) for k, v in trained.best_params.items()},
            "cv_mae_px": trained.cv_mae, "cv_within_1px": trained.cv_within_1px,
            "train_rows": trained.train_rows,
            "train_seconds": trained.seconds,
            "training_set": {"sources": ts.sources, "labels": ts.labels, "rows": len(ts),
                             "images": int(np.unique(ts.image).size),
                             "sha256": trainset_sha(ts)},
            "versions": {"scikit-learn": sklearn.__version__, "numpy": np.__version__,
                         "python": platform.python_version()}}
    return write_model(out, f"learned-{trained.kind}", trained.model, meta)


def window_of(meta: dict) -> WindowParams:
    """An artifact's window; one written before a window field existed is
    read with the value it was trained with (``LEGACY_WINDOW``)."""
    return WindowParams(**{**LEGACY_WINDOW, **meta["window"]})


def spec_for(artifact: Path) -> DetectorSpec:
    meta = read_model_meta(artifact)
    params = LearnedParams(str(artifact), meta["model_sha256"], meta["model"], window_of(meta))
    # Version 3: a correction in the line's frame, mirrored, on clipped rows and
    # where it is a px or more.
    return DetectorSpec(f"learned-{meta['model']}", "3",
                        f"learned ({meta['model']}) "
                        f"{'correction of the centre' if params.window.target == 'correction' else 'centre'}"
                        f" in a {params.window.window_px} px "
                        f"window on the classical track; trained on {meta['training_set']['rows']}"
                        f" rows ({meta['training_set']['labels']} labels); {artifact}",
                        params, LearnedFactory(load_model))


def register_models(say: Callable[[str], None] | None = None) -> list[DetectorSpec]:
    """Register every model artifact found (the newest of a kind wins a name;
    the others stay reachable by their full key via the artifact folder)."""
    specs = []
    for artifact in sorted(find_artifacts(), key=lambda p: p.stat().st_mtime):
        try:
            spec = spec_for(artifact)
        except (ValueError, KeyError, TypeError) as exc:
            if say:
                say(f"skipping model {artifact}: {exc}")
            continue
        register(spec)
        specs.append(spec)
    return specs


# --- evaluation -------------------------------------------------------------

def _case_rows(case_bits: np.ndarray) -> dict[str, np.ndarray]:
    from stages.render.rig import CASE_NAMES  # the simulator's: imported when evaluating

    out = {"all": np.ones(case_bits.size, bool), "plain": case_bits == 0}
    for bit, name in CASE_NAMES.items():
        out[name] = (case_bits & bit) != 0
    return out


def evaluate_windows(models: dict[str, object], ts: TrainingSet, repeats: int = 3,
                     window: WindowParams | None = None) -> list[dict]:
    """Window-level metrics on a held-back set, with inference rows/s (the
    best of ``repeats`` batch predictions); ``window``: the models' window,
    whose prediction they are judged by (``stages.frame.detect.learned.predict``;
    None: the model's own output)."""
    rows = []
    for name, model in models.items():
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            pred = model.predict(ts.X) if window is None else predict(model, ts.X, window)
            best = min(best, time.perf_counter() - t0)
        m = regression_metrics(ts.y, pred)
        rows.append({"model": name, "level": "window", **m, "rows_per_s": len(ts) / best})
        for case, sel in _case_rows(ts.cases).items():
            if case != "all" and sel.any():
                rows.append({"model": name, "level": f"window:{case}",
                             **regression_metrics(ts.y[sel], pred[sel]),
                             "rows_per_s": float("nan")})
    return rows


def evaluate_detectors(artifacts: dict[str, Path], scans: list[str | Path],
                       frames_per_scan: int = 4) -> list[dict]:
    """Detector-level metrics on test scans with truth: each row's centre
    from the classical detector and from each learned one (its model on the
    classical track), against the truth; per special case."""
    models = {name: (load_model(a), spec_for(Path(a)).params) for name, a in artifacts.items()}
    truth_all, preds = [], {n: [] for n in ["classical", *models]}
    cases_all = []
    from storage.scans.open import open_scans

    for reader in [r for s in scans for r in open_scans(s)]:
        truth = _truth_of(reader)
        if truth is None:
            raise ValueError(f"{reader.source}: a test scan needs simulator truth")
        for k in _frames(reader.manifest.frames, frames_per_scan):
            for cam in ("left", "right"):
                image = reader.read(cam, k)
                t = np.asarray(truth[f"centre_{cam}"][k], float)
                truth_all.append(t)
                cases_all.append(np.asarray(truth[f"cases_{cam}"][k], np.uint8))
                preds["classical"].append(detect_line(image).centre)
                for name, (model, params) in models.items():
                    preds[name].append(detect_learned(image, model, params).centre)
    t = np.concatenate(truth_all)
    cases = np.concatenate(cases_all)
    out = []
    for name, p in preds.items():
        p = np.concatenate(p)
        for case, sel in _case_rows(cases).items():
            if sel.any():
                out.append({"model": name, "level": "detector" if case == "all"
                            else f"detector:{case}", **regression_metrics(t[sel], p[sel]),
                            "rows_per_s": float("nan")})
    return out


def thread_count() -> int:
    return max(1, min(4, os.cpu_count() or 1))
