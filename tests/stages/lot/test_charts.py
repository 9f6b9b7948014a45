"""SVG charts are well-formed and show what they are given."""
from __future__ import annotations

import xml.etree.ElementTree as ET

from stages.lot import charts

NS = "{http://www.w3.org/2000/svg}"


def parse(svg: str) -> ET.Element:
    return ET.fromstring(svg)


def test_histogram_draws_bars_and_both_limits():
    root = parse(charts.histogram([1.0, 1.1, 1.2, 1.2, 5.0], "d <&> x", "mm", 0.5, 6.0))
    assert root.get("data-chart") == "histogram"
    assert len(root.findall(f"{NS}rect")) >= 1 + 3  # background + bars
    texts = [t.text for t in root.iter(f"{NS}text")]
    assert "LSL" in texts and "USL" in texts and "d <&> x" in texts


def test_pareto_orders_by_count():
    root = parse(charts.pareto({"dent": 2, "scratch": 7, "bump": 0}))
    labels = [t.text for t in root.iter(f"{NS}text") if t.text in ("dent", "scratch", "bump")]
    assert labels == ["scratch", "dent"]


def test_p_chart_marks_out_of_control_lots():
    pts = [{"lot_id": "A", "n": 10, "p": 0.1, "centre": 0.2, "ucl": 0.5, "lcl": 0.0,
            "out_of_control": False},
           {"lot_id": "B", "n": 10, "p": 0.9, "centre": 0.2, "ucl": 0.5, "lcl": 0.0,
            "out_of_control": True}]
    root = parse(charts.p_chart(pts))
    fills = [c.get("fill") for c in root.iter(f"{NS}circle")]
    assert fills == [charts.BAR, charts.LIMIT]


def test_empty_inputs_say_so():
    for svg in (charts.histogram([], "t", "mm"), charts.pareto({}), charts.p_chart([])):
        assert parse(svg).get("data-chart") and "no " in svg
