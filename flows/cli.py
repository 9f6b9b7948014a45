"""The ``stereolaser`` command line (contract section 4).

Exit codes: 0 all parts processed (or all scans valid), 1 some part failed or
some scan is invalid (the others still complete), 2 bad usage or unreadable
configuration.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Stereo-laser scans of specular parts -> 3D profiles, defects, lot tables.")

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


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
    paths = simulate_lot(out_dir, parts=parts, lot_id=lot, seed=seed, preset_name=preset,
                         frames=frames, golden=golden, defects=defects, highlights=highlights,
                         vibration_mm=vibration_mm, bit_depth=bit_depth)
    for path in paths:
        typer.echo(str(path))


def main() -> None:
    app()


if __name__ == "__main__":
    sys.exit(main())
