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
    """The console entry point ``stereolaser``."""
    try:
        app()
    except SystemExit as exc:  # typer turns KeyboardInterrupt into exit 130
        if exc.code == EXIT_INTERRUPTED:
            typer.echo(INTERRUPTED, err=True)
        raise
