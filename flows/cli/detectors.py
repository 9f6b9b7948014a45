"""Commands on detectors: list them, run one on an image, train learned ones."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from flows.cli.common import app, fail_usage, register_models


@app.command("train-detector")
def train_detector(
        scans: List[Path] = typer.Argument(..., help="training scans (simulated ones carry truth)"),
        test: List[Path] = typer.Option([], "--test", help="held-back test scans with truth "
                                        "(other seeds and highlight layouts)"),
        model: List[str] = typer.Option(["all"], "--model",
                                        help="knn|svr|tree|forest|mlp|hgb|all (repeatable)"),
        out: Path = typer.Option(Path("models"), "--out",
                                 help="artifact folder (put it in $STEREOLASER_MODELS)"),
        labels: str = typer.Option("truth", help="truth, or a detector whose centres label "
                                   "real scans (the thesis's way)"),
        frames_per_scan: int = typer.Option(6, min=1, help="frames sampled per scan"),
        window_px: Optional[int] = typer.Option(None, min=8, help="row window (px); default 32 "
                                                "for target centre, 25 (sampled around the "
                                                "extractor's centre) for correction"),
        target: str = typer.Option("centre", help="what a model predicts: centre (the line's "
                                   "place in the window) or correction (its offset from the "
                                   "classical extractor's sub-pixel centre)"),
        folds: int = typer.Option(3, min=2, help="cross-validation folds, grouped by image"),
        seed: int = typer.Option(0)) -> None:
    """Train learned laser detectors on row windows (thesis chapter 8),
    write artifacts that register as detectors, and evaluate them against
    the classical detector (printed and saved as Parquet)."""
    import numpy as np

    from flows.learn import (MODEL_KINDS, build_training_set, evaluate_detectors,
                             evaluate_windows, save, save_trainset, thread_count, train)
    from stages.frame.detect.learned import LINE_WINDOW_PX, WindowParams
    from storage.errors import ScanError
    from storage.models import write_evaluation

    kinds = list(MODEL_KINDS) if "all" in model else model
    bad = [k for k in kinds if k not in MODEL_KINDS]
    if bad:
        fail_usage(f"unknown model kind(s) {bad}; choose from {list(MODEL_KINDS)} or all")
    try:
        if window_px is None:
            window_px = LINE_WINDOW_PX if target == "correction" else WindowParams.window_px
        window = WindowParams(window_px=window_px, target=target)
    except ValueError as exc:
        fail_usage(str(exc))
    try:
        ts = build_training_set([str(s) for s in scans], frames_per_scan, window, labels, seed)
        test_ts = (build_training_set([str(s) for s in test], frames_per_scan, window, "truth",
                                      seed + 1) if test else None)
    except (ScanError, ValueError, KeyError) as exc:
        fail_usage(str(exc.args[0]) if exc.args else str(exc))
    typer.echo(f"training set: {len(ts)} rows from {len(ts.sources)} scan(s), "
               f"{np.unique(ts.image).size} images, {labels} labels -> "
               f"{save_trainset(ts, window, out)}")
    artifacts, fitted = {}, {}
    for kind in kinds:
        tr = train(kind, ts, folds=folds, seed=seed, threads=thread_count())
        path = save(tr, ts, window, out)
        artifacts[kind], fitted[kind] = path, tr.model
        typer.echo(f"{kind:7s} cv within 1 px {tr.cv_within_1px:.4f}, MAE {tr.cv_mae:.3f} px "
                   f"on {tr.train_rows} rows in "
                   f"{tr.seconds:.1f} s, {tr.best_params} -> {path}")
    if test_ts is None:
        typer.echo("no --test scans: artifacts written, not evaluated")
        return
    rows = [{**r, "test_set": ";".join(str(t) for t in test),
             "artifact": str(artifacts.get(r["model"], ""))}
            for r in evaluate_windows(fitted, test_ts, window=window)
            + evaluate_detectors(artifacts, [str(t) for t in test])]
    path = write_evaluation(out, rows)
    typer.echo(f"{'model':10s} {'level':18s} {'n':>7s} {'MAE':>6s} {'RMSE':>6s} {'MSLE':>8s} "
               f"{'R2':>7s} {'<=1px':>7s} {'<=2px':>7s} {'rows/s':>10s}")
    for r in rows:
        if ":" in r["level"] and r["level"].split(":")[1] not in ("plain",) and \
                r["model"] not in ("classical",) and r["level"].startswith("window"):
            continue  # per-case window rows are in the Parquet file
        typer.echo(f"{r['model']:10s} {r['level']:18s} {r['n']:7d} {r['mae']:6.3f} "
                   f"{r['rmse']:6.3f} {r['msle']:8.2e} {r['r2']:7.4f} {r['within_1px']:7.4f} "
                   f"{r['within_2px']:7.4f} {r['rows_per_s']:10.0f}")
    typer.echo(f"evaluation -> {path}")


@app.command()
def detectors() -> None:
    """One line per detector: its key (what --detector takes), then a description."""
    from stages.frame.detect.registry import detectors as all_detectors

    register_models()
    for spec in all_detectors():
        typer.echo(f"{spec.key}  {spec.description}")


@app.command()
def detect(image: Path = typer.Argument(..., help="an image with a laser line"),
           channel: str = typer.Option("gray", help="r|g|b|gray"),
           detector: str = typer.Option("classical", help="detector name or key"),
           out: Optional[Path] = typer.Option(None, help="CSV file (default: stdout)")) -> None:
    """Run a detector on one image and write per-row centres as CSV."""
    import numpy as np

    from stages.frame.detect.flags import describe
    from stages.frame.detect.registry import get_detector
    from storage.errors import ImageError
    from storage.images import read_channel

    register_models()
    try:
        spec = get_detector(detector)
        img = read_channel(image, channel)
    except (KeyError, ValueError, ImageError) as exc:
        fail_usage(str(exc))
    det = spec.build()(img)
    lines = ["row,centre_px,peak,sigma_px,flags,flag_names"]
    for r in range(det.centre.size):
        c = "" if not np.isfinite(det.centre[r]) else f"{det.centre[r]:.4f}"
        lines.append(f"{r},{c},{det.peak[r]:.2f},{det.width[r]:.3f},{int(det.flags[r])},"
                     f"{'|'.join(describe(int(det.flags[r])))}")
    text = "\n".join(lines) + "\n"
    if out is None:
        typer.echo(text, nl=False)
    else:
        from storage.atomic import write_bytes_atomic
        write_bytes_atomic(out, text.encode())
        found = int(np.isfinite(det.centre).sum())
        typer.echo(f"{found} of {det.centre.size} rows -> {out}", err=True)
