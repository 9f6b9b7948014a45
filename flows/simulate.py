"""Simulated lots written as recorded scans with their ground truth.

The route of a simulated part: plan the lot (``stages.render.lot``), build a
renderer per part, render frames in blocks as Dask tasks that each write
their own PNGs and truth rows, then commit the scan folder atomically.
"""
from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable

import dask

from schemas.scan import Encoder, ScanManifest, parse_manifest
from stages.render.lot import DefectRates, PartPlan, plan_lot
from stages.render.presets import default_ambient, default_drum, preset
from stages.render.rig import (CASE_NAMES, Ambient, Renderer, RigSpec, make_renderer,
                               varied_highlights)
from storage.scans.folder import ScanFolderWriter

FRAMES_PER_TASK = 8


def _render_block(writer: ScanFolderWriter, renderer: Renderer, ks: list[int]) -> int:
    for k in ks:
        images, truth = renderer.render(k)
        for camera, image in images.items():
            writer.write_frame(camera, k, image)
        writer.write_truth(k, truth)
    return len(ks)


def _truth_description(plan: PartPlan, rig: RigSpec, ren: Renderer) -> dict:
    return {
        "format": "stereolaser.simtruth/1",
        "part_id": plan.part_id,
        "golden": plan.golden,
        "seed": plan.seed,
        "rig": asdict(rig),
        "drum": plan.drum.to_dict(),
        "ambient": asdict(plan.ambient),
        "windows": {c: list(w) for c, w in ren.windows.items()},
        "vibration_mm": ren.vibration.tolist(),
        "holes": plan.drum.holes(),
        "defects": [asdict(d) for d in plan.drum.defects],
        "cases": {str(bit): name for bit, name in CASE_NAMES.items()},
        "laser_plane": "contains the turntable axis and the +X axis (y = 0, x > 0)",
    }


def simulate_part(out_dir: Path, plan: PartPlan, rig: RigSpec, lot_id: str,
                  index: int = 0, scheduler: str = "threads",
                  progress: Callable[[int], None] | None = None,
                  product: str = "drum") -> Path:
    """Render one part into ``out_dir/<part_id>/`` and return that folder."""
    ren = make_renderer(rig, plan.drum, plan.ambient, plan.seed)
    manifest = ScanManifest(
        part_id=plan.part_id, lot_id=lot_id, product=product, rig_id=f"sim-{rig.name}",
        captured_at=f"2026-12-13T08:{index // 60 % 60:02d}:{index % 60:02d}Z",
        encoder=Encoder(rig.pulses_per_rev, "ccw"), frames=rig.frames,
        window=dict(ren.windows), calibration=ren.calib,
        extra={"simulated": True, "golden": plan.golden},
    )
    # The manifest must read back: refuse a bad id before any frame is drawn.
    parse_manifest(manifest.to_dict(), f"{out_dir}/{plan.part_id}/scan.json")
    writer = ScanFolderWriter(out_dir, plan.part_id, manifest).open()
    rows = ren.shape[0]
    try:
        writer.create_truth(_truth_description(plan, rig, ren), {
            "centre_left": ((rig.frames, rows), "float32"),
            "centre_right": ((rig.frames, rows), "float32"),
            "cases_left": ((rig.frames, rows), "uint8"),
            "cases_right": ((rig.frames, rows), "uint8"),
            "points_left": ((rig.frames, rows, 3), "float32"),
        })
        blocks = [list(range(s, min(s + FRAMES_PER_TASK, rig.frames)))
                  for s in range(0, rig.frames, FRAMES_PER_TASK)]
        tasks = [dask.delayed(_render_block)(writer, ren, ks) for ks in blocks]
        if progress is None:
            dask.compute(*tasks, scheduler=scheduler)
        else:
            # Waves keep the bar moving without a scheduler callback.
            wave = 32
            for i in range(0, len(tasks), wave):
                done = dask.compute(*tasks[i:i + wave], scheduler=scheduler)
                progress(int(sum(done)))
        return writer.commit()
    except BaseException:
        writer.abort()
        raise


def simulate_lot(out_dir: str | Path, parts: int = 3, lot_id: str = "L-SIM", seed: int = 0,
                 preset_name: str = "demo", frames: int | None = None, golden: bool = True,
                 defects: bool = True, highlights: bool = True, vibration_mm: float = 0.0,
                 bit_depth: int | None = None, scheduler: str = "threads",
                 progress: Callable[[int], None] | None = None,
                 pulses_per_rev: int | None = None,
                 layout_seed: int | None = None, layout: str = "thesis",
                 rates: DefectRates | None = None, product: str = "drum") -> list[Path]:
    """Simulate a lot of drums; return the scan folders written.

    ``vibration_mm`` is the 1-sigma per-frame shake of the part along each
    axis; ``frames`` shortens the scan (a partial revolution);
    ``pulses_per_rev`` changes the encoder (a coarse full turn for tests);
    ``layout`` is ``thesis`` (each special case in its band; with
    ``layout_seed`` the bands moved and reshaped,
    ``stages.render.rig.varied_highlights``, e.g. for a held-back test set)
    or ``random`` (``stages.render.rig.random_layout`` of ``layout_seed``,
    default 0: highlights, glints, line brightness and width anywhere);
    ``rates`` draws the defects (default ``DefectRates()``); ``product`` is
    the manifests' product (the spec the parts are judged by).
    """
    if layout not in ("thesis", "random"):
        raise ValueError(f"unknown layout {layout!r}; choose thesis or random")
    overrides = {}
    if frames is not None:
        overrides["frames"] = frames
    if bit_depth is not None:
        overrides["bit_depth"] = bit_depth
    if pulses_per_rev is not None:
        overrides["pulses_per_rev"] = pulses_per_rev
        overrides.setdefault("frames", pulses_per_rev)
    rig = preset(preset_name, **overrides)
    ambient: Ambient = default_ambient() if highlights else Ambient.clean()
    if highlights and layout == "random":
        ambient = Ambient.random(layout_seed or 0)
    elif highlights and layout_seed is not None:
        hs, es = varied_highlights(layout_seed)
        ambient = replace(ambient, highlights=hs, effects=es)
    ambient = replace(ambient, vibration_mm=(vibration_mm,) * 3)
    rates = rates or DefectRates()
    if not defects:
        rates = replace(rates, dents=0, bumps=0, scratches=0)
    plans = plan_lot(parts, seed, default_drum(), ambient, rates, golden=golden)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [simulate_part(out, plan, rig, lot_id, i, scheduler, progress, product)
            for i, plan in enumerate(plans)]
