"""Product specs from TOML, their validation, and the verdict against them."""
from __future__ import annotations

import tomllib
from types import SimpleNamespace as NS

import pytest

from schemas.errors import SchemaError
from schemas.product import PRODUCT_FORMAT, default_product, loads_product, parse_product
from stages.part.verdict import judge

MINIMAL = f"""
format = "{PRODUCT_FORMAT}"
name = "can"
diameter = {{ nominal_mm = 73.0, tolerance_mm = 0.2 }}
height = {{ nominal_mm = 125.0, tolerance_mm = 0.5 }}
roundness = {{ max_mm = 0.1 }}
[defects]
dent = {{ max_depth_mm = 0.03 }}
bump = {{ max_depth_mm = 0.07 }}
scratch = {{ max_depth_mm = 0.05, min_length_mm = 5.0 }}
[[holes.nominal]]
angle_deg = 90.0
z_mm = 10.0
"""


def doc():
    return tomllib.loads(MINIMAL)


def test_default_drum():
    spec = default_product()
    assert spec.name == "drum"
    assert spec.diameter.nominal_mm == 495.0 and spec.height.nominal_mm == 250.0
    assert spec.band_z_mm == (28.0, 124.0, 204.0)
    assert set(spec.defects) == {"dent", "bump", "scratch"}
    assert spec.source.endswith("drum.toml")


def test_minimal_with_defaults():
    spec = loads_product(MINIMAL, "can.toml")
    assert spec.band_z_mm == () and spec.band_width_mm == 2.0
    assert spec.defects["scratch"].min_length_mm == 5.0
    assert spec.defects["dent"].min_width_mm == 0.0
    assert spec.holes.nominal[0].angle_deg == 90.0 and spec.holes.nominal[0].diameter_mm is None


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("height"), "height"),
    (lambda d: d["diameter"].update(nominal_mm=-1), "diameter.nominal_mm"),
    (lambda d: d["defects"]["dent"].update(max_depth_mm="x"), "defects.dent.max_depth_mm"),
    (lambda d: d["defects"].pop("bump"), "defects.bump"),
    (lambda d: d["defects"].update(crack={}), "defects.crack"),
    (lambda d: d.update(format="other/1"), "format"),
    (lambda d: d["holes"]["nominal"][0].pop("z_mm"), "holes.nominal[0].z_mm"),
    (lambda d: d.update(holes={"max_extra": -1}), "holes.max_extra"),
])
def test_errors_name_file_and_field(edit, field):
    d = doc()
    edit(d)
    with pytest.raises(SchemaError) as e:
        parse_product(d, "products/can.toml")
    assert e.value.source == "products/can.toml" and e.value.field == field
    assert str(e.value).startswith(f"products/can.toml: {field}: ")


def test_bad_toml_names_file():
    with pytest.raises(SchemaError, match="^x.toml: not valid TOML"):
        loads_product("name = = 1", "x.toml")


def test_verdict():
    spec = loads_product(MINIMAL, "can.toml")
    assert judge(spec, 73.1, 125.2, 0.05).verdict == "pass"
    v = judge(spec, 73.5, 125.2, 0.2)
    assert v.verdict == "fail" and len(v.reasons) == 2
    assert "diameter" in v.reasons[0] and "roundness" in v.reasons[1]
    dent = NS(kind="dent", depth_mm=-0.04, length_mm=8.0, width_mm=8.0)
    short_scratch = NS(kind="scratch", depth_mm=-0.2, length_mm=2.0, width_mm=0.3)
    v = judge(spec, 73.0, 125.0, 0.05, [dent, short_scratch])
    assert v.verdict == "fail" and len(v.reasons) == 1 and v.reasons[0].startswith("dent 0")
    holes = [NS(status="ok", diameter_ok=False), NS(status="missing"), NS(status="extra")]
    assert len(judge(spec, 73.0, 125.0, 0.05, holes=holes).reasons) == 3
    assert judge(spec, float("nan"), 125.0, 0.05).verdict == "fail"


def _hole(ok=True):
    from types import SimpleNamespace
    return SimpleNamespace(status="ok", diameter_ok=ok)


def test_hole_diameters_judged_only_when_the_measurement_resolves_the_tolerance():
    from stages.part.verdict import diameter_spread_mm

    spec = default_product()
    holes = [_hole(False)] + [_hole(True)] * 9
    tight = diameter_spread_mm([0.01, -0.02, 0.03, 0.0, -0.01, 0.02, 0.35])
    loose = diameter_spread_mm([0.5, -0.6, 0.2, -0.3, 0.7, -0.4, 0.1])
    assert 3 * tight < spec.holes.diameter_tol_mm < 3 * loose
    v = judge(spec, 495.0, 250.0, 0.05, (), holes, hole_spread_mm=tight)
    assert v.verdict == "fail" and "off their diameter" in v.reasons[0] and not v.notes
    v = judge(spec, 495.0, 250.0, 0.05, (), holes, hole_spread_mm=loose, sampling_note=" (x)")
    assert v.verdict == "pass" and "not judged" in v.notes[0] and v.notes[0].endswith("(x)")
    assert diameter_spread_mm([0.1, 0.2]) != diameter_spread_mm([0.1, 0.2])  # NaN: too few


def test_the_demo_spec_says_what_it_judges_and_leaves_hole_diameters_out():
    from schemas.product import default_product
    from stages.part.verdict import judge

    spec = default_product("drum-demo")
    assert spec.name == "drum-demo" and "400 pulses" in spec.description
    assert not spec.holes.judge_diameter and default_product("drum").holes.judge_diameter

    class H:
        status, diameter_ok = "ok", False
    v = judge(spec, 495.0, 250.0, 0.01, holes=[H()] * 30)
    assert v.verdict == "pass" and any("hole diameters not judged" in n for n in v.notes)
    assert judge(default_product("drum"), 495.0, 250.0, 0.01, holes=[H()] * 30).verdict == "fail"
