"""The ``stereolaser`` command line (contract section 4).

``flows.cli.common`` holds the app, the exit codes, error printing and the
progress bar; each module here adds its commands to the app:

- ``scans``: simulate, validate, ingest
- ``parts``: run, reprocess, golden, demo
- ``results``: compare, report
- ``detectors``: detectors, detect, train-detector
- ``calibrate``: calibrate, gauge, simulate-boards, simulate-gauge

Exit codes: 0 all parts processed (or all scans valid), 1 some part failed or
some scan is invalid (the others still complete), 2 bad usage or unreadable
configuration, 130 interrupted.
"""
from __future__ import annotations

import typer

from flows.cli.common import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, app
from flows.cli import scans, parts, results, detectors  # noqa: F401  (their commands)
from flows.cli.calibrate import (calibrate_command, gauge_command, simulate_boards_command,
                                 simulate_gauge_command)

app.command("calibrate")(calibrate_command)
app.command("gauge")(gauge_command)
app.command("simulate-boards")(simulate_boards_command)
app.command("simulate-gauge")(simulate_gauge_command)

__all__ = ["app", "main", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE"]


#: Said on stderr when a command is stopped with SIGINT (Ctrl-C).
INTERRUPTED = ("interrupted: the part under way was not kept (nothing half-written is left); "
               "parts already finished keep their results; run the same command again to "
               "finish")


def main() -> None:
    """The console entry point ``stereolaser``.

    Once the command has returned (every result written and closed), the
    process ends at once after the usual exit work: other threads joined,
    ``atexit`` handlers run, output flushed. Python's own tear-down of every
    imported module (numba, scipy, zarr, ...) is skipped: it changes
    nothing on disk and costs a few tenths of a second a run.
    """
    try:
        app()
    except SystemExit as exc:  # typer turns KeyboardInterrupt into exit 130
        if exc.code == EXIT_INTERRUPTED:
            typer.echo(INTERRUPTED, err=True)
        _exit_now(exc)
        raise


def _exit_now(exc: SystemExit) -> None:
    """End the process with ``exc``'s status as ``sys.exit`` would, without
    the interpreter's tear-down; returns (and the caller raises ``exc``)
    where the output cannot be flushed, e.g. a closed pipe."""
    import atexit
    import os
    import sys
    import threading

    code = exc.code
    if code is not None and not isinstance(code, int):
        return  # a message to print: left to the interpreter
    try:
        threading._shutdown()  # what the interpreter does first: join non-daemon threads
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    except Exception:
        return
    os._exit(code or 0)
