"""The ``calibrate`` and ``gauge`` commands (and their simulators), as typer
command functions that ``flows.cli`` registers::

    app.command("calibrate")(calibrate_command)
    app.command("gauge")(gauge_command)
    app.command("simulate-boards")(simulate_boards_command)
    app.command("simulate-gauge")(simulate_gauge_command)

Exit codes: 0 ok; 1 the verdict failed or nothing was measurable; 2 bad
usage or unreadable input (the message names the file).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from flows.cli.common import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from flows.cli.common import fail as _fail
from schemas.errors import SchemaError
from stages.rig.boards import parse_board
from stages.rig.stereo import THESIS_MAX_RMS_PX, CalibrationParams
from stages.rig.turntable import TurntableParams
from stages.rig.gauge import GaugeError
from storage.boards import BoardFolderError
from storage.errors import ImageError


def _board(text: str):
    try:
        return parse_board(text)
    except ValueError as exc:
        _fail(f"--board: {exc}", EXIT_USAGE)


def calibrate_command(
    left_dir: Path = typer.Argument(..., help="folder of left-camera board images (pairs by name; "
                                              "names with 'left' are taken when it holds both)"),
    right_dir: Path = typer.Argument(..., help="folder of right-camera board images (may be LEFT_DIR "
                                               "when names say left/right)"),
    board: str = typer.Option(..., "--board", help="chessboard:COLSxROWS:SQUARE_MM (inner corners), "
                              "circles:COLSxROWS:SPACING_MM (asymmetric grid) or "
                              "charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT] (squares)"),
    out: Path = typer.Option(..., "--out", help="calibration file to write (stereolaser.calibration/1)"),
    turntable: Optional[Path] = typer.Option(
        None, "--turntable", help="folder (or its left/ subfolder) of left-camera images of the board "
        "lying on the turntable at several angles, named by encoder pulse (000625.png); other names: "
        "the angles are fitted"),
    turntable_from: Optional[Path] = typer.Option(
        None, "--turntable-from", help="copy the turntable from this earlier calibration file"),
    pulses_per_rev: int = typer.Option(2500, min=1, help="encoder pulses per turn (turntable names)"),
    direction: str = typer.Option("ccw", help="ccw or cw: the table's turn seen from above"),
    board_thickness_mm: float = typer.Option(0.0, min=0.0, help="print face above the table top, mm"),
    max_rms_px: float = typer.Option(THESIS_MAX_RMS_PX, min=0.0,
                                     help="verdict limit on the stereo RMS, px (thesis: 0.5)"),
    dist_coeffs: int = typer.Option(5, help="distortion model: 4, 5 or 8 coefficients"),
    reject_factor: float = typer.Option(2.0, min=1.0, help="drop views whose RMS exceeds this many "
                                                           "times the median"),
    min_views: int = typer.Option(5, min=3, help="never drop views below this number"),
) -> None:
    """Calibrate the stereo rig (and its turntable) from board images."""
    from flows.calibrate import CalibrationFailed, calibrate_folders, report_lines, write_run

    spec = _board(board)
    if direction not in ("ccw", "cw"):
        _fail("--direction must be ccw or cw", EXIT_USAGE)
    if dist_coeffs not in (4, 5, 8):
        _fail("--dist-coeffs must be 4, 5 or 8", EXIT_USAGE)
    if turntable is not None and turntable_from is not None:
        _fail("give --turntable or --turntable-from, not both", EXIT_USAGE)
    params = CalibrationParams(dist_coeffs=dist_coeffs, max_rms_px=max_rms_px,
                               reject_factor=reject_factor, min_views=min_views)
    try:
        run = calibrate_folders(left_dir, right_dir, spec, turntable, turntable_from,
                                pulses_per_rev, direction, params,
                                table=TurntableParams(board_thickness_mm=board_thickness_mm))
    except (BoardFolderError, ImageError, SchemaError) as exc:
        _fail(str(exc), EXIT_USAGE)
    except CalibrationFailed as exc:
        _fail(str(exc), EXIT_FAILED)
    try:
        write_run(out, run)
    except OSError as exc:
        _fail(f"{out}: cannot write: {exc.strerror or exc}", EXIT_USAGE)
    for line in report_lines(run):
        typer.echo(line)
    typer.echo(f"wrote {out}")
    raise typer.Exit(EXIT_OK if run.passed else EXIT_FAILED)


def gauge_command(
    image: Path = typer.Argument(..., help="top view of the cylinder (the full sensor)"),
    calibration: Path = typer.Option(..., "--calibration",
                                     help="the camera over the plane (stereolaser.camera/1)"),
    json_output: bool = typer.Option(False, "--json", help="print one JSON object"),
    overlay: Path = typer.Option(None, "--overlay",
                                 help="write the image with the contours used and the figures "
                                      "drawn on it (PNG)"),
) -> None:
    """Diameter and height of a cylinder from one calibrated top view."""
    from flows.gauge import gauge_file, gauge_lines

    try:
        result = gauge_file(image, calibration, overlay_path=overlay)
    except (ImageError, SchemaError) as exc:
        _fail(str(exc), EXIT_USAGE)
    except GaugeError as exc:
        _fail(f"{image}: {exc}", EXIT_FAILED)
    except ValueError as exc:
        _fail(f"{image}: {exc}", EXIT_USAGE)
    if json_output:
        typer.echo(json.dumps({"image": str(image), **result.to_dict()}, allow_nan=False))
    else:
        for line in gauge_lines(result):
            typer.echo(line)


def simulate_boards_command(
    out_dir: Path = typer.Argument(..., help="folder to write left/, right/, turntable/, truth.json"),
    board: str = typer.Option("chessboard:9x6:30", "--board", help="as for calibrate"),
    preset: str = typer.Option("demo", help="demo or thesis rig"),
    views: int = typer.Option(12, min=3, help="stereo pairs"),
    turntable_views: int = typer.Option(8, min=0, help="turntable angles (evenly spread)"),
    pitch_deg: float = typer.Option(0.0, help="tilt the rig down by this much, deg"),
    seed: int = typer.Option(0, help="random seed"),
) -> None:
    """Render simulated board images of a preset rig, with its true calibration."""
    from flows.calibrate import simulate_boards
    from stages.render.presets import PRESETS

    spec = _board(board)
    if preset not in PRESETS:
        _fail(f"unknown preset {preset!r}; choose one of {', '.join(sorted(PRESETS))}", EXIT_USAGE)
    try:
        paths = simulate_boards(out_dir, spec, preset, views, turntable_views, seed, pitch_deg)
    except ValueError as exc:
        _fail(str(exc), EXIT_USAGE)
    for path in paths.values():
        typer.echo(str(path))


def simulate_gauge_command(
    out_dir: Path = typer.Argument(..., help="folder to write camera.json and five views"),
    diameter_mm: float = typer.Option(73.0, min=0.1, help="cylinder diameter, mm"),
    height_mm: float = typer.Option(125.0, min=0.1, help="cylinder height, mm"),
    distance_mm: float = typer.Option(351.94, min=1.0, help="camera to plane, mm (thesis: 351.94)"),
    lens_mm: float = typer.Option(16.0, min=1.0, help="focal length, mm (3.45 um pixels)"),
    sensor_scale: float = typer.Option(1.0, min=0.05, max=1.0,
                                       help="fraction of the 4112x3008 thesis sensor"),
    seed: int = typer.Option(0, help="noise seed"),
) -> None:
    """Render top views of a cylinder at the thesis's five positions."""
    from flows.gauge import simulate_gauge
    from stages.render.cylinder import THESIS_PIXEL_MM, THESIS_SENSOR_PX

    size = tuple(int(round(v * sensor_scale)) for v in THESIS_SENSOR_PX)
    focal = lens_mm / THESIS_PIXEL_MM * sensor_scale
    try:
        paths = simulate_gauge(out_dir, diameter_mm, height_mm, distance_mm, focal, size, seed)
    except ValueError as exc:
        _fail(str(exc), EXIT_USAGE)
    for path in paths.values():
        typer.echo(str(path))
