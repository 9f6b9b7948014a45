"""A partial turn (fewer frames than pulses, contract section 1) is judged on
what it covers: form is not measured (a note says why), holes cut by its
first or last frame are neither extra nor missing, and ``golden`` warns."""
from __future__ import annotations

import pytest

from flows.part import make_golden, run_part
from flows.simulate import simulate_lot
from stages.frame.detect.registry import get_detector
from storage.scans.open import open_scans
from stages.render.presets import DEMO_PRODUCT
from storage.tables import read_committed, read_partition

PULSES = 400   # 0.9 deg a frame: holes resolved (at 120 pulses a frame is 13 mm)
FRAMES = 60    # 54 deg


@pytest.fixture(scope="module")
def partial(tmp_path_factory):
    base = tmp_path_factory.mktemp("partial")
    # judged as drum-demo, the spec of what this sampling resolves (the
    # production spec's 0.3 mm hole diameters are not)
    full = simulate_lot(base / "full", parts=1, pulses_per_rev=PULSES, seed=4,
                        highlights=False, defects=False, product=DEMO_PRODUCT, lot_id="L-FULL")
    cut = simulate_lot(base / "cut", parts=1, pulses_per_rev=PULSES, frames=FRAMES, seed=4,
                       highlights=False, defects=False, product=DEMO_PRODUCT)
    results = base / "results"
    det = get_detector("classical")
    make_golden(open_scans(full[0]), results, det, scheduler="synchronous")
    outcomes = [run_part(r, results, det, scheduler="synchronous")
                for path in cut for r in open_scans(path)]
    whole = run_part(open_scans(full[1])[0], results, det, scheduler="synchronous")
    return base, results, det, cut, outcomes, whole


def test_a_partial_turn_is_not_failed_for_its_form(partial):
    _, results, det, cut, outcomes, _ = partial
    assert [o.verdict for o in outcomes] == ["pass", "pass"], [o.detail for o in outcomes]
    for row in read_partition(results, "parts", det.key, "L-SIM").to_pylist():
        if row["part_id"] not in {p.name for p in cut}:
            continue
        assert row["verdict"] == "pass", row["reasons"]
        assert "not measured: partial turn (54 deg)" in row["notes"]
        assert "nan" not in (row["reasons"] or "")


def test_holes_cut_by_the_first_or_last_frame_are_neither_extra_nor_missing(partial):
    _, results, det, cut, _, _ = partial
    holes = read_committed(results, "holes", det.key, "L-SIM").to_pylist()
    assert holes, "the sector holds holes"
    by_part = {}
    for h in holes:
        by_part.setdefault(h["part_id"], []).append(h["status"])
    for part, statuses in by_part.items():
        if part not in {p.name for p in cut}:
            continue
        assert set(statuses) == {"ok"}, (part, statuses)


def test_golden_warns_on_a_partial_turn(partial, tmp_path):
    _, _, det, cut, _, _ = partial
    said = []
    make_golden(open_scans(cut[0]), tmp_path, det, scheduler="synchronous", warn=said.append)
    assert len(said) == 1 and "partial turn (54 deg of 360" in said[0]


def test_a_full_turn_reads_its_height_to_a_fraction_of_a_bin(partial):
    """The drum is 250.0 mm high; the map's 0.8 mm bins read 250.4 mm."""
    _, results, det, _, _, whole = partial
    (row,) = read_partition(results, "parts", det.key, "L-FULL").to_pylist()
    assert row["part_id"] == whole.part_id
    # within a row (0.39 mm) of the truth: the profiles' outermost rows
    assert abs(row["height_mm"] - 250.0) < 0.39, row["height_mm"]
    assert abs(row["height_mm"] - 250.4) > 0.1
    assert row["notes"] is None or "partial" not in row["notes"]


def test_a_golden_checked_against_itself_on_a_short_partial_turn_passes(tmp_path):
    """Twenty frames of the production spec's drum: nothing of the golden
    is a defect of itself (a hole's rim crossed by three profiles was
    once taken for a scratch)."""
    scans = simulate_lot(tmp_path / "scans", parts=0, frames=20, seed=0)
    det = get_detector("classical")
    reader = open_scans(scans[0])[0]
    make_golden([reader], tmp_path / "r", det, scheduler="synchronous")
    out = run_part(reader, tmp_path / "r", det, scheduler="synchronous")
    assert out.verdict == "pass", out.detail
