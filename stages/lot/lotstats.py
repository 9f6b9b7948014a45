"""Lot statistics from the rows of a lot's parts, defects and holes.

Pure functions of table rows (dicts) and a product's limits:

- ``lot_row``: the ``lots`` row: counts, yield, defects per unit, a Pareto of
  defect kinds, and for each characteristic with limits its mean, sigma, Cp
  and Cpk.
- ``capability``: Cp and Cpk of a sample against its limits.
- ``p_chart``: the fraction of nonconforming parts per lot with 3-sigma
  limits for each lot's size (a p-chart across lots).

Capability is computed from the lot's measured parts with the sample
standard deviation (ddof = 1) over the whole lot: with one inspection per
part there are no rational subgroups, so strictly these are Pp and Ppk; the
quality literature and most users call them Cp and Cpk. Fewer than
``MIN_CAPABILITY_PARTS`` parts flags the figures as indicative only.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from schemas.tables import CHARACTERISTICS, PARETO_KINDS

#: Below this many measured parts Cp and Cpk are flagged (AIAG: 30 or more).
MIN_CAPABILITY_PARTS = 30


@dataclass(frozen=True)
class Limits:
    """Lower and upper specification limits (either may be None)."""

    lsl: float | None
    usl: float | None


def product_limits(spec) -> dict[str, Limits]:
    """Each characteristic's limits from a ``ProductSpec``; roundness has an
    upper limit only (its natural lower bound, zero, is not a limit)."""
    d, h = spec.diameter, spec.height
    return {"diameter_mm": Limits(d.nominal_mm - d.tolerance_mm, d.nominal_mm + d.tolerance_mm),
            "height_mm": Limits(h.nominal_mm - h.tolerance_mm, h.nominal_mm + h.tolerance_mm),
            "roundness_mm": Limits(None, spec.roundness_max_mm)}


@dataclass(frozen=True)
class Capability:
    n: int
    mean: float
    sigma: float
    cp: float
    cpk: float


def capability(values, limits: Limits) -> Capability:
    """Mean, sample sigma, Cp = (USL - LSL) / 6 sigma and Cpk = the nearer
    limit's distance from the mean over 3 sigma. A one-sided limit has no
    Cp (NaN) and its Cpk from that side; fewer than two values or zero
    spread give NaN (never an infinite capability)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = int(x.size)
    nan = float("nan")
    if n == 0:
        return Capability(0, nan, nan, nan, nan)
    mean = float(x.mean())
    sigma = float(x.std(ddof=1)) if n > 1 else nan
    if not (sigma > 0):
        return Capability(n, mean, sigma, nan, nan)
    cp = nan
    if limits.lsl is not None and limits.usl is not None:
        cp = (limits.usl - limits.lsl) / (6 * sigma)
    sides = []
    if limits.usl is not None:
        sides.append((limits.usl - mean) / (3 * sigma))
    if limits.lsl is not None:
        sides.append((mean - limits.lsl) / (3 * sigma))
    cpk = min(sides) if sides else nan
    return Capability(n, mean, sigma, float(cp), float(cpk))


def parts_digest(parts: list[dict]) -> str:
    """A short hash of which parts (and which run of each) a lot row
    summarises: a reader compares it with the parts table to see whether the
    summary is current."""
    items = sorted(f"{p['part_id']}:{p.get('run_key') or ''}:{p['verdict']}" for p in parts)
    return hashlib.sha256("\n".join(items).encode()).hexdigest()[:16]


def pareto(parts: list[dict], defects: list[dict], holes: list[dict]) -> dict[str, int]:
    """Counts of each defect kind and hole finding over the measured parts."""
    measured = {p["part_id"] for p in parts if p["verdict"] != "error"}
    counts = dict.fromkeys(PARETO_KINDS, 0)
    for d in defects:
        if d["part_id"] in measured and d["kind"] in counts:
            counts[d["kind"]] += 1
    for h in holes:
        if h["part_id"] not in measured:
            continue
        if h["status"] in ("missing", "extra"):
            counts[f"hole_{h['status']}"] += 1
    return counts


def lot_row(lot_id: str, detector: str, parts: list[dict], defects: list[dict] = (),
            holes: list[dict] = (), limits: dict[str, Limits] | None = None) -> dict:
    """The ``lots`` row of a lot.

    Yield is passed / parts: an unmeasured (error) part is not a good part.
    The golden part (parts rows with ``golden`` true) is a reference, not a
    product of the lot: it is left out of every count and statistic (the
    digest still covers every row). Defects per unit are over the measured
    parts. ``limits`` (from ``product_limits``) enables the capability
    columns; without limits they are NaN.
    """
    digest = parts_digest(parts)
    golden = {p["part_id"] for p in parts if p.get("golden")}
    parts = [p for p in parts if p["part_id"] not in golden]
    defects = [d for d in defects if d.get("part_id") not in golden]
    holes = [h for h in holes if h.get("part_id") not in golden]
    n = len(parts)
    passed = sum(p["verdict"] == "pass" for p in parts)
    failed = sum(p["verdict"] == "fail" for p in parts)
    errors = sum(p["verdict"] == "error" for p in parts)
    measured = [p for p in parts if p["verdict"] != "error"]
    counts = pareto(parts, list(defects), list(holes))
    n_defects = sum(int(p.get("n_defects") or 0) for p in measured)
    row = {"lot_id": lot_id, "detector": detector, "parts": n, "passed": passed,
           "failed": failed, "errors": errors, "yield": passed / n if n else float("nan"),
           "defects_per_unit": n_defects / len(measured) if measured else float("nan")}
    row.update({f"n_{k}": v for k, v in counts.items()})
    ranked = sorted(((v, k) for k, v in counts.items() if v), key=lambda t: (-t[0], t[1]))
    row["pareto"] = ", ".join(f"{k}:{v}" for v, k in ranked) or None
    for name in CHARACTERISTICS:
        lim = (limits or {}).get(name)
        cap = capability([p.get(name) for p in measured], lim) if lim else \
            Capability(0, float("nan"), float("nan"), float("nan"), float("nan"))
        row.update({f"{name}_n": cap.n, f"{name}_mean": cap.mean, f"{name}_sigma": cap.sigma,
                    f"{name}_cp": cap.cp, f"{name}_cpk": cap.cpk})
    row["small_sample"] = len(measured) < MIN_CAPABILITY_PARTS
    row["parts_digest"] = digest
    return row


def p_chart(lots: list[dict]) -> list[dict]:
    """A p-chart across lots: per lot the fraction nonconforming p = failed /
    (passed + failed) (error parts are unjudged, not nonconforming), the
    centre line p-bar over all lots, and the 3-sigma limits for the lot's
    size, ``out_of_control`` where p lies outside them. Lots keep their
    order (sort them by time before)."""
    judged = [(r["lot_id"], int(r["passed"]) + int(r["failed"]), int(r["failed"])) for r in lots]
    total = sum(n for _, n, _ in judged)
    pbar = sum(f for _, _, f in judged) / total if total else float("nan")
    out = []
    for lot, n, f in judged:
        p = f / n if n else float("nan")
        if n and math.isfinite(pbar):
            s = math.sqrt(pbar * (1 - pbar) / n)
            ucl, lcl = min(1.0, pbar + 3 * s), max(0.0, pbar - 3 * s)
        else:
            ucl = lcl = float("nan")
        out.append({"lot_id": lot, "n": n, "p": p, "centre": pbar, "ucl": ucl, "lcl": lcl,
                    "out_of_control": bool(n and (p > ucl or p < lcl))})
    return out
