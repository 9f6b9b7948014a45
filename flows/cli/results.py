"""Commands on results: ``compare`` two detectors, ``report`` as HTML."""
from __future__ import annotations

from typing import List, Optional

import typer

from flows.cli.common import RESULTS_HELP, app, fail_usage


@app.command()
def compare(results: str = typer.Option(..., "--results", help=RESULTS_HELP),
            detector: List[str] = typer.Option(..., "--detector",
                                               help="give twice: A (before) then B (after)"),
            lot: Optional[str] = typer.Option(None, help="only this lot"),
            limit: int = typer.Option(50, help="changed parts to print (0: all)")) -> None:
    """What changed between two detectors: verdicts, defects found or lost,
    measurement shifts; per part and lot, printed and written as Parquet."""
    from flows.compare import compare as run_compare

    if len(detector) != 2:
        fail_usage(f"--detector must be given exactly twice (A and B), got {len(detector)}")
    try:
        cmp = run_compare(results, detector[0], detector[1], lot)
    except (KeyError, ValueError) as exc:
        fail_usage(str(exc.args[0]))
    typer.echo(f"A = {cmp.a}\nB = {cmp.b}")
    typer.echo(f"{'lot':20s} {'both':>5s} {'changed':>7s} {'p->f':>5s} {'f->p':>5s} "
               f"{'found':>6s} {'lost':>5s} {'yield A':>8s} {'yield B':>8s} {'d diam um':>10s}")
    for r in cmp.lots:
        typer.echo(f"{r['lot_id']:20s} {r['parts_both']:5d} {r['verdicts_changed']:7d} "
                   f"{r['pass_to_fail']:5d} {r['fail_to_pass']:5d} {r['defects_found']:6d} "
                   f"{r['defects_lost']:5d} {r['yield_a']:8.3f} {r['yield_b']:8.3f} "
                   f"{r['diameter_mm_shift_mean'] * 1000:10.1f}")
    changed = [r for r in cmp.parts if r["verdict_changed"] or r["defects_found"]
               or r["defects_lost"] or r["holes_changed"]]
    for r in changed[:limit] if limit else changed:
        what = [f"{r['verdict_a']} -> {r['verdict_b']}",
                f"defects {r['n_defects_a']} -> {r['n_defects_b']} ({r['defects_matched']} "
                f"matched, {r['defects_found']} found: {_kinds(r['found'])}, "
                f"{r['defects_lost']} lost: {_kinds(r['lost'])})"]
        if r["holes_changed"]:
            what.append(f"holes {r['holes_changed']} changed (missing {r['holes_missing_a']} -> "
                        f"{r['holes_missing_b']}, extra {r['holes_extra_a']} -> "
                        f"{r['holes_extra_b']})")
        typer.echo(f"  {r['lot_id']}/{r['part_id']}: " + "; ".join(what))
    if limit and len(changed) > limit:
        typer.echo(f"  ... {len(changed) - limit} more changed part(s) in the Parquet table")
    typer.echo(f"{len(cmp.parts)} parts compared, {len(changed)} changed -> {cmp.folder}")


def _kinds(listing: str | None) -> str:
    """``"dent 2, scratch 1"`` from a compare row's ``found``/``lost`` text."""
    if not listing:
        return "none"
    from collections import Counter
    counts = Counter(item.split("@", 1)[0] for item in listing.split("; "))
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))


@app.command()
def report(results: str = typer.Option(..., "--results", help=RESULTS_HELP),
           lot: Optional[str] = typer.Option(None, help="only this lot"),
           detector: Optional[str] = typer.Option(None, help="only this detector")) -> None:
    """A self-contained HTML report (lots, Pareto, capability, p-chart,
    failed parts' defect maps); prints its path."""
    from flows.report import write_html_report

    try:
        path = write_html_report(results, lot, detector)
    except (FileNotFoundError, KeyError) as exc:
        fail_usage(str(exc.args[0]) if exc.args else str(exc))
    typer.echo(str(path))
