"""Lot statistics: counts, Pareto, capability and the p-chart."""
from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.product import default_product
from stages.lot.lotstats import (Limits, capability, lot_row, p_chart, parts_digest,
                             product_limits)


def part(pid, verdict, d=495.0, h=250.0, r=0.05, n=0, key="k"):
    return {"part_id": pid, "verdict": verdict, "diameter_mm": d, "height_mm": h,
            "roundness_mm": r, "n_defects": n, "run_key": key, "product": "drum"}


def test_capability_matches_the_textbook_formulas():
    rng = np.random.default_rng(0)
    x = rng.normal(10.0, 0.1, 200)
    cap = capability(x, Limits(9.5, 10.8))
    s = x.std(ddof=1)
    assert cap.n == 200 and cap.sigma == pytest.approx(s)
    assert cap.cp == pytest.approx(1.3 / (6 * s))
    assert cap.cpk == pytest.approx(min(10.8 - x.mean(), x.mean() - 9.5) / (3 * s))


def test_one_sided_limit_has_cpk_but_no_cp():
    cap = capability([0.1, 0.12, 0.09, 0.11], Limits(None, 0.3))
    assert math.isnan(cap.cp)
    assert cap.cpk == pytest.approx((0.3 - cap.mean) / (3 * cap.sigma))


@pytest.mark.parametrize("values", [[], [1.0], [2.0, 2.0, 2.0], [float("nan"), 1.0]])
def test_capability_is_nan_without_spread_never_infinite(values):
    cap = capability(values, Limits(0.0, 5.0))
    assert math.isnan(cap.cp) and math.isnan(cap.cpk)


def test_lot_row_counts_pareto_and_flags_small_lots():
    parts = [part("a", "pass"), part("b", "fail", n=2), part("c", "error", d=None, n=5),
             part("d", "fail", n=1)]
    defects = [{"part_id": "b", "kind": "dent"}, {"part_id": "b", "kind": "scratch"},
               {"part_id": "d", "kind": "dent"}, {"part_id": "c", "kind": "bump"}]
    holes = [{"part_id": "b", "status": "missing"}, {"part_id": "a", "status": "ok"}]
    row = lot_row("L", "det", parts, defects, holes, product_limits(default_product()))
    assert (row["parts"], row["passed"], row["failed"], row["errors"]) == (4, 1, 2, 1)
    assert row["yield"] == 0.25
    assert row["defects_per_unit"] == pytest.approx(3 / 3)  # the error part is not measured
    assert (row["n_dent"], row["n_scratch"], row["n_bump"], row["n_hole_missing"]) == (2, 1, 0, 1)
    assert row["pareto"] == "dent:2, hole_missing:1, scratch:1"
    assert row["diameter_mm_n"] == 3 and row["small_sample"] is True
    assert row["parts_digest"] == parts_digest(list(reversed(parts)))


def test_lot_row_capability_from_measured_parts_only():
    rng = np.random.default_rng(1)
    ds = rng.normal(495.0, 0.1, 40)
    parts = [part(f"p{i}", "pass", d=float(v)) for i, v in enumerate(ds)]
    parts.append(part("bad", "error", d=600.0))
    row = lot_row("L", "det", parts, limits=product_limits(default_product()))
    assert row["diameter_mm_n"] == 40 and row["small_sample"] is False
    assert row["diameter_mm_cp"] == pytest.approx(1.0 / (6 * ds.std(ddof=1)))


def test_p_chart_limits_follow_each_lot_size():
    lots = [{"lot_id": "A", "passed": 90, "failed": 10}, {"lot_id": "B", "passed": 45, "failed": 5},
            {"lot_id": "C", "passed": 60, "failed": 40}]
    pts = p_chart(lots)
    pbar = 55 / 250
    assert all(p["centre"] == pytest.approx(pbar) for p in pts)
    assert pts[0]["ucl"] == pytest.approx(pbar + 3 * math.sqrt(pbar * (1 - pbar) / 100))
    assert pts[1]["ucl"] > pts[0]["ucl"]  # the smaller lot has wider limits
    assert [p["out_of_control"] for p in pts] == [False, False, True]
    assert pts[0]["lcl"] >= 0.0


def test_the_golden_part_is_not_counted_in_its_lot():
    """The golden is a reference: its row is listed but neither its pass nor
    its defects and holes count toward the lot's yield and Pareto."""
    parts = [part("P1", "fail", n=1), {**part("G", "pass"), "golden": True}]
    defects = [{"part_id": "P1", "kind": "dent"}, {"part_id": "G", "kind": "bump"}]
    holes = [{"part_id": "G", "status": "extra"}]
    row = lot_row("L", "d", parts, defects, holes)
    assert (row["parts"], row["passed"], row["failed"], row["yield"]) == (1, 0, 1, 0.0)
    assert row["n_bump"] == 0 and row["n_hole_extra"] == 0 and row["n_dent"] == 1
    assert row["parts_digest"] == parts_digest(parts)
