"""The nightly job: find what is new or stale in an archive and process it.

For each scan in the archive (optionally only those captured since a date)
``flows.part.part_status`` says whether its results for the detector are
current, stale (inputs, detector, code, golden or limits changed), new, or
an earlier error (retried). Only the scans that are not current are run, in
waves of a bounded number of parts; each part's frames are themselves a
bounded graph (``flows.frames.WAVE_BLOCKS``), so no graph ever holds more than one
part's wave of frame tasks however large the archive is. After each wave
the lots it touched are summarised again, so a run that is stopped leaves
consistent lot rows for what it finished.

A detector that has no golden yet for a product gets one built from the
scans the product's existing golden (of another detector) was built from,
so re-running an archive with a new detector version needs no manual step.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from stages.frame.detect.registry import DetectorSpec
from storage.golden import golden_attrs, golden_detectors, golden_path
from storage.scans.open import open_scans

from flows.lot import ProgressFor, run_lot
from flows.part import PartResult, make_golden, part_status


def parse_since(text: str) -> datetime:
    """``YYYY-MM-DD`` (midnight UTC) or an ISO 8601 time; naive means UTC."""
    try:
        when = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"--since: not a date or ISO 8601 time: {text!r}") from None
    return when if when.tzinfo else when.replace(tzinfo=timezone.utc)


def _captured(reader) -> datetime | None:
    try:
        return parse_since(reader.manifest.captured_at)
    except Exception:
        return None


@dataclass
class Plan:
    """What a reprocess would do: readers by status."""

    todo: list = field(default_factory=list)        # (reader, status)
    current: list = field(default_factory=list)
    before_since: int = 0


@dataclass
class ReprocessSummary:
    plan: Plan
    results: list[PartResult] = field(default_factory=list)
    goldens: list[str] = field(default_factory=list)
    lot_problems: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def failures(self) -> list[PartResult]:
        return [r for r in self.results if r.verdict == "error"]


def plan(archive: str | Path, results: str | Path, detector: DetectorSpec,
         since: datetime | None = None) -> Plan:
    out = Plan()
    for reader in open_scans(archive):
        if since is not None:
            when = _captured(reader)
            if when is not None and when < since:
                out.before_since += 1
                continue
        status = part_status(results, reader, detector).status
        (out.current.append(reader) if status == "current"
         else out.todo.append((reader, status)))
    return out


def _ensure_goldens(results: str | Path, detector: DetectorSpec, readers: list,
                    scheduler: str, say: Callable[[str], None]) -> list[str]:
    """Build the detector's golden for each product that has one for another
    detector but not this one, from the same scans."""
    made = []
    products = set()
    for reader in readers:
        try:
            products.add(reader.manifest.product)
        except Exception:
            continue
    for product in sorted(products):
        if golden_attrs(results, product, detector.key) is not None:
            continue
        for other_key in golden_detectors(results, product):
            other = golden_path(results, product, other_key)
            attrs = golden_attrs(results, product, other_key)
            sources = (attrs.get("sources") if attrs else None) or []
            try:
                golden_readers = [r for s in sources for r in open_scans(s)]
            except Exception as exc:
                say(f"golden for {product}/{detector.key}: sources of {other} unreadable: {exc}")
                continue
            if not golden_readers:
                continue
            say(f"golden for {product}/{detector.key}: building from {len(golden_readers)} "
                f"scan(s) of the {other_key} golden")
            try:
                made.append(str(make_golden(golden_readers, results, detector, scheduler)))
            except Exception as exc:
                say(f"golden for {product}/{detector.key} failed: {exc}")
                continue
            break
    return made


def reprocess(archive: str | Path, results: str | Path, detector: DetectorSpec,
              since: datetime | None = None, wave: int = 8, scheduler: str = "threads",
              say: Callable[[str], None] = print, dry_run: bool = False,
              progress: ProgressFor | None = None) -> ReprocessSummary:
    """Process the archive's new and stale scans for ``detector``, in waves of
    ``wave`` parts through ``flows.lot.run_lot`` (``progress`` as there)."""
    if wave < 1:
        raise ValueError(f"--wave must be at least 1, got {wave}")
    t0 = time.perf_counter()
    todo_plan = plan(archive, results, detector, since)
    summary = ReprocessSummary(todo_plan)
    counts: dict[str, int] = {}
    for _, status in todo_plan.todo:
        counts[status] = counts.get(status, 0) + 1
    say(f"{len(todo_plan.current) + len(todo_plan.todo)} scans"
        + (f" since {since.isoformat()} ({todo_plan.before_since} older skipped)" if since else "")
        + f": {len(todo_plan.current)} current, " + ", ".join(
            f"{counts.get(s, 0)} {s}" for s in ("new", "stale", "error")))
    if dry_run or not todo_plan.todo:
        summary.seconds = time.perf_counter() - t0
        return summary
    summary.goldens = _ensure_goldens(results, detector, [r for r, _ in todo_plan.todo],
                                      scheduler, say)
    # A golden just built changes the run key of every part of its product:
    # parts planned as current stay current only if their key still holds.
    items = todo_plan.todo
    if summary.goldens:
        items = items + [(r, "stale") for r in todo_plan.current
                         if part_status(results, r, detector).status != "current"]
    statuses = {id(reader): status for reader, status in items}
    for start in range(0, len(items), wave):
        done = run_lot([r for r, _ in items[start:start + wave]], results, detector,
                       scheduler=scheduler, say=say, progress=progress,
                       label=lambda reader: statuses[id(reader)])
        summary.results += done.results
        summary.lot_problems += done.lot_problems
    summary.seconds = time.perf_counter() - t0
    return summary
