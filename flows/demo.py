"""``stereolaser demo``: a small simulated lot from scans to report.

The route: simulate a lot of the demo preset (``stages.render.presets``:
DEMO rig, DEMO_DEFECTS, judged as DEMO_PRODUCT) -> validate -> ingest into
an archive -> register the golden part -> run every part -> the lot's row
-> the HTML report. Each step reports a line through ``echo``. The demo
rig is coarse (400 pulses, 1024x752), so its lot is judged by a product
spec of what that rig resolves, and the demo says so before its verdicts.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from flows.ingest import run_ingest
from flows.lot import run_lot
from flows.part import PartResult, make_golden, product_spec
from flows.report import write_html_report
from flows.simulate import simulate_lot
from flows.validate import validate as run_validate
from stages.frame.detect.registry import get_detector
from stages.render.presets import DEMO_DEFECTS, DEMO_PRODUCT
from storage.scans.open import open_scans


@dataclass
class DemoOutcome:
    """What the demo did: the parts' results, the invalid scans, where the
    tables and report are."""

    parts: list[PartResult] = field(default_factory=list)
    invalid: int = 0
    report: Path | str | None = None

    @property
    def ok(self) -> bool:
        return not self.invalid and not any(p.verdict == "error" for p in self.parts)


def run_demo(out: Path, parts: int = 3, seed: int = 0,
             echo: Callable[[str], None] = print) -> DemoOutcome:
    """Simulate (unless ``out/scans`` holds scans already), archive, register
    the golden, run and report a demo lot under ``out``."""
    scans_dir, archive, results = out / "scans", out / "archive.zarr", out / "results"
    outcome = DemoOutcome()
    if scans_dir.exists() and any(scans_dir.iterdir()):
        echo(f"using the scans already in {scans_dir}")
    else:
        echo(f"simulating {parts} parts and a golden part into {scans_dir} ...")
        simulate_lot(scans_dir, parts=parts, lot_id="L-DEMO", seed=seed, preset_name="demo",
                     rates=DEMO_DEFECTS, product=DEMO_PRODUCT)
    reports = run_validate([str(scans_dir)])
    outcome.invalid = sum(not r.ok for r in reports)
    echo(f"validated {len(reports)} scans, {outcome.invalid} invalid")
    summary = run_ingest([str(r.source) for r in reports if r.ok], str(archive))
    echo(f"archive {archive}: written {summary.written}, skipped {summary.skipped}")
    detector = get_detector("classical")
    readers = open_scans(archive)
    for product in sorted({r.manifest.product for r in readers}):
        spec = product_spec(product)
        if spec.description:
            echo(f"judged as {product}: {spec.description}")
    goldens = [r for r in readers if r.manifest.extra.get("golden")
               or r.manifest.part_id.startswith("G-")]
    echo(f"golden {make_golden(goldens, results, detector, warn=lambda m: echo(f'warning: {m}'))}")
    outcome.parts = run_lot(readers, results, detector, say=echo).results
    echo(f"tables in {results / 'tables'}, defect maps in {results / 'maps'}")
    outcome.report = write_html_report(results)
    echo(f"report {outcome.report}")
    return outcome
