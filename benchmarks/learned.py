"""Learned detectors against the classical one (thesis chapter 8).

    .venv/bin/python benchmarks/learned.py [--models all] [--frames-per-scan 6]
                                           [--profile-frames 24] [--work DIR]
                                           [--layout thesis|random]
                                           [--target centre|correction]
                                           [--train-layouts 30]

Thesis preset. Training scans: three drums (seeds 31-33), the first with
the default highlight layout and two with varied ones (layout seeds 1, 2).
Held-back test scans: two other drums (seeds 41, 42) with layouts 7 and 8,
which no training scan has. With ``--layout random`` every scan has its
own random layout (``stages.render.rig.random_layout``): training layouts
the first ``--train-layouts`` of 2001-2010 and 2013-2040 (one drum each),
test layouts 2011-2012, none of them among the layouts of
``benchmarks/robust.py`` (1001-1100), on which a model trained here can be
judged (``robust.py --model ARTIFACT``). Trains every model kind with its
cross-validated grid search, prints the window-level and detector-level
table (MAE, RMSE, MSLE, R2, within 1 and 2 px, rows/s) with the classical
detector on the same rows, the per-special-case table (like the thesis's
Table B.1) for the detector level, and the profile RMS of a thesis-preset
scan (default layout, ``--profile-frames`` frames) with the classical
detector and the best learned one.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import zarr  # noqa: E402

from flows.frames import process_part  # noqa: E402
from flows.learn import (MODEL_KINDS, build_training_set, evaluate_detectors,  # noqa: E402
                         evaluate_windows, save, spec_for, thread_count, train)
from flows.simulate import simulate_lot, simulate_part  # noqa: E402
from stages.frame.detect.learned import LINE_WINDOW_PX, WindowParams  # noqa: E402
from stages.frame.detect.registry import get_detector  # noqa: E402
from stages.evaluate import radial_errors  # noqa: E402
from stages.render.lot import PartPlan  # noqa: E402
from stages.render.presets import default_ambient, default_drum, preset  # noqa: E402
from storage.models import load_model, read_model_meta, write_evaluation  # noqa: E402
from storage.scans.folder import read_truth  # noqa: E402
from storage.scans.open import open_scans  # noqa: E402


#: Layout seeds of the scans with ``--layout random``: (training, test).
#: A correction must have met the variety of highlights it corrects under:
#: each layout has a handful, so the training takes many layouts.
RANDOM_LAYOUTS = (tuple(range(2001, 2011)) + tuple(range(2013, 2041)), (2011, 2012))


def sim(out: Path, seed: int, frames: int, layout: int | None, kind: str = "thesis") -> Path:
    if out.exists():
        return next(p for p in sorted(out.iterdir()) if p.is_dir())
    (path,) = simulate_lot(out, parts=1, seed=seed, preset_name="thesis", frames=frames,
                           golden=False, defects=False, layout_seed=layout, layout=kind)
    return path


def profile_rms(scan: Path, spec, results: Path) -> dict:
    import shutil
    shutil.rmtree(results, ignore_errors=True)  # time the frames, not a reused store
    reader = open_scans(scan)[0]
    t0 = time.perf_counter()
    store = process_part(reader, results, spec)
    seconds = time.perf_counter() - t0
    xyz = zarr.open_group(str(store), mode="r")["xyz"][:]
    truth, rows = read_truth(scan)
    frames = xyz.shape[0]
    theta = 2 * np.pi * np.arange(frames) / reader.manifest.encoder.pulses_per_rev
    shake = np.asarray(truth["vibration_mm"])
    e = radial_errors(xyz, theta, shake.mean(axis=0) * np.ones((frames, 1)), default_drum())
    ok = np.isfinite(e)
    visible = np.isfinite(rows["points_left"][:][..., 0]).sum()
    return {"rms_um": 1000 * float(np.sqrt(np.mean(e[ok] ** 2))),
            "gross": float(np.mean(np.abs(e[ok]) >= 0.1)),
            "coverage": float(ok.sum() / visible), "frames_per_s": frames / seconds}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", default="all")
    ap.add_argument("--frames-per-scan", type=int, default=6)
    ap.add_argument("--profile-frames", type=int, default=24)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--layout", choices=("thesis", "random"), default="thesis",
                    help="the scans' highlight layouts (see the module's docstring)")
    ap.add_argument("--target", choices=("centre", "correction"), default="centre",
                    help="what the models predict (stages.frame.detect.learned.WindowParams)")
    ap.add_argument("--train-layouts", type=int, default=30,
                    help="with --layout random: how many training layouts (at most "
                         f"{len(RANDOM_LAYOUTS[0])})")
    ap.add_argument("--reuse", action="store_true",
                    help="evaluate the models already trained in the work folder")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="learned-"))
    kinds = list(MODEL_KINDS) if args.models == "all" else args.models.split(",")
    n = args.frames_per_scan
    t0 = time.perf_counter()
    if args.layout == "random":
        layouts, (e1, e2) = RANDOM_LAYOUTS
        # Drum seeds 31-40, then 100 on: none is a test drum's (41, 42).
        train_scans = [sim(work / f"train-r{t}", 31 + i if i < 10 else 90 + i, n, t, "random")
                       for i, t in enumerate(layouts[:args.train_layouts])]
        test_scans = [sim(work / f"test-r{e}", 41 + i, n, e, "random")
                      for i, e in enumerate((e1, e2))]
        test_set = f"seeds 41,42 random layouts {e1},{e2}"
    else:
        train_scans = [sim(work / "train-31", 31, n, None), sim(work / "train-32", 32, n, 1),
                       sim(work / "train-33", 33, n, 2)]
        test_scans = [sim(work / "test-41", 41, n, 7), sim(work / "test-42", 42, n, 8)]
        test_set = "seeds 41,42 layouts 7,8"
    print(f"work {work}; scans simulated in {time.perf_counter() - t0:.0f} s")
    window = (WindowParams(window_px=LINE_WINDOW_PX, target="correction")
              if args.target == "correction" else WindowParams())
    ts = build_training_set([str(s) for s in train_scans], n, window, "truth", seed=0)
    test = build_training_set([str(s) for s in test_scans], n, window, "truth", seed=1)
    print(f"training rows {len(ts)} ({np.unique(ts.image).size} images), "
          f"test rows {len(test)} ({np.unique(test.image).size} images); "
          f"{thread_count()} threads; {os.cpu_count()} cores")
    models_dir = work / ("models" if args.target == "centre" else f"models-{args.target}")
    artifacts, fitted = {}, {}
    for kind in kinds:
        old = sorted(models_dir.glob(f"learned-{kind}-*"), key=lambda p: p.stat().st_mtime)
        if args.reuse and old:
            artifacts[kind], fitted[kind] = old[-1], load_model(old[-1])
            meta = read_model_meta(old[-1])
            print(f"{kind:7s} reused {old[-1].name}: cv MAE {meta['cv_mae_px']:.3f} px, "
                  f"{meta['train_rows']} rows, {meta['train_seconds']:.0f} s, "
                  f"{meta['best_params']}")
            continue
        tr = train(kind, ts, seed=0, threads=thread_count())
        artifacts[kind] = save(tr, ts, window, models_dir)
        fitted[kind] = tr.model
        print(f"{kind:7s} cv within 1 px {tr.cv_within_1px:.4f}, MAE {tr.cv_mae:.3f} px, "
              f"{tr.train_rows} rows, {tr.seconds:.0f} s, {tr.best_params}")
    win_rows = evaluate_windows(fitted, test, window=window)
    det_rows = evaluate_detectors(artifacts, [str(s) for s in test_scans], frames_per_scan=n)
    write_evaluation(models_dir, [{**r, "test_set": test_set,
                                   "artifact": str(artifacts.get(r["model"], ""))}
                                  for r in win_rows + det_rows])
    head = (f"{'model':10s} {'level':9s} {'n':>7s} {'MAE':>6s} {'RMSE':>6s} {'MSLE':>8s} "
            f"{'R2':>7s} {'<=1px':>7s} {'<=2px':>7s} {'rows/s':>10s}")
    print("\n" + head)
    for r in win_rows + det_rows:
        if r["level"] in ("window", "detector"):
            print(f"{r['model']:10s} {r['level']:9s} {r['n']:7d} {r['mae']:6.3f} {r['rmse']:6.3f} "
                  f"{r['msle']:8.2e} {r['r2']:7.4f} {r['within_1px']:7.4f} "
                  f"{r['within_2px']:7.4f} {r['rows_per_s']:10.0f}")
    cases = sorted({r["level"].split(":")[1] for r in det_rows if ":" in r["level"]})
    names = ["classical", *kinds]
    print("\nwithin 1 px of truth per special case (detector level; rows in brackets)")
    print(f"{'case':10s} " + " ".join(f"{m:>10s}" for m in names))
    for case in cases:
        cells = []
        for m in names:
            r = next((r for r in det_rows if r["model"] == m and r["level"] == f"detector:{case}"),
                     None)
            cells.append(f"{r['within_1px']:10.4f}" if r else f"{'-':>10s}")
        nrows = next(r["n"] for r in det_rows if r["level"] == f"detector:{case}")
        print(f"{case:10s} " + " ".join(cells) + f"  ({nrows})")
    det = {r["model"]: r for r in det_rows if r["level"] == "detector"}
    fast = {r["model"]: r["rows_per_s"] for r in win_rows if r["level"] == "window"}
    # The goal: the most accurate model among those fast enough.
    quick = [k for k in kinds if fast[k] >= 200_000] or kinds
    best = max(quick, key=lambda k: det[k]["within_1px"])
    top = max(kinds, key=lambda k: det[k]["within_1px"])
    print(f"\nmost accurate: {top} ({det[top]['within_1px']:.4f} within 1 px at the detector "
          f"level, {fast[top]:.0f} rows/s); most accurate at >= 200k rows/s: {best} "
          f"({det[best]['within_1px']:.4f}, {fast[best]:.0f} rows/s); "
          f"classical {det['classical']['within_1px']:.4f}")
    if args.profile_frames:
        # The drum where the truth's radial error expects it (no placement
        # shift or tilt), as in benchmarks/frames.py.
        out = work / f"profile-7-{args.profile_frames}"
        scan = out / "P-7"
        if not scan.exists():
            rig = preset("thesis", frames=args.profile_frames)
            simulate_part(out, PartPlan("P-7", default_drum(), default_ambient(), 7), rig, "L-P")
        c = profile_rms(scan, get_detector("classical"), work / "res-classical")
        spec = spec_for(artifacts[best])
        b = profile_rms(scan, spec, work / f"res-{best}")
        for name, r in (("classical", c), (f"learned-{best}", b)):
            print(f"profile {name:15s}: RMS {r['rms_um']:.2f} um, gross {r['gross']:.4%}, "
                  f"coverage {r['coverage']:.4f}, {r['frames_per_s']:.1f} frames/s")
        print(f"learned/classical RMS ratio {b['rms_um'] / c['rms_um']:.2f} (goal <= 2)")


if __name__ == "__main__":
    main()
