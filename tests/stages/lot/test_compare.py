"""Comparing two detectors' rows."""
from __future__ import annotations

import math

from stages.lot.compare import compare_lots, compare_parts, match_defects


def d(kind, angle, z, depth=-0.05, pid="p1"):
    return {"lot_id": "L", "part_id": pid, "kind": kind, "angle_deg": angle, "z_mm": z,
            "depth_mm": depth}


def p(pid, verdict, dia=495.0):
    return {"lot_id": "L", "part_id": pid, "verdict": verdict, "diameter_mm": dia,
            "height_mm": 250.0, "roundness_mm": 0.1, "valid_fraction": 0.99}


def test_match_pairs_nearest_of_the_same_kind_across_the_wrap():
    a = [d("dent", 359.6, 100.0), d("bump", 10.0, 50.0), d("dent", 200.0, 20.0)]
    b = [d("dent", 0.2, 101.0, depth=-0.06), d("dent", 10.0, 50.0), d("dent", 200.5, 21.0)]
    pairs, lost, found = match_defects(a, b)
    assert len(pairs) == 2
    assert [x["kind"] for x in lost] == ["bump"] and [x["angle_deg"] for x in found] == [10.0]


def test_compare_parts_and_lots():
    parts_a = [p("p1", "pass"), p("p2", "fail"), p("p3", "error", dia=None)]
    parts_b = [p("p1", "fail", dia=495.01), p("p2", "fail"), p("p3", "pass")]
    rows = compare_parts(parts_a, parts_b, [d("dent", 5, 5, pid="p2")],
                         [d("dent", 5, 5, -0.07, pid="p2"), d("scratch", 90, 80, pid="p1")])
    by = {r["part_id"]: r for r in rows}
    assert by["p1"]["verdict_changed"] and by["p1"]["defects_found"] == 1
    assert math.isclose(by["p1"]["diameter_mm_shift"], 0.01, abs_tol=1e-9)
    assert by["p2"]["defects_matched"] == 1 and math.isclose(by["p2"]["depth_shift_mm_max"], 0.02)
    assert math.isnan(by["p3"]["diameter_mm_shift"])
    (lot,) = compare_lots(rows)
    assert (lot["pass_to_fail"], lot["fail_to_pass"], lot["from_error"]) == (1, 0, 1)
    assert lot["verdicts_changed"] == 2 and lot["defects_found"] == 1
    assert lot["yield_a"] == 1 / 3 and lot["yield_b"] == 1 / 3


def h(angle, z, status="ok", dia=5.0, pid="p1"):
    return {"lot_id": "L", "part_id": pid, "angle_deg": angle, "z_mm": z, "status": status,
            "diameter_mm": dia if status != "missing" else None}


def test_compare_counts_holes_that_changed():
    """A hole missing in B where A found it, an extra hole only B lists and
    a diameter shift of a hole both found: compare sees all three."""
    parts = [p("p1", "pass")]
    holes_a = [h(10, 28), h(20, 44, dia=5.0), h(30, 60)]
    holes_b = [h(10, 28), h(20.1, 44, dia=5.2), h(30, 60, "missing"), h(200, 90, "extra")]
    (row,) = compare_parts(parts, parts, [], [], holes_a=holes_a, holes_b=holes_b)
    assert row["holes_changed"] == 2
    assert (row["holes_missing_a"], row["holes_missing_b"]) == (0, 1)
    assert (row["holes_extra_a"], row["holes_extra_b"]) == (0, 1)
    assert math.isclose(row["hole_diameter_shift_mm_max"], 0.2)
    (lot,) = compare_lots([row])
    assert lot["holes_changed"] == 2
    same = compare_parts(parts, parts, [], [], holes_a=holes_a, holes_b=holes_a)[0]
    assert same["holes_changed"] == 0 and same["hole_diameter_shift_mm_max"] == 0.0
