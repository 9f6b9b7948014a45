"""A lot's way: its parts one after another, then the lots they touched.

``run_lot`` is the one runner over parts that ``run``, ``demo`` and
``reprocess`` use: each part goes through ``flows.part.run_part`` (which never
raises for a bad part), one line is said per part, and after the parts the
``lots`` row of every lot touched is recomputed (``flows.part.update_lots``).
"""
from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from stages.frame.detect.registry import DetectorSpec

from flows.part import PartResult, run_part, update_lots

#: Called with a reader: a context yielding ``update(n_frames)`` (or None).
ProgressFor = Callable[[object], AbstractContextManager]


@dataclass
class LotRun:
    """What a run over parts did: one result per part, and the lots whose
    summary could not be written."""

    results: list[PartResult] = field(default_factory=list)
    lot_problems: list[str] = field(default_factory=list)

    @property
    def errors(self) -> int:
        return sum(r.verdict == "error" for r in self.results)

    @property
    def passed(self) -> int:
        return sum(r.verdict == "pass" for r in self.results)

    @property
    def failed(self) -> int:
        return sum(r.verdict == "fail" for r in self.results)

    @property
    def skipped(self) -> int:
        return sum(r.skipped for r in self.results)

    def extend(self, other: "LotRun") -> None:
        self.results += other.results
        self.lot_problems += other.lot_problems


def part_line(res: PartResult, label: str | None = None) -> str:
    """``fail   L-1/D-000001: 2 defect(s)`` (with ``(label)`` after the part)."""
    detail = res.detail
    where = f"{res.lot_id}/{res.part_id}" + (f" ({label})" if label else "")
    return f"{res.verdict:6s} {where}: {detail}"


def run_lot(readers: Iterable, results: str | Path, detector: DetectorSpec,
            scheduler: str = "threads", force: bool = False,
            say: Callable[[str], None] = print, progress: ProgressFor | None = None,
            label: Callable[[object], str | None] | None = None,
            say_problem: Callable[[str], None] | None = None) -> LotRun:
    """Run each scan of ``readers`` as a part, then summarise their lots.

    Parameters
    ----------
    readers:
        Scan readers (``storage.scans``), run in this order.
    results:
        The results root (a folder or an fsspec URL).
    detector:
        The detector every part is run with.
    scheduler:
        The Dask scheduler of each part's frame graph.
    force:
        Inspect again parts whose results are current.
    say:
        Gets one line per part (``part_line``) and one per lot problem.
    progress:
        A per-scan progress context (see ``ProgressFor``).
    label:
        Words put after a part's name in its line (reprocess: its status).
    say_problem:
        Gets ``error: ...`` for each lot whose summary was not written
        (default: ``say``).
    """
    out = LotRun()
    for reader in readers:
        with (progress(reader) if progress else nullcontext()) as update:
            res = run_part(reader, results, detector, scheduler=scheduler, progress=update,
                           force=force)
        out.results.append(res)
        say(part_line(res, label(reader) if label else None))
    out.lot_problems = update_lots(results, detector.key, {r.lot_id for r in out.results})
    for problem in out.lot_problems:
        (say_problem or say)(f"error: {problem}")
    return out
