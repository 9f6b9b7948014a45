"""Charts for the report as inline SVG text (no plotting library, nothing
fetched when the report is opened).

Pure functions: numbers in, an ``<svg>`` string out. Each chart has a
``<title>`` and a ``data-chart`` attribute naming its kind, so a test can
find it in the rendered page.
"""
from __future__ import annotations

import math
from html import escape

import numpy as np

W, H = 520, 260
PAD_L, PAD_R, PAD_T, PAD_B = 56, 16, 28, 44
BAR = "#3b6ea8"
LIMIT = "#c0392b"


def _frame(kind: str, title: str, body: list[str]) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" '
            f'viewBox="0 0 {W} {H}" data-chart="{kind}" role="img">'
            f"<title>{escape(title)}</title>"
            f'<rect width="{W}" height="{H}" fill="#fff"/>'
            f'<text x="{W / 2}" y="18" text-anchor="middle" font-size="13" '
            f'font-family="sans-serif">{escape(title)}</text>' + "".join(body) + "</svg>")


def _axes(ymax: float, ylabel: str) -> list[str]:
    x0, y0, y1 = PAD_L, H - PAD_B, PAD_T
    out = [f'<line x1="{x0}" y1="{y0}" x2="{W - PAD_R}" y2="{y0}" stroke="#333"/>',
           f'<line x1="{x0}" y1="{y0}" x2="{x0}" y2="{y1}" stroke="#333"/>',
           f'<text x="14" y="{(y0 + y1) / 2}" font-size="11" font-family="sans-serif" '
           f'transform="rotate(-90 14 {(y0 + y1) / 2})" text-anchor="middle">'
           f"{escape(ylabel)}</text>"]
    for frac in (0.0, 0.5, 1.0):
        y = y0 - frac * (y0 - y1)
        out.append(f'<text x="{x0 - 4}" y="{y + 4:.1f}" font-size="10" text-anchor="end" '
                   f'font-family="sans-serif">{_fmt(ymax * frac)}</text>')
    return out


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "-"
    if v == 0:
        return "0"
    return f"{v:.1f}" if abs(v) >= 100 else f"{v:.3g}"


def _empty(kind: str, title: str, why: str) -> str:
    return _frame(kind, title, [f'<text x="{W / 2}" y="{H / 2}" text-anchor="middle" '
                                f'font-size="12" font-family="sans-serif" fill="#777">'
                                f"{escape(why)}</text>"])


def histogram(values, title: str, unit: str, lsl: float | None = None,
              usl: float | None = None, bins: int = 20) -> str:
    """A histogram of ``values`` with the specification limits as red lines
    (the x range covers both the data and the limits)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return _empty("histogram", title, "no measured parts")
    lo = min([x.min()] + [v for v in (lsl, usl) if v is not None])
    hi = max([x.max()] + [v for v in (lsl, usl) if v is not None])
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    span = hi - lo
    lo, hi = lo - 0.05 * span, hi + 0.05 * span
    counts, edges = np.histogram(x, bins=bins, range=(lo, hi))
    ymax = max(1, int(counts.max()))
    x0, x1, y0, y1 = PAD_L, W - PAD_R, H - PAD_B, PAD_T

    def sx(v: float) -> float:
        return x0 + (v - lo) / (hi - lo) * (x1 - x0)

    body = _axes(ymax, "parts")
    for c, e0, e1 in zip(counts, edges[:-1], edges[1:]):
        if c:
            h = c / ymax * (y0 - y1)
            body.append(f'<rect x="{sx(e0):.1f}" y="{y0 - h:.1f}" width="{sx(e1) - sx(e0) - 1:.1f}"'
                        f' height="{h:.1f}" fill="{BAR}"/>')
    for name, v in (("LSL", lsl), ("USL", usl)):
        if v is not None:
            body.append(f'<line x1="{sx(v):.1f}" y1="{y1}" x2="{sx(v):.1f}" y2="{y0}" '
                        f'stroke="{LIMIT}" stroke-width="2" stroke-dasharray="5,3"/>'
                        f'<text x="{sx(v):.1f}" y="{y1 + 10}" font-size="10" fill="{LIMIT}" '
                        f'text-anchor="middle" font-family="sans-serif">{name}</text>')
    for v in (lo, (lo + hi) / 2, hi):
        body.append(f'<text x="{sx(v):.1f}" y="{y0 + 14}" font-size="10" text-anchor="middle" '
                    f'font-family="sans-serif">{_fmt(v)}</text>')
    body.append(f'<text x="{(x0 + x1) / 2}" y="{H - 8}" font-size="11" text-anchor="middle" '
                f'font-family="sans-serif">{escape(unit)} (n = {x.size})</text>')
    return _frame("histogram", title, body)


def pareto(counts: dict[str, int], title: str = "Pareto of findings") -> str:
    """Bars by count, largest first, with the cumulative share as a line."""
    items = sorted(((v, k) for k, v in counts.items() if v), key=lambda t: (-t[0], t[1]))
    if not items:
        return _empty("pareto", title, "no defects or hole findings")
    total = sum(v for v, _ in items)
    ymax = items[0][0]
    x0, x1, y0, y1 = PAD_L, W - PAD_R - 24, H - PAD_B, PAD_T
    step = (x1 - x0) / len(items)
    body = _axes(ymax, "count")
    cum, pts = 0, []
    for i, (v, k) in enumerate(items):
        h = v / ymax * (y0 - y1)
        bx = x0 + i * step + step * 0.15
        body.append(f'<rect x="{bx:.1f}" y="{y0 - h:.1f}" width="{step * 0.7:.1f}" '
                    f'height="{h:.1f}" fill="{BAR}"/>'
                    f'<text x="{bx + step * 0.35:.1f}" y="{y0 + 14}" font-size="10" '
                    f'text-anchor="middle" font-family="sans-serif">{escape(k)}</text>'
                    f'<text x="{bx + step * 0.35:.1f}" y="{y0 - h - 3:.1f}" font-size="10" '
                    f'text-anchor="middle" font-family="sans-serif">{v}</text>')
        cum += v
        pts.append(f"{x0 + (i + 0.5) * step:.1f},{y0 - cum / total * (y0 - y1):.1f}")
    body.append(f'<polyline points="{" ".join(pts)}" fill="none" stroke="{LIMIT}" '
                f'stroke-width="2"/>'
                f'<text x="{W - PAD_R}" y="{y1 + 4}" font-size="10" text-anchor="end" '
                f'fill="{LIMIT}" font-family="sans-serif">100%</text>')
    return _frame("pareto", title, body)


def p_chart(points: list[dict], title: str = "p-chart: fraction nonconforming per lot") -> str:
    """Per lot p with the centre line and each lot's 3-sigma limits
    (``stages.lot.lotstats.p_chart`` rows); out-of-control lots in red."""
    pts = [p for p in points if p["n"]]
    if not pts:
        return _empty("p-chart", title, "no judged parts")
    ymax = max(max(p["p"] for p in pts), max(p["ucl"] for p in pts), 0.05)
    x0, x1, y0, y1 = PAD_L, W - PAD_R, H - PAD_B, PAD_T
    step = (x1 - x0) / len(pts)

    def sy(v: float) -> float:
        return y0 - v / ymax * (y0 - y1)

    body = _axes(ymax, "fraction nonconforming")
    centre = pts[0]["centre"]
    body.append(f'<line x1="{x0}" y1="{sy(centre):.1f}" x2="{x1}" y2="{sy(centre):.1f}" '
                f'stroke="#2c7" stroke-width="1.5"/>')
    ucl = " ".join(f"{x0 + i * step:.1f},{sy(p['ucl']):.1f} {x0 + (i + 1) * step:.1f},"
                   f"{sy(p['ucl']):.1f}" for i, p in enumerate(pts))
    lcl = " ".join(f"{x0 + i * step:.1f},{sy(p['lcl']):.1f} {x0 + (i + 1) * step:.1f},"
                   f"{sy(p['lcl']):.1f}" for i, p in enumerate(pts))
    body.append(f'<polyline points="{ucl}" fill="none" stroke="{LIMIT}" stroke-dasharray="4,3"/>')
    body.append(f'<polyline points="{lcl}" fill="none" stroke="{LIMIT}" stroke-dasharray="4,3"/>')
    line = " ".join(f"{x0 + (i + 0.5) * step:.1f},{sy(p['p']):.1f}" for i, p in enumerate(pts))
    body.append(f'<polyline points="{line}" fill="none" stroke="{BAR}" stroke-width="1.5"/>')
    for i, p in enumerate(pts):
        cx = x0 + (i + 0.5) * step
        colour = LIMIT if p["out_of_control"] else BAR
        body.append(f'<circle cx="{cx:.1f}" cy="{sy(p["p"]):.1f}" r="4" fill="{colour}">'
                    f'<title>{escape(p["lot_id"])}: p = {p["p"]:.3f} (n = {p["n"]})</title>'
                    f"</circle>")
        if len(pts) <= 12:
            body.append(f'<text x="{cx:.1f}" y="{y0 + 14}" font-size="9" text-anchor="middle" '
                        f'font-family="sans-serif">{escape(p["lot_id"][-10:])}</text>')
    return _frame("p-chart", title, body)
