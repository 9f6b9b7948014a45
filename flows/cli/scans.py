"""Commands on scans before any processing: ``simulate``, ``validate``, ``ingest``."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from flows.cli.common import SCANS_HELP, app, exit_with, fail_usage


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
    from schemas.errors import SchemaError
    from schemas.scan import check_identifier
    from stages.render.presets import PRESETS

    try:
        check_identifier(lot, "--lot")
    except SchemaError as exc:
        fail_usage(f"--lot: {exc.message}")
    if preset not in PRESETS:
        fail_usage(f"unknown preset {preset!r}; choose one of {', '.join(sorted(PRESETS))}")
    if bit_depth not in (None, 8, 16):
        fail_usage("--bit-depth must be 8 or 16")
    if layout not in ("thesis", "random"):
        fail_usage(f"unknown --layout {layout!r}; choose thesis or random")
    paths = simulate_lot(out_dir, parts=parts, lot_id=lot, seed=seed, preset_name=preset,
                         frames=frames, golden=golden, defects=defects, highlights=highlights,
                         layout_seed=layout_seed, layout=layout, vibration_mm=vibration_mm,
                         bit_depth=bit_depth)
    for path in paths:
        typer.echo(str(path))


@app.command()
def validate(scans: List[str] = typer.Argument(..., help=SCANS_HELP)) -> None:
    """Check scans without processing them: every frame's header and pixels."""
    from flows.validate import validate as run_validate

    for path in scans:
        if "://" not in path and not Path(path).exists():
            fail_usage(f"{path}: no such scan folder or archive")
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
    exit_with(bad > 0)


@app.command()
def ingest(scan_dirs: List[Path] = typer.Argument(..., help="scan folders to convert"),
           archive: Path = typer.Option(..., "--archive", help="Zarr scan archive (created if absent)"),
           workers: int = typer.Option(2, min=1, help="scans converted at once")) -> None:
    """Convert image folders into a Zarr scan archive (atomic per scan, resumable)."""
    from flows.ingest import run_ingest
    from storage.errors import ScanError

    dirs = []
    for path in scan_dirs:
        if not path.is_dir():
            fail_usage(f"{path}: not a folder")
        dirs.append(str(path))
    try:
        summary = run_ingest(dirs, str(archive), workers=workers)
    except ScanError as exc:  # the archive itself cannot be used
        fail_usage(str(exc))
    for outcome in summary.outcomes:
        typer.echo(f"{outcome.status:8s} {outcome.source}")
        for problem in outcome.problems:
            typer.echo(f"  {problem}")
    typer.echo(f"written {summary.written}, skipped {summary.skipped}, failed {summary.failed}"
               f" -> {summary.archive}")
    exit_with(summary.failed > 0)
