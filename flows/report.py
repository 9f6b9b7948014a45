"""``stereolaser report``: one self-contained HTML file per results folder
(or per lot) that opens without a network: CSS inline, charts as inline SVG
(``stages.lot.charts``), defect maps as ``data:`` PNGs.

Per detector: the lots table (with a warning where a lot's summary no
longer matches its parts), the Pareto of findings, capability per
characteristic with its histogram and limits, the p-chart across all lots,
and each failed part with its defect map and defects; error parts with
their reasons. A small script at the end counts what rendered (tables,
charts, images that decoded) into ``data-rendered`` on ``<body>`` for
automated checks; the page is complete without it.
"""
from __future__ import annotations

import base64
import math
from html import escape
from pathlib import Path

from schemas.tables import CHARACTERISTICS, PARETO_KINDS
from stages.lot import charts
from stages.lot.lotstats import capability, p_chart, parts_digest
from storage.maps import read_map
from storage.fs import as_root
from storage.reports import write_report
from storage.tables import detectors_in, lots_of, read_committed

from flows.part import lot_limits

CSS = """
body{font-family:sans-serif;margin:24px;color:#222;max-width:1200px}
h1{font-size:22px}h2{font-size:18px;border-bottom:2px solid #3b6ea8;padding-bottom:4px}
h3{font-size:15px}table{border-collapse:collapse;margin:8px 0 16px;font-size:12px}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#eef2f7}
td.t,th.t{text-align:left}.fail{color:#c0392b;font-weight:bold}.pass{color:#1e8449}
.error{color:#8e44ad;font-weight:bold}.warn{background:#fdebd0;padding:6px;border:1px solid #e59866}
.charts{display:flex;flex-wrap:wrap;gap:12px}.part{margin:12px 0 24px}
img.map{max-width:100%;border:1px solid #999}
"""

CHECK_SCRIPT = """<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); });
  document.body.setAttribute('data-rendered', JSON.stringify({
    tables: document.querySelectorAll('table').length,
    charts: document.querySelectorAll('svg[data-chart]').length,
    images: imgs.length, broken_images: broken.length}));
});
</script>"""


def _num(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "&ndash;"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return escape(str(v))


def _table(headers: list[str], rows: list[list[str]], text_cols: int = 1,
           cls: str = "") -> str:
    head = "".join(f'<th class="t">{escape(h)}</th>' if i < text_cols else f"<th>{escape(h)}</th>"
                   for i, h in enumerate(headers))
    body = "".join("<tr>" + "".join(f'<td class="t">{c}</td>' if i < text_cols else f"<td>{c}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _verdict(v: str | None) -> str:
    return f'<span class="{escape(v or "")}">{escape(v or "")}</span>'


def _short_reasons(reasons: str | None, keep: int = 6) -> str:
    items = [r for r in (reasons or "").split("; ") if r]
    if len(items) <= keep:
        return "; ".join(items)
    return "; ".join(items[:keep]) + f"; and {len(items) - keep} more (see the defects table)"


def _section(results: Path, detector: str, lots: list[str], all_lots: list[str]) -> str:
    parts = {lot: read_committed(results, "parts", detector, lot).to_pylist() for lot in all_lots}
    lots_rows = {lot: read_committed(results, "lots", detector, lot).to_pylist() for lot in all_lots}
    defects = {lot: read_committed(results, "defects", detector, lot).to_pylist() for lot in lots}
    out = [f'<h2 id="{escape(detector)}">Detector {escape(detector)}</h2>']

    rows, stale = [], []
    for lot in lots:
        lr = (lots_rows.get(lot) or [None])[0]
        if lr is None or lr.get("parts_digest") != parts_digest(parts[lot]):
            stale.append(lot)
        if lr is None:
            continue
        rows.append([escape(lot), _num(lr["parts"]), _num(lr["passed"]), _num(lr["failed"]),
                     _num(lr["errors"]), _num(lr["yield"], 3), _num(lr["defects_per_unit"], 2),
                     escape(lr.get("pareto") or "")])
    out.append("<h3>Lots</h3>")
    out.append(_table(["lot", "parts", "passed", "failed", "errors", "yield",
                       "defects / unit", "Pareto"], rows, cls="lots"))
    if stale:
        out.append(f'<p class="warn">Summary out of date for lot(s) {escape(", ".join(stale))}: '
                   "the lots row does not match the parts table (a run was interrupted or is "
                   "still going). Rerun <code>stereolaser run</code> or "
                   "<code>stereolaser reprocess</code> to finish it.</p>")

    sel_parts = [p for lot in lots for p in parts[lot]]
    measured = [p for p in sel_parts if p["verdict"] != "error"]
    counts = dict.fromkeys(PARETO_KINDS, 0)
    for lot in lots:
        for lr in lots_rows.get(lot) or []:
            for k in PARETO_KINDS:
                counts[k] += int(lr.get(f"n_{k}") or 0)
    out.append('<h3>Findings and capability</h3><div class="charts">')
    out.append(charts.pareto(counts))
    chart_lots = [lr[0] for lot in all_lots if (lr := lots_rows.get(lot))]
    out.append(charts.p_chart(p_chart(chart_lots)))
    limits = lot_limits(sel_parts) or {}
    for name in CHARACTERISTICS:
        lim = limits.get(name)
        out.append(charts.histogram([p.get(name) for p in measured], name.replace("_mm", ""),
                                    "mm", lim.lsl if lim else None, lim.usl if lim else None))
    out.append("</div>")
    cap_rows = []
    for name in CHARACTERISTICS:
        lim = limits.get(name)
        if lim is None:
            continue
        cap = capability([p.get(name) for p in measured], lim)
        note = "indicative: fewer than 30 parts" if cap.n < 30 else ""
        cap_rows.append([escape(name), _num(lim.lsl), _num(lim.usl), _num(cap.n), _num(cap.mean),
                         _num(cap.sigma), _num(cap.cp, 2), _num(cap.cpk, 2), escape(note)])
    out.append(_table(["characteristic", "LSL", "USL", "n", "mean", "sigma", "Cp", "Cpk", "note"],
                      cap_rows, cls="capability"))

    failed = [p for p in sel_parts if p["verdict"] == "fail"]
    out.append(f"<h3>Failed parts ({len(failed)})</h3>")
    for p in failed:
        pid = f"{p['lot_id']}/{p['part_id']}"
        out.append(f'<div class="part"><h3>{escape(pid)} {_verdict(p["verdict"])}</h3>'
                   f"<p>{escape(_short_reasons(p.get('reasons')))}</p>")
        png = read_map(results, detector, p["lot_id"], p["part_id"])
        if png is not None:
            out.append(f'<img class="map" alt="defect map of {escape(pid)}" '
                       f'src="data:image/png;base64,{base64.b64encode(png).decode()}">')
        else:
            out.append('<p class="warn">defect map missing</p>')
        ds = [d for d in defects[p["lot_id"]] if d["part_id"] == p["part_id"]]
        if ds:
            out.append(_table(["defect", "kind", "angle deg", "z mm", "depth mm", "length mm",
                               "width mm", "area mm2", "frames"],
                              [[_num(d["defect_id"]), escape(d["kind"]), _num(d["angle_deg"], 2),
                               _num(d["z_mm"], 2), _num(d["depth_mm"]), _num(d["length_mm"], 2),
                               _num(d["width_mm"], 2), _num(d["area_mm2"], 2),
                               f"{d['frame_start']}&ndash;{d['frame_end']}"] for d in ds],
                              text_cols=2, cls="defects"))
        out.append("</div>")
    errors = [p for p in sel_parts if p["verdict"] == "error"]
    if errors:
        out.append(f"<h3>Parts not measured ({len(errors)})</h3>")
        out.append(_table(["part", "error"], [[escape(f"{p['lot_id']}/{p['part_id']}"),
                                               escape(p.get("error") or "")] for p in errors],
                          text_cols=2, cls="errors"))
    notes = sorted({p["notes"] for p in measured if p.get("notes")})
    if notes:
        out.append("<h3>Not judged</h3><ul>" + "".join(
            f"<li>{escape(n)} ({sum(p.get('notes') == n for p in measured)} part(s))</li>"
            for n in notes[:20]) + "</ul>")
    out.append(f"<h3>All parts ({len(sel_parts)})</h3>")
    out.append(_table(["part", "verdict", "diameter mm", "height mm", "roundness mm", "defects",
                       "valid"],
                      [[escape(f"{p['lot_id']}/{p['part_id']}"), _verdict(p["verdict"]),
                        _num(p.get("diameter_mm")), _num(p.get("height_mm")),
                        _num(p.get("roundness_mm")), _num(p.get("n_defects")),
                        _num(p.get("valid_fraction"), 3)] for p in sel_parts],
                      text_cols=2, cls="parts"))
    return "\n".join(out)


def build_report(results: str | Path, lot: str | None = None,
                 detector: str | None = None) -> str:
    """The report's HTML text."""
    results = as_root(results)
    keys = detectors_in(results)
    if detector is not None:
        from flows.compare import resolve_key
        keys = [resolve_key(results, detector)]
    if not keys:
        raise FileNotFoundError(f"{results}: no results (no tables/parts); run `stereolaser run` "
                                "first")
    sections = []
    for key in keys:
        all_lots = lots_of(results, key)
        lots = all_lots if lot is None else [l for l in all_lots if l == lot]
        if lots:
            sections.append(_section(results, key, lots, all_lots))
    if not sections:
        raise KeyError(f"no lot {lot!r} under {results}")
    title = "stereolaser report" + (f": lot {lot}" if lot else "")
    nav = " &middot; ".join(f'<a href="#{escape(k)}">{escape(k)}</a>' for k in keys)
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
            f"<title>{escape(title)}</title><style>{CSS}</style></head><body>"
            f"<h1>{escape(title)}</h1><p>Results: <code>{escape(str(results))}</code>. "
            f"Detectors: {nav}</p>" + "\n".join(sections) + CHECK_SCRIPT + "</body></html>")


def write_html_report(results: str | Path, lot: str | None = None,
                      detector: str | None = None) -> Path:
    return write_report(results, lot, build_report(results, lot, detector))
