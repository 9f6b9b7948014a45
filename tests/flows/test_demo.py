"""The demo judges what its rig resolves: its lot's defects are drawn within
what the drum-demo spec judges, the spec says so, and a failed part's console
line names its first reason."""
from __future__ import annotations

import pytest

from flows.part import PartResult
from schemas.product import default_product
from stages.render.lot import plan_lot
from stages.render.presets import DEMO, DEMO_DEFECTS, DEMO_PRODUCT, default_ambient, default_drum


def test_the_demo_spec_judges_no_finer_than_the_demo_rig_samples():
    spec = default_product(DEMO_PRODUCT)
    arc_mm = 3.14159 * 495.0 / DEMO.pulses_per_rev   # 3.9 mm a frame
    for rule in spec.defects.values():
        assert rule.min_length_mm >= 10 * arc_mm - 1.0   # the 10-profile rule
    assert not spec.holes.judge_diameter
    assert "400 pulses" in spec.description and "not hole diameters" in spec.description


@pytest.mark.parametrize("seed", range(8))
def test_every_demo_defect_is_one_the_demo_spec_judges(seed):
    spec = default_product(DEMO_PRODUCT)
    plans = plan_lot(3, seed, default_drum(), default_ambient(), DEMO_DEFECTS)
    assert plans[0].golden and not plans[0].drum.defects
    for plan in plans[1:]:
        for d in plan.drum.defects:
            rule = spec.defects[d.kind]
            assert abs(d.depth_mm) > 1.4 * rule.max_depth_mm
            assert d.length_mm >= rule.min_length_mm + 10.0
            assert d.kind == "scratch" or d.width_mm >= rule.min_width_mm


def test_the_default_demo_lot_has_a_clean_part_and_parts_with_defects():
    plans = plan_lot(3, 0, default_drum(), default_ambient(), DEMO_DEFECTS)[1:]
    assert any(not p.drum.defects for p in plans) and sum(bool(p.drum.defects) for p in plans) >= 2


def test_a_failed_part_s_console_line_gives_its_first_reason():
    res = PartResult("L", "P", "fail", None, 0, reason="3 holes missing (at most 0)")
    assert res.detail == "0 defect(s); 3 holes missing (at most 0)"
    assert PartResult("L", "P", "pass", None, 0).detail == "0 defect(s)"
    assert PartResult("L", "P", "error", "frame 3: unreadable", 0).detail == "frame 3: unreadable"


def test_clean_parts_of_the_demo_rig_pass_with_every_hole_in_place(tmp_path):
    """At the demo's 3.9 mm a frame a 5 mm hole crosses one or two profiles
    and its gap's outline is often no hole's: a clean part still has every
    hole of its golden in place and passes (a quarter turn, two parts)."""
    from flows.lot import run_lot
    from flows.part import make_golden
    from flows.simulate import simulate_lot
    from stages.frame.detect.registry import get_detector
    from storage.scans import open_scans
    from storage.tables import read_table

    simulate_lot(tmp_path / "scans", parts=2, lot_id="L-H", seed=3, preset_name="demo",
                 frames=100, defects=False, product=DEMO_PRODUCT)
    readers = open_scans(tmp_path / "scans")
    det = get_detector("classical")
    make_golden([r for r in readers if r.manifest.part_id.startswith("G-")], tmp_path / "r", det)
    results = run_lot(readers, tmp_path / "r", det, say=lambda line: None).results
    assert [r.verdict for r in results] == ["pass"] * 3, [r.detail for r in results]
    holes = read_table(tmp_path / "r", "holes").to_pylist()
    assert holes and all(h["status"] == "ok" for h in holes)


def test_the_demo_checks_each_verdict_against_its_simulated_truth():
    from flows.demo import DemoOutcome, truth_check

    parts = [PartResult("L", "G", "pass", None, 0), PartResult("L", "D1", "fail", None, 2),
             PartResult("L", "D2", "pass", None, 0), PartResult("L", "D3", "fail", None, 1),
             PartResult("L", "X", "pass", None, 0)]
    dent = {"kind": "dent", "depth_mm": -0.2}
    out = truth_check(parts, {"G": [], "D1": [dent], "D2": [dent], "D3": []})
    assert out[0] == "D2: pass, but the truth says fail (injected defects: dent -0.200 mm)"
    assert out[1].startswith("D3: fail, but the truth says pass")
    assert out[2] == "X: no simulated truth to check against" and len(out) == 3
    assert not DemoOutcome(parts=parts, unexpected=out).ok
    assert DemoOutcome(parts=parts[:2]).ok
