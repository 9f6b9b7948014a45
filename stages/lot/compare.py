"""What changed between two detectors' results for the same parts.

Pure functions of table rows (dicts). A defect of detector B is the same as
one of detector A when both are of the same kind and lie within
``angle_tol_deg`` and ``z_tol_mm`` of each other (matched greedily, nearest
first); B's unmatched defects are *found*, A's unmatched ones *lost*. Holes are
matched the same way by place, whatever their status: a hole whose status
differs between A and B, or that only one of them lists, has *changed*.
Measurement shifts are B minus A.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

SHIFTED = ("diameter_mm", "height_mm", "roundness_mm", "valid_fraction")


@dataclass(frozen=True)
class MatchRule:
    angle_tol_deg: float = 1.0
    z_tol_mm: float = 3.0


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def match_defects(a: list[dict], b: list[dict], rule: MatchRule = MatchRule(),
                  same_kind: bool = True
                  ) -> tuple[list[tuple[dict, dict]], list[dict], list[dict]]:
    """(matched pairs, lost = only in A, found = only in B); rows with
    ``angle_deg`` and ``z_mm`` (and ``kind``, matched alike unless not
    ``same_kind``)."""
    cands = []
    for i, da in enumerate(a):
        for j, db in enumerate(b):
            if same_kind and da["kind"] != db["kind"]:
                continue
            dang = _angle_diff(da["angle_deg"], db["angle_deg"])
            dz = abs(da["z_mm"] - db["z_mm"])
            if dang <= rule.angle_tol_deg and dz <= rule.z_tol_mm:
                cands.append((dang / rule.angle_tol_deg + dz / rule.z_tol_mm, i, j))
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in sorted(cands):
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((a[i], b[j]))
    return (pairs, [d for i, d in enumerate(a) if i not in used_a],
            [d for j, d in enumerate(b) if j not in used_b])


def _shift(ra: dict | None, rb: dict | None, name: str) -> float:
    va = ra.get(name) if ra else None
    vb = rb.get(name) if rb else None
    if va is None or vb is None or not (math.isfinite(va) and math.isfinite(vb)):
        return float("nan")
    return float(vb - va)


def _by_part(a: list[dict], b: list[dict]) -> dict[tuple, tuple[list, list]]:
    out: dict[tuple, tuple[list, list]] = {}
    for side, rows in enumerate((a, b)):
        for r in rows:
            out.setdefault((r["lot_id"], r["part_id"]), ([], []))[side].append(r)
    return out


def compare_holes(a: list[dict], b: list[dict], rule: MatchRule = MatchRule()) -> dict:
    """A part's holes of A and B: counts by status on each side, how many
    changed (status differs at the same place, or listed by one side only)
    and the largest diameter shift of holes ``ok`` in both (mm)."""
    pairs, lost, found = match_defects(a, b, rule, same_kind=False)
    out = {f"holes_{s}_{side}": sum(h["status"] == s for h in rows)
           for s in ("missing", "extra") for side, rows in (("a", a), ("b", b))}
    out["holes_changed"] = (sum(p["status"] != q["status"] for p, q in pairs)
                            + len(lost) + len(found))
    shifts = [abs(q["diameter_mm"] - p["diameter_mm"]) for p, q in pairs
              if p["status"] == q["status"] == "ok" and p["diameter_mm"] is not None
              and q["diameter_mm"] is not None]
    out["hole_diameter_shift_mm_max"] = max(shifts, default=float("nan"))
    return out


def compare_parts(parts_a: list[dict], parts_b: list[dict], defects_a: list[dict],
                  defects_b: list[dict], rule: MatchRule = MatchRule(),
                  holes_a: list[dict] = (), holes_b: list[dict] = ()) -> list[dict]:
    """One row per (lot, part) in either result: verdicts, defect counts,
    defects found and lost (as ``kind@angle/z`` lists), holes by status and
    those that changed (``compare_holes``), and shifts."""
    key = lambda r: (r["lot_id"], r["part_id"])  # noqa: E731
    pa_, pb_ = {key(r): r for r in parts_a}, {key(r): r for r in parts_b}
    by_part = _by_part(list(defects_a), list(defects_b))
    holes_by_part = _by_part(list(holes_a), list(holes_b))
    rows = []
    for k in sorted(set(pa_) | set(pb_)):
        ra, rb = pa_.get(k), pb_.get(k)
        da, db = by_part.get(k, ([], []))
        pairs, lost, found = match_defects(da, db, rule)
        va, vb = (ra or {}).get("verdict"), (rb or {}).get("verdict")
        row = {"lot_id": k[0], "part_id": k[1], "verdict_a": va, "verdict_b": vb,
               "verdict_changed": bool(ra and rb and va != vb),
               "n_defects_a": len(da), "n_defects_b": len(db), "defects_matched": len(pairs),
               "defects_found": len(found), "defects_lost": len(lost),
               "found": "; ".join(_describe(d) for d in found) or None,
               "lost": "; ".join(_describe(d) for d in lost) or None,
               "depth_shift_mm_max": max((abs(q["depth_mm"] - p["depth_mm"]) for p, q in pairs),
                                         default=float("nan"))}
        row.update(compare_holes(*holes_by_part.get(k, ([], [])), rule))
        row.update({f"{n}_shift": _shift(ra, rb, n) for n in SHIFTED})
        rows.append(row)
    return rows


def _describe(d: dict) -> str:
    return f"{d['kind']}@{d['angle_deg']:.1f}deg/{d['z_mm']:.1f}mm/{d['depth_mm'] * 1000:+.0f}um"


def compare_lots(rows: list[dict]) -> list[dict]:
    """Per lot: parts in both, verdict changes by direction, defects found
    and lost, yields of A and B over the parts both judged, mean shifts."""
    out = []
    for lot in sorted({r["lot_id"] for r in rows}):
        rs = [r for r in rows if r["lot_id"] == lot]
        both = [r for r in rs if r["verdict_a"] and r["verdict_b"]]

        def moved(x: str, y: str) -> int:
            return sum(r["verdict_a"] == x and r["verdict_b"] == y for r in both)

        def mean(name: str) -> float:
            v = [r[name] for r in both if math.isfinite(r[name])]
            return sum(v) / len(v) if v else float("nan")

        out.append({"lot_id": lot, "parts_a": sum(bool(r["verdict_a"]) for r in rs),
                    "parts_b": sum(bool(r["verdict_b"]) for r in rs), "parts_both": len(both),
                    "verdicts_changed": sum(r["verdict_changed"] for r in both),
                    "pass_to_fail": moved("pass", "fail"), "fail_to_pass": moved("fail", "pass"),
                    "to_error": sum(r["verdict_b"] == "error" != r["verdict_a"] for r in both),
                    "from_error": sum(r["verdict_a"] == "error" != r["verdict_b"] for r in both),
                    "defects_found": sum(r["defects_found"] for r in both),
                    "defects_lost": sum(r["defects_lost"] for r in both),
                    "holes_changed": sum(r["holes_changed"] for r in both),
                    "yield_a": (sum(r["verdict_a"] == "pass" for r in both) / len(both)
                                if both else float("nan")),
                    "yield_b": (sum(r["verdict_b"] == "pass" for r in both) / len(both)
                                if both else float("nan")),
                    **{f"{n}_shift_mean": mean(f"{n}_shift") for n in SHIFTED}})
    return out
