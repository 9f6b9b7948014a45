"""What every command shares: the typer app, the exit codes, how an error is
printed, the progress bar, and opening scans, detectors and schedulers.

Exit codes (contract section 4): 0 all parts processed (or all scans valid),
1 some part failed or some scan is invalid (the others still complete), 2 bad
usage or unreadable configuration, 130 interrupted (SIGINT).

Only typer is imported here: a command imports what it uses when it runs, so
``stereolaser --help`` and ``stereolaser detectors`` start quickly.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, List, NoReturn, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Stereo-laser scans of specular parts -> 3D profiles, defects, lot tables.")

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

SCANS_HELP = ("scan folders, archives, folders of scans, or an archive (or a lot or scan "
              "of one) at an fsspec URL")
RESULTS_HELP = ("results folder, or an fsspec URL such as s3://bucket/prefix (endpoint and "
                "credentials from fsspec's configuration, e.g. FSSPEC_S3 or AWS_* variables)")
WORKERS_HELP = "start a local dask.distributed cluster of N worker processes for this run"
SCHEDULER_HELP = "synchronous|threads|processes|tcp://HOST:PORT"
PROGRESS_HELP = "progress bar on stderr"


def fail(message: str, code: int) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def fail_usage(message: str) -> NoReturn:
    fail(message, EXIT_USAGE)


def warn(message: str) -> None:
    typer.echo(f"warning: {message}", err=True)


def exit_with(failed: bool) -> NoReturn:
    raise typer.Exit(EXIT_FAILED if failed else EXIT_OK)


def progress_for(enabled: bool) -> Callable[[object], "contextmanager"]:
    """A factory of per-scan progress bars (tqdm on stderr): called with a
    reader, it gives a context that yields an ``update(n_frames)`` callable,
    or None when ``enabled`` is false."""

    @contextmanager
    def bar(reader) -> Iterator[Optional[Callable[[int], None]]]:
        if not enabled:
            yield None
            return
        from tqdm import tqdm

        with tqdm(total=len(reader.frames), desc=Path(str(reader.source)).name,
                  unit="frame", file=sys.stderr, leave=False) as meter:
            yield meter.update

    return bar


def open_all(paths: List[str], invalid: Optional[list] = None) -> list:
    """Readers for every scan under ``paths``; a path that holds none is a
    usage error. With ``invalid``, a damaged archive is printed as validate
    prints an invalid scan and its path added there, and the others open."""
    from storage.errors import DamagedArchive, ScanError
    from storage.scans.open import open_scans

    readers = []
    for path in paths:
        try:
            readers.extend(open_scans(path))
        except DamagedArchive as exc:
            if invalid is None:
                fail_usage(str(exc))
            say_invalid(exc)
            invalid.append(path)
        except (ScanError, FileNotFoundError, NotADirectoryError) as exc:
            fail_usage(str(exc))
    return readers


def say_invalid(exc) -> None:
    """A scan or archive that cannot be used, as ``validate`` prints it."""
    typer.echo(f"INVALID  {exc.scan}: 1 problem(s)\n  {exc}")


def register_models() -> None:
    """Learned detectors found under $STEREOLASER_MODELS (or ./models)."""
    from flows.learn import register_models as register

    register(say=warn)


def detector_and_scheduler(detector: str, scheduler: str):
    """The detector's spec; an unknown detector or scheduler is a usage error."""
    from flows.schedulers import check_scheduler
    from stages.frame.detect.registry import get_detector

    register_models()
    try:
        spec = get_detector(detector)
        check_scheduler(scheduler)
    except (KeyError, ValueError) as exc:
        fail_usage(str(exc.args[0]))
    return spec


@contextmanager
def scheduler_for(scheduler: str, workers: int) -> Iterator[str]:
    """``scheduler``, or the address of a LocalCluster of ``workers``."""
    if not workers:
        yield scheduler
        return
    if scheduler != "threads":
        fail_usage("--workers starts its own cluster: leave --scheduler out")
    from flows.schedulers import local_cluster

    with local_cluster(workers) as address:
        yield address


def tables_of(results: str):
    from storage.fs import as_root
    return as_root(results).show("tables")
