"""``stereolaser.scan/1``: the contract's manifest parses, round-trips, and
every refusal names the manifest and the field."""
from __future__ import annotations

import copy
import json
import math

import pytest

from schemas.calibration import StereoCalibration
from schemas.errors import SchemaError
from schemas.scan import SCAN_FORMAT, check_window, parse_manifest
from contract_examples import CONTRACT_CALIBRATION

SOURCE = "night-1/D-000123/scan.json"
#: CONTRACT.md section 1 with the section 2 calibration inline.
CONTRACT_SCAN = {
    "format": "stereolaser.scan/1",
    "part_id": "D-000123",
    "lot_id": "L-2026-12-13-A",
    "product": "drum",
    "rig_id": "rig-1",
    "captured_at": "2026-12-13T08:00:00Z",
    "encoder": {"pulses_per_rev": 2500, "direction": "ccw"},
    "frames": 2500,
    "window": {"left": [0, 0], "right": [0, 0]},
    "calibration": CONTRACT_CALIBRATION,
}


def scan(**changes) -> dict:
    """The contract manifest with ``a__b`` fields replaced (``None`` deletes)."""
    out = copy.deepcopy(CONTRACT_SCAN)
    for path, value in changes.items():
        *parents, last = path.split("__")
        node = out
        for key in parents:
            node = node[key]
        if value is None:
            del node[last]
        else:
            node[last] = value
    return out


def refusal(doc, **kw) -> SchemaError:
    with pytest.raises(SchemaError) as info:
        parse_manifest(doc, SOURCE, **kw)
    return info.value


def assert_names(err: SchemaError, field: str, source: str = SOURCE) -> None:
    assert err.source == source
    assert err.field == field
    assert str(err).startswith(f"{source}: {field}: ")


def test_contract_example_parses():
    m = parse_manifest(CONTRACT_SCAN, SOURCE)
    assert (m.part_id, m.lot_id, m.product, m.rig_id) == ("D-000123", "L-2026-12-13-A",
                                                         "drum", "rig-1")
    assert m.captured_at == "2026-12-13T08:00:00Z"
    assert (m.encoder.pulses_per_rev, m.encoder.direction, m.frames) == (2500, "ccw", 2500)
    assert m.window == {"left": (0, 0), "right": (0, 0)}
    assert m.calibration.baseline_mm == pytest.approx(130.0)
    assert m.calibration_file is None


def test_round_trip_keeps_everything():
    doc = scan(frames=17, window={"left": [12, 4], "right": [300, 0]}, simulated=True,
               operator={"name": "A. N. Other"})
    m = parse_manifest(json.loads(json.dumps(doc)), SOURCE)
    out = m.to_dict()
    assert out == json.loads(json.dumps(doc))
    assert parse_manifest(json.loads(json.dumps(out)), SOURCE).to_dict() == out


def test_defaults_for_optional_fields():
    m = parse_manifest(scan(rig_id=None, captured_at=None, window=None,
                            encoder={"pulses_per_rev": 400}, frames=3), SOURCE)
    assert m.rig_id == "unknown"
    assert m.captured_at == ""
    assert m.encoder.direction == "ccw"
    assert m.window == {"left": (0, 0), "right": (0, 0)}


def test_angles_follow_the_encoder_direction():
    ccw = parse_manifest(scan(encoder={"pulses_per_rev": 400, "direction": "ccw"}, frames=400))
    cw = parse_manifest(scan(encoder={"pulses_per_rev": 400, "direction": "cw"}, frames=400))
    assert ccw.angle_rad(0) == 0.0
    assert ccw.angle_rad(100) == pytest.approx(math.pi / 2)
    assert cw.angle_rad(100) == pytest.approx(-math.pi / 2)


def test_partial_revolution_accepted():
    assert parse_manifest(scan(frames=1), SOURCE).frames == 1


def test_calibration_file_used_when_calibration_absent():
    calib = StereoCalibration.from_dict(CONTRACT_CALIBRATION)
    doc = scan(calibration=None, calibration_file="../rig-1.calibration.json")
    m = parse_manifest(doc, SOURCE, calibration=calib)
    assert m.calibration is calib
    assert m.calibration_file == "../rig-1.calibration.json"
    assert m.to_dict(inline_calibration=False) == doc
    assert m.to_dict()["calibration"] == calib.to_dict()


def test_calibration_missing_with_no_calibration_file():
    err = refusal(scan(calibration=None))
    assert_names(err, "calibration")
    assert "calibration_file" in err.message


def test_calibration_file_not_loaded_by_the_caller():
    err = refusal(scan(calibration=None, calibration_file="calib.json"))
    assert_names(err, "calibration_file")
    assert "calib.json" in err.message


@pytest.mark.parametrize("change, field", [
    ({"calibration__left__K": None}, "left.K"),
    ({"calibration__right__K": [[1, 0], [0, 1]]}, "right.K"),
    ({"calibration__T": [0, 0, 0]}, "T"),
    ({"calibration__R": [[2, 0, 0], [0, 2, 0], [0, 0, 2]]}, "R"),
    ({"calibration__format": "stereolaser.calibration/0"}, "format"),
    ({"calibration": "rig-1.json"}, ""),
], ids=["K-missing", "K-shape", "T-zero", "R-scaled", "format", "not-object"])
def test_inline_calibration_errors_name_the_manifest_and_field(change, field):
    err = refusal(scan(**change))
    assert SOURCE in err.source and "calibration" in err.source
    assert err.field == field
    assert str(err).startswith(SOURCE)


@pytest.mark.parametrize("fmt", ["stereolaser.scan/2", "stereolaser.calibration/1", "", None])
def test_wrong_format_string(fmt):
    assert_names(refusal(scan(format=fmt) if fmt is not None else scan(format=None)), "format")


def test_frames_exceed_pulses_per_rev():
    err = refusal(scan(frames=2501))
    assert_names(err, "frames")
    assert "2501" in err.message and "2500" in err.message


@pytest.mark.parametrize("frames", [0, -1, 2.5, "10", True, None])
def test_frames_not_a_count(frames):
    assert_names(refusal(scan(frames=frames) if frames is not None else scan(frames=None)),
                 "frames")


@pytest.mark.parametrize("pulses", [0, 2500.5, "2500", None])
def test_pulses_per_rev_not_a_count(pulses):
    enc = {"direction": "ccw"} if pulses is None else {"pulses_per_rev": pulses}
    assert_names(refusal(scan(encoder=enc)), "encoder.pulses_per_rev")


@pytest.mark.parametrize("direction", ["CCW", "clockwise", "", 1, None])
def test_bad_direction(direction):
    err = refusal(scan(encoder={"pulses_per_rev": 2500, "direction": direction}))
    assert_names(err, "encoder.direction")


def test_encoder_missing():
    assert_names(refusal(scan(encoder=None)), "encoder")
    assert_names(refusal(scan(encoder=[2500, "ccw"])), "encoder")


@pytest.mark.parametrize("field", ["part_id", "lot_id", "product"])
@pytest.mark.parametrize("value", ["D/000123", "D 000123", " D-1", "D-1 ", "../D-1", "-D-1",
                                   ".hidden", "D\\1", "x" * 129, ""])
def test_bad_ids(field, value):
    assert_names(refusal(scan(**{field: value})), field)


@pytest.mark.parametrize("field", ["part_id", "lot_id", "product"])
def test_ids_missing_or_not_strings(field):
    assert_names(refusal(scan(**{field: None})), field)
    assert_names(refusal(scan(**{field: 123})), field)


@pytest.mark.parametrize("value", ["D-000123", "L.2026_12", "9", "x" * 128])
def test_good_ids(value):
    assert parse_manifest(scan(part_id=value), SOURCE).part_id == value


@pytest.mark.parametrize("field", ["rig_id", "captured_at"])
def test_rig_and_time_must_be_strings(field):
    assert_names(refusal(scan(**{field: 1})), field)


@pytest.mark.parametrize("corner", [[0], [0, 0, 0], [-1, 0], [1.5, 0], ["0", "0"], [True, 0], 0])
def test_bad_window_corner(corner):
    assert_names(refusal(scan(window={"left": [0, 0], "right": corner})), "window.right")


def test_window_not_an_object():
    assert_names(refusal(scan(window=[[0, 0], [0, 0]])), "window")


def test_not_an_object():
    err = refusal(["scan"])
    assert err.source == SOURCE and err.field == ""


def test_check_window_fits_and_refuses():
    m = parse_manifest(scan(window={"left": [3632, 0], "right": [0, 8]}), SOURCE)
    check_window(m, "left", (3008, 480), "left/000000.png")       # exactly to the right edge
    check_window(m, "right", (3000, 4112), "right/000000.png")    # exactly to the bottom edge
    with pytest.raises(SchemaError) as info:
        check_window(m, "left", (3008, 481), "left/000007.png")
    assert_names(info.value, "window.left", "left/000007.png")
    assert "481x3008" in info.value.message and "(3632, 0)" in info.value.message
    with pytest.raises(SchemaError) as info:
        check_window(m, "right", (3001, 4112), "right/000002.png")
    assert_names(info.value, "window.right", "right/000002.png")


def test_format_constant():
    assert CONTRACT_SCAN["format"] == SCAN_FORMAT


@pytest.mark.parametrize("field", ["part_id", "lot_id", "product"])
def test_id_with_trailing_newline_refused(field):
    assert_names(refusal(scan(**{field: "D-1\n"})), field)
