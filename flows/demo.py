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
from storage.scans.folder import read_truth
from storage.scans.open import open_scans


@dataclass
class DemoOutcome:
    """What the demo did: the parts' results, the invalid scans, where the
    tables and report are."""

    parts: list[PartResult] = field(default_factory=list)
    invalid: int = 0
    report: Path | str | None = None
    #: Parts whose verdict is not the one their simulated truth calls for.
    unexpected: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (not self.invalid and not any(p.verdict == "error" for p in self.parts)
                and not self.unexpected)


def truth_check(parts: list[PartResult], injected: dict[str, list[dict]]) -> list[str]:
    """What differs from the truth: a part with injected defects (every one
    of a kind and size the demo spec judges) must fail, one without pass.
    ``injected`` maps a part id to its truth's defects; one line a part."""
    out = []
    for p in parts:
        defects = injected.get(p.part_id)
        if defects is None:
            out.append(f"{p.part_id}: no simulated truth to check against")
            continue
        want = "fail" if defects else "pass"
        if p.verdict != want:
            what = ", ".join(f"{d['kind']} {d['depth_mm']:+.3f} mm" for d in defects) or "none"
            out.append(f"{p.part_id}: {p.verdict}, but the truth says {want} "
                       f"(injected defects: {what})")
    return out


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
    # The demo's parts are simulated: their verdicts are checked against
    # what was injected, so a demo that shows the tool wrong says so.
    injected = {}
    for part in outcome.parts:
        try:
            injected[part.part_id] = list(read_truth(scans_dir / part.part_id)[0].get(
                "defects", ()))
        except FileNotFoundError:
            pass
    outcome.unexpected = truth_check(outcome.parts, injected)
    if outcome.unexpected:
        for line in outcome.unexpected:
            echo(f"error: {line}")
    else:
        echo(f"every verdict is the one the simulated truth calls for "
             f"({len(outcome.parts)} parts)")
    echo(f"tables in {results / 'tables'}, defect maps in {results / 'maps'}")
    outcome.report = write_html_report(results)
    echo(f"report {outcome.report}")
    return outcome
