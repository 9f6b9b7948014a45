"""The ``stereolaser`` command line (contract section 4).

Exit codes: 0 all parts processed (or all scans valid), 1 some part failed or
some scan is invalid (the others still complete), 2 bad usage or unreadable
configuration.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Stereo-laser scans of specular parts -> 3D profiles, defects, lot tables.")

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
SCANS_HELP = ("scan folders, archives, folders of scans, or an archive (or a lot or scan "
              "of one) at an fsspec URL")
RESULTS_HELP = ("results folder, or an fsspec URL such as s3://bucket/prefix (endpoint and "
                "credentials from fsspec's configuration, e.g. FSSPEC_S3 or AWS_* variables)")


def _fail_usage(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_USAGE)


@app.command()
def simulate(
    out_dir: Path = typer.Argument(..., help="folder to write the scan folders into"),
    parts: int = typer.Option(3, min=0, help="parts in the lot (a golden part is extra)"),
    lot: str = typer.Option("L-SIM", help="lot id"),
    seed: int = typer.Option(0, help="random seed: same seed, same bytes"),
    preset: str = typer.Option("demo", help="demo (small and quick) or thesis (4112x3008 rig)"),
    frames: Optional[int] = typer.Option(None, min=1, help="frames per scan (default: preset)"),
    golden: bool = typer.Option(True, help="also write a defect-free golden part G-<seed>"),
    defects: bool = typer.Option(True, help="inject random dents, bumps and scratches"),
    highlights: bool = typer.Option(True, help="ambient highlights (the six special cases)"),
    layout: str = typer.Option("thesis", help="thesis (each special case in its band) or "
                               "random (highlights, glints, line brightness and width anywhere, "
                               "from --layout-seed)"),
    layout_seed: Optional[int] = typer.Option(None, help="with --layout thesis: move and reshape "
                                              "the highlight bands; with random: the layout"),
    vibration_mm: float = typer.Option(0.0, min=0.0, help="per-frame shake of the part, 1 sigma"),
    bit_depth: Optional[int] = typer.Option(None, help="8 or 16 bit frames"),
) -> None:
    """Render a simulated lot of drums as recorded scans with ground truth."""
    from flows.simulate import simulate_lot
    from stages.render.presets import PRESETS

    if preset not in PRESETS:
        _fail_usage(f"unknown preset {preset!r}; choose one of {', '.join(sorted(PRESETS))}")
    if bit_depth not in (None, 8, 16):
        _fail_usage("--bit-depth must be 8 or 16")
    if layout not in ("thesis", "random"):
        _fail_usage(f"unknown --layout {layout!r}; choose thesis or random")
    paths = simulate_lot(out_dir, parts=parts, lot_id=lot, seed=seed, preset_name=preset,
                         frames=frames, golden=golden, defects=defects, highlights=highlights,
                         layout_seed=layout_seed, layout=layout, vibration_mm=vibration_mm,
                         bit_depth=bit_depth)
    for path in paths:
        typer.echo(str(path))


def _open_all(paths: List[str]):
    from storage.errors import ScanError
    from storage.scans import open_scans

    readers = []
    for path in paths:
        try:
            readers.extend(open_scans(path))
        except (ScanError, FileNotFoundError, NotADirectoryError) as exc:
            _fail_usage(str(exc))
    return readers


@app.command()
def validate(scans: List[str] = typer.Argument(..., help=SCANS_HELP)) -> None:
    """Check scans without processing them: every frame's header and pixels."""
    from flows.validate import validate as run_validate

    reports = run_validate([str(p) for p in scans])
    bad = 0
    for rep in reports:
        if rep.ok:
            typer.echo(f"ok       {rep.source} ({rep.frames} frames)")
        else:
            bad += 1
            typer.echo(f"INVALID  {rep.source}: {len(rep.problems)} problem(s)")
            for problem in rep.problems:
                typer.echo(f"  {problem}")
    typer.echo(f"{len(reports) - bad} valid, {bad} invalid")
    raise typer.Exit(EXIT_FAILED if bad else EXIT_OK)


@app.command()
def ingest(scan_dirs: List[Path] = typer.Argument(..., help="scan folders to convert"),
           archive: Path = typer.Option(..., "--archive", help="Zarr scan archive (created if absent)"),
           workers: int = typer.Option(2, min=1, help="scans converted at once")) -> None:
    """Convert image folders into a Zarr scan archive (atomic per scan, resumable)."""
    from flows.ingest import run_ingest

    dirs = []
    for path in scan_dirs:
        if not path.is_dir():
            _fail_usage(f"{path}: not a folder")
        dirs.append(str(path))
    summary = run_ingest(dirs, str(archive), workers=workers)
    for outcome in summary.outcomes:
        typer.echo(f"{outcome.status:8s} {outcome.source}")
        for problem in outcome.problems:
            typer.echo(f"  {problem}")
    typer.echo(f"written {summary.written}, skipped {summary.skipped}, failed {summary.failed}"
               f" -> {summary.archive}")
    raise typer.Exit(EXIT_FAILED if summary.failed else EXIT_OK)


def _register_models() -> None:
    """Learned detectors found under $STEREOLASER_MODELS (or ./models)."""
    from flows.learn import register_models

    register_models(say=lambda m: typer.echo(f"warning: {m}", err=True))


_WORKERS_HELP = "start a local dask.distributed cluster of N worker processes for this run"


@contextmanager
def _scheduler_for(scheduler: str, workers: int):
    """``scheduler``, or the address of a LocalCluster of ``workers``."""
    if not workers:
        yield scheduler
        return
    if scheduler != "threads":
        _fail_usage("--workers starts its own cluster: leave --scheduler out")
    from flows.schedulers import local_cluster

    with local_cluster(workers) as address:
        yield address


def _detector_and_scheduler(detector: str, scheduler: str):
    from flows.schedulers import check_scheduler
    from stages.frame.detect.registry import get_detector

    _register_models()
    try:
        spec = get_detector(detector)
        check_scheduler(scheduler)
    except (KeyError, ValueError) as exc:
        _fail_usage(str(exc.args[0]))
    return spec


@app.command()
def run(scans: List[str] = typer.Argument(..., help=SCANS_HELP),
        results: str = typer.Option(..., "--results", help=RESULTS_HELP),
        detector: str = typer.Option("classical", help="detector name or key (see `detectors`)"),
        scheduler: str = typer.Option("threads", help="synchronous|threads|processes|tcp://HOST:PORT"),
        workers: int = typer.Option(0, min=0, help=_WORKERS_HELP),
        force: bool = typer.Option(False, "--force", help="inspect again parts whose results "
                                   "are current (profiles made from the same inputs are kept)"),
        progress: bool = typer.Option(True, help="progress bar on stderr")) -> None:
    """Process scans: profiles per part (one Dask task per frame), inspection
    against the golden, Parquet tables per lot."""
    spec = _detector_and_scheduler(detector, scheduler)
    readers = _open_all(scans)
    with _scheduler_for(scheduler, workers) as chosen:
        _run_parts(readers, results, spec, chosen, progress, force)


def _tables_of(results: str):
    from storage.fs import as_root
    return as_root(results).show("tables")


def _run_parts(readers, results: str, spec, scheduler: str, progress: bool,
               force: bool = False) -> None:
    from flows.part import run_part, update_lots

    outcomes = []
    for reader in readers:
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(reader.frames), desc=Path(str(reader.source)).name,
                       unit="frame", file=sys.stderr, leave=False)
        try:
            res = run_part(reader, results, spec, scheduler=scheduler,
                           progress=bar.update if bar else None, force=force)
        finally:
            if bar is not None:
                bar.close()
        outcomes.append(res)
        detail = res.error if res.error else f"{res.n_defects} defect(s)"
        if res.skipped:
            detail += " (current, skipped)"
        typer.echo(f"{res.verdict:6s} {res.lot_id}/{res.part_id}: {detail}")
    lot_problems = update_lots(results, spec.key, {o.lot_id for o in outcomes})
    for problem in lot_problems:
        typer.echo(f"error: {problem}", err=True)
    errors = sum(o.verdict == "error" for o in outcomes)
    passed = sum(o.verdict == "pass" for o in outcomes)
    skipped = sum(o.skipped for o in outcomes)
    typer.echo(f"{len(outcomes)} parts: {passed} passed, {len(outcomes) - passed - errors} "
               f"failed, {errors} errors ({skipped} already current); tables in "
               f"{_tables_of(results)}")
    raise typer.Exit(EXIT_FAILED if errors or lot_problems else EXIT_OK)


@app.command()
def reprocess(archive: str = typer.Argument(..., help="a scan archive (a folder or an "
                                           "fsspec URL), or scan folders"),
              results: str = typer.Option(..., "--results", help=RESULTS_HELP),
              since: Optional[str] = typer.Option(None, help="only scans captured at or after "
                                                  "this date (YYYY-MM-DD or ISO 8601)"),
              detector: str = typer.Option("classical", help="detector name or key"),
              scheduler: str = typer.Option("threads",
                                            help="synchronous|threads|processes|tcp://HOST:PORT"),
              wave: int = typer.Option(8, help="parts per wave (lots are summarised after each)"),
              workers: int = typer.Option(0, min=0, help=_WORKERS_HELP),
              dry_run: bool = typer.Option(False, "--dry-run", help="only say what would run"),
              progress: bool = typer.Option(True, help="progress bar on stderr")) -> None:
    """The nightly job: process what is new or stale in an archive, in waves,
    and print a summary with the failures."""
    from flows.reprocess import parse_since
    from flows.reprocess import reprocess as run_reprocess
    from storage.errors import ScanError

    spec = _detector_and_scheduler(detector, scheduler)
    try:
        when = parse_since(since) if since else None
        if wave < 1:
            raise ValueError(f"--wave must be at least 1, got {wave}")
    except ValueError as exc:
        _fail_usage(str(exc))
    if "://" not in archive and not Path(archive).exists():
        _fail_usage(f"{archive}: no such archive or folder")

    def bar_for(reader):
        if not progress:
            return None
        from tqdm import tqdm
        bar = tqdm(total=len(reader.frames), desc=Path(str(reader.source)).name, unit="frame",
                   file=sys.stderr, leave=False)

        def update(n: int) -> None:
            bar.update(n)
            if bar.n >= bar.total:
                bar.close()
        return update

    try:
        with _scheduler_for(scheduler, workers) as chosen:
            summary = run_reprocess(archive, results, spec, since=when, wave=wave,
                                    scheduler=chosen, say=typer.echo, dry_run=dry_run,
                                    progress=bar_for)
    except ScanError as exc:
        _fail_usage(str(exc))
    res = summary.results
    passed = sum(r.verdict == "pass" for r in res)
    failed = sum(r.verdict == "fail" for r in res)
    typer.echo(f"processed {len(res)} part(s) in {summary.seconds:.1f} s: {passed} passed, "
               f"{failed} failed, {len(summary.failures)} errors; "
               f"{len(summary.plan.current)} already current")
    for r in summary.failures:
        typer.echo(f"  FAILED {r.lot_id}/{r.part_id}: {r.error}")
    raise typer.Exit(EXIT_FAILED if summary.failures or summary.lot_problems else EXIT_OK)


@app.command()
def compare(results: str = typer.Option(..., "--results", help=RESULTS_HELP),
            detector: List[str] = typer.Option(..., "--detector",
                                               help="give twice: A (before) then B (after)"),
            lot: Optional[str] = typer.Option(None, help="only this lot"),
            limit: int = typer.Option(50, help="changed parts to print (0: all)")) -> None:
    """What changed between two detectors: verdicts, defects found or lost,
    measurement shifts; per part and lot, printed and written as Parquet."""
    from flows.compare import compare as run_compare

    if len(detector) != 2:
        _fail_usage(f"--detector must be given exactly twice (A and B), got {len(detector)}")
    try:
        cmp = run_compare(results, detector[0], detector[1], lot)
    except (KeyError, ValueError) as exc:
        _fail_usage(str(exc.args[0]))
    typer.echo(f"A = {cmp.a}\nB = {cmp.b}")
    typer.echo(f"{'lot':20s} {'both':>5s} {'changed':>7s} {'p->f':>5s} {'f->p':>5s} "
               f"{'found':>6s} {'lost':>5s} {'yield A':>8s} {'yield B':>8s} {'d diam um':>10s}")
    for r in cmp.lots:
        typer.echo(f"{r['lot_id']:20s} {r['parts_both']:5d} {r['verdicts_changed']:7d} "
                   f"{r['pass_to_fail']:5d} {r['fail_to_pass']:5d} {r['defects_found']:6d} "
                   f"{r['defects_lost']:5d} {r['yield_a']:8.3f} {r['yield_b']:8.3f} "
                   f"{r['diameter_mm_shift_mean'] * 1000:10.1f}")
    changed = [r for r in cmp.parts if r["verdict_changed"] or r["defects_found"]
               or r["defects_lost"]]
    for r in changed[:limit] if limit else changed:
        what = [f"{r['verdict_a']} -> {r['verdict_b']}",
                f"defects {r['n_defects_a']} -> {r['n_defects_b']} ({r['defects_matched']} "
                f"matched, {r['defects_found']} found: {_kinds(r['found'])}, "
                f"{r['defects_lost']} lost: {_kinds(r['lost'])})"]
        typer.echo(f"  {r['lot_id']}/{r['part_id']}: " + "; ".join(what))
    if limit and len(changed) > limit:
        typer.echo(f"  ... {len(changed) - limit} more changed part(s) in the Parquet table")
    typer.echo(f"{len(cmp.parts)} parts compared, {len(changed)} changed -> {cmp.folder}")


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
        window_px: int = typer.Option(32, min=8, help="row window (px)"),
        folds: int = typer.Option(3, min=2, help="cross-validation folds, grouped by image"),
        seed: int = typer.Option(0)) -> None:
    """Train learned laser detectors on row windows (thesis chapter 8),
    write artifacts that register as detectors, and evaluate them against
    the classical detector (printed and saved as Parquet)."""
    from flows.learn import (MODEL_KINDS, build_training_set, evaluate_detectors,
                             evaluate_windows, save, save_trainset, thread_count, train)
    from stages.frame.detect.learned import WindowParams
    from storage.errors import ScanError
    from storage.models import write_evaluation

    kinds = list(MODEL_KINDS) if "all" in model else model
    bad = [k for k in kinds if k not in MODEL_KINDS]
    if bad:
        _fail_usage(f"unknown model kind(s) {bad}; choose from {list(MODEL_KINDS)} or all")
    window = WindowParams(window_px=window_px)
    try:
        ts = build_training_set([str(s) for s in scans], frames_per_scan, window, labels, seed)
        test_ts = (build_training_set([str(s) for s in test], frames_per_scan, window, "truth",
                                      seed + 1) if test else None)
    except (ScanError, ValueError, KeyError) as exc:
        _fail_usage(str(exc.args[0]) if exc.args else str(exc))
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
            for r in evaluate_windows(fitted, test_ts)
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


def _kinds(listing: str | None) -> str:
    """``"dent 2, scratch 1"`` from a compare row's ``found``/``lost`` text."""
    if not listing:
        return "none"
    from collections import Counter
    counts = Counter(item.split("@", 1)[0] for item in listing.split("; "))
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))


@app.command()
def report(results: str = typer.Option(..., "--results", help=RESULTS_HELP),
           lot: Optional[str] = typer.Option(None, help="only this lot"),
           detector: Optional[str] = typer.Option(None, help="only this detector")) -> None:
    """A self-contained HTML report (lots, Pareto, capability, p-chart,
    failed parts' defect maps); prints its path."""
    from flows.report import write_html_report

    try:
        path = write_html_report(results, lot, detector)
    except (FileNotFoundError, KeyError) as exc:
        _fail_usage(str(exc.args[0]) if exc.args else str(exc))
    typer.echo(str(path))


@app.command()
def golden(scans: List[str] = typer.Argument(..., help="known-good scans of one product "
                                              "(folders, archives or archive URLs)"),
           results: str = typer.Option(..., "--results", help=RESULTS_HELP),
           detector: str = typer.Option("classical", help="detector name or key"),
           scheduler: str = typer.Option("threads", help="synchronous|threads|processes|tcp://HOST:PORT")
           ) -> None:
    """Register known-good part(s) as the golden reference for their product."""
    from flows.part import make_golden

    spec = _detector_and_scheduler(detector, scheduler)
    readers = _open_all(scans)
    try:
        path = make_golden(readers, results, spec, scheduler=scheduler)
    except Exception as exc:
        typer.echo(f"error: golden not made: {exc}", err=True)
        raise typer.Exit(EXIT_FAILED)
    typer.echo(f"golden {path}")


@app.command()
def detectors() -> None:
    """One line per detector: its key (what --detector takes), then a description."""
    from stages.frame.detect.registry import detectors as all_detectors

    _register_models()
    for spec in all_detectors():
        typer.echo(f"{spec.key}  {spec.description}")


@app.command()
def detect(image: Path = typer.Argument(..., help="an image with a laser line"),
           channel: str = typer.Option("gray", help="r|g|b|gray"),
           detector: str = typer.Option("classical", help="detector name or key"),
           out: Optional[Path] = typer.Option(None, help="CSV file (default: stdout)")) -> None:
    """Run a detector on one image and write per-row centres as CSV."""
    from stages.frame.detect.flags import describe
    from stages.frame.detect.registry import get_detector
    from storage.errors import ImageError
    from storage.images import read_channel

    _register_models()
    try:
        spec = get_detector(detector)
        img = read_channel(image, channel)
    except (KeyError, ValueError, ImageError) as exc:
        _fail_usage(str(exc))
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


@app.command()
def demo(out: Path = typer.Option(Path("demo-output"), help="folder for scans and results"),
         parts: int = typer.Option(3, min=1), seed: int = typer.Option(0)) -> None:
    """Simulate a small lot with a golden part, archive it, register the
    golden, run the lot and print where the tables are."""
    from flows.ingest import run_ingest
    from flows.part import make_golden, run_part, update_lots
    from flows.simulate import simulate_lot
    from flows.validate import validate as run_validate
    from stages.frame.detect.registry import get_detector
    from storage.scans import open_scans

    scans_dir, archive, results = out / "scans", out / "archive.zarr", out / "results"
    if scans_dir.exists() and any(scans_dir.iterdir()):
        typer.echo(f"using the scans already in {scans_dir}")
    else:
        typer.echo(f"simulating {parts} parts and a golden part into {scans_dir} ...")
        simulate_lot(scans_dir, parts=parts, lot_id="L-DEMO", seed=seed, preset_name="demo")
    reports = run_validate([str(scans_dir)])
    bad = [r for r in reports if not r.ok]
    typer.echo(f"validated {len(reports)} scans, {len(bad)} invalid")
    summary = run_ingest([str(r.source) for r in reports if r.ok], str(archive))
    typer.echo(f"archive {archive}: written {summary.written}, skipped {summary.skipped}")
    spec = get_detector("classical")
    readers = open_scans(archive)
    goldens = [r for r in readers if r.manifest.part_id.startswith("G-")]
    typer.echo(f"golden {make_golden(goldens, results, spec)}")
    outcomes = []
    for reader in readers:
        res = run_part(reader, results, spec)
        outcomes.append(res)
        typer.echo(f"{res.verdict:6s} {res.lot_id}/{res.part_id}: "
                   f"{res.error or str(res.n_defects) + ' defect(s)'}")
    update_lots(results, spec.key, {o.lot_id for o in outcomes})
    from flows.report import write_html_report
    typer.echo(f"tables in {results / 'tables'}, defect maps in {results / 'maps'}")
    typer.echo(f"report {write_html_report(results)}")
    raise typer.Exit(EXIT_FAILED if bad or any(o.verdict == "error" for o in outcomes) else EXIT_OK)

def _register_calibration() -> None:
    from flows.cli_calibrate import (calibrate_command, gauge_command,
                                     simulate_boards_command, simulate_gauge_command)

    app.command("calibrate")(calibrate_command)
    app.command("gauge")(gauge_command)
    app.command("simulate-boards")(simulate_boards_command)
    app.command("simulate-gauge")(simulate_gauge_command)


_register_calibration()


def main() -> None:
    app()


if __name__ == "__main__":
    sys.exit(main())
