"""Commands that process parts: ``golden``, ``run``, ``reprocess``, ``demo``.

``run``, ``reprocess`` and ``demo`` hand their parts to the one runner over a
lot's parts, ``flows.lot.run_lot``.
"""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from flows.cli.common import (EXIT_FAILED, PROGRESS_HELP, RESULTS_HELP, SCANS_HELP,
                              SCHEDULER_HELP, WORKERS_HELP, app, detector_and_scheduler,
                              exit_with, fail, fail_usage, open_all, progress_for, say_invalid,
                              scheduler_for, tables_of)


@app.command()
def run(scans: List[str] = typer.Argument(..., help=SCANS_HELP),
        results: str = typer.Option(..., "--results", help=RESULTS_HELP),
        detector: str = typer.Option("classical", help="detector name or key (see `detectors`)"),
        scheduler: str = typer.Option("threads", help=SCHEDULER_HELP),
        workers: int = typer.Option(0, min=0, help=WORKERS_HELP),
        force: bool = typer.Option(False, "--force", help="inspect again parts whose results "
                                   "are current (profiles made from the same inputs are kept)"),
        progress: bool = typer.Option(True, help=PROGRESS_HELP)) -> None:
    """Process scans: profiles per part (one Dask task per frame), inspection
    against the golden, Parquet tables per lot."""
    from flows.lot import run_lot

    spec = detector_and_scheduler(detector, scheduler)
    invalid: list[str] = []
    readers = open_all(scans, invalid)
    with scheduler_for(scheduler, workers) as chosen:
        done = run_lot(readers, results, spec, scheduler=chosen, force=force, say=typer.echo,
                       progress=progress_for(progress),
                       say_problem=lambda line: typer.echo(line, err=True))
    typer.echo(f"{len(done.results)} parts: {done.passed} passed, "
               f"{len(done.results) - done.passed - done.errors} failed, {done.errors} errors "
               f"({done.skipped} already current); tables in {tables_of(results)}"
               + (f"; {len(invalid)} damaged archive(s)" if invalid else ""))
    exit_with(bool(done.errors or done.lot_problems or invalid))


@app.command()
def reprocess(archive: str = typer.Argument(..., help="a scan archive (a folder or an "
                                           "fsspec URL), or scan folders"),
              results: str = typer.Option(..., "--results", help=RESULTS_HELP),
              since: Optional[str] = typer.Option(None, help="only scans captured at or after "
                                                  "this date (YYYY-MM-DD or ISO 8601)"),
              detector: str = typer.Option("classical", help="detector name or key"),
              scheduler: str = typer.Option("threads", help=SCHEDULER_HELP),
              wave: int = typer.Option(8, help="parts per wave (lots are summarised after each)"),
              workers: int = typer.Option(0, min=0, help=WORKERS_HELP),
              dry_run: bool = typer.Option(False, "--dry-run", help="only say what would run"),
              progress: bool = typer.Option(True, help=PROGRESS_HELP)) -> None:
    """The nightly job: process what is new or stale in an archive, in waves,
    and print a summary with the failures."""
    from flows.reprocess import parse_since
    from flows.reprocess import reprocess as run_reprocess
    from storage.errors import DamagedArchive, ScanError

    spec = detector_and_scheduler(detector, scheduler)
    try:
        when = parse_since(since) if since else None
        if wave < 1:
            raise ValueError(f"--wave must be at least 1, got {wave}")
    except ValueError as exc:
        fail_usage(str(exc))
    if "://" not in archive and not Path(archive).exists():
        fail_usage(f"{archive}: no such archive or folder")
    try:
        with scheduler_for(scheduler, workers) as chosen:
            summary = run_reprocess(archive, results, spec, since=when, wave=wave,
                                    scheduler=chosen, say=typer.echo, dry_run=dry_run,
                                    progress=progress_for(progress))
    except DamagedArchive as exc:
        say_invalid(exc)
        exit_with(True)
    except ScanError as exc:
        fail_usage(str(exc))
    res = summary.results
    passed = sum(r.verdict == "pass" for r in res)
    failed = sum(r.verdict == "fail" for r in res)
    typer.echo(f"processed {len(res)} part(s) in {summary.seconds:.1f} s: {passed} passed, "
               f"{failed} failed, {len(summary.failures)} errors; "
               f"{len(summary.plan.current)} already current")
    for r in summary.failures:
        typer.echo(f"  FAILED {r.lot_id}/{r.part_id}: {r.error}")
    exit_with(bool(summary.failures or summary.lot_problems))


@app.command()
def golden(scans: List[str] = typer.Argument(..., help="known-good scans of one product "
                                              "(folders, archives or archive URLs)"),
           results: str = typer.Option(..., "--results", help=RESULTS_HELP),
           detector: str = typer.Option("classical", help="detector name or key"),
           scheduler: str = typer.Option("threads", help=SCHEDULER_HELP)
           ) -> None:
    """Register known-good part(s) as the golden reference for their product."""
    from flows.part import make_golden

    spec = detector_and_scheduler(detector, scheduler)
    readers = open_all(scans)
    try:
        path = make_golden(readers, results, spec, scheduler=scheduler,
                           warn=lambda m: typer.echo(f"warning: {m}", err=True))
    except Exception as exc:
        fail(f"golden not made: {exc}", EXIT_FAILED)
    typer.echo(f"golden {path}")


@app.command()
def demo(out: Path = typer.Option(Path("demo-output"), help="folder for scans and results"),
         parts: int = typer.Option(3, min=1), seed: int = typer.Option(0)) -> None:
    """Simulate a small lot with a golden part, archive it, register the
    golden, run the lot and print where the tables are."""
    from flows.demo import run_demo  # the route lives in flows/demo.py

    outcome = run_demo(out, parts=parts, seed=seed, echo=typer.echo)
    exit_with(not outcome.ok)
