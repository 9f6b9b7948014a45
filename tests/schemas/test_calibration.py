"""``stereolaser.calibration/1`` and ``stereolaser.camera/1``: the contract's
examples parse, documents round-trip, and every refusal names its file and
field."""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from schemas.calibration import (CALIBRATION_FORMAT, CAMERA_FORMAT, PlaneCamera,
                                 StereoCalibration)
from schemas.errors import SchemaError
from contract_examples import K, CONTRACT_CALIBRATION, CONTRACT_CAMERA

SOURCE = "rig-1/calibration.json"


def calibration(**changes) -> dict:
    """The contract example with dotted-path fields replaced (``None`` deletes)."""
    return _edit(CONTRACT_CALIBRATION, changes)


def camera(**changes) -> dict:
    return _edit(CONTRACT_CAMERA, changes)


def _edit(doc: dict, changes: dict) -> dict:
    out = copy.deepcopy(doc)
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


def refusal(parse, doc) -> SchemaError:
    with pytest.raises(SchemaError) as info:
        parse(doc, SOURCE)
    return info.value


def assert_names(err: SchemaError, field: str) -> None:
    assert err.source == SOURCE
    assert err.field == field
    assert str(err).startswith(f"{SOURCE}: {field}: " if field else f"{SOURCE}: ")


# -- stereolaser.calibration/1 ------------------------------------------------

def test_contract_example_parses():
    calib = StereoCalibration.from_dict(CONTRACT_CALIBRATION, SOURCE)
    assert calib.image_size == (4112, 3008)
    np.testing.assert_array_equal(calib.left.K, K)
    np.testing.assert_array_equal(calib.right.dist, [-0.08, 0.1, 0, 0, 0])
    np.testing.assert_array_equal(calib.R, np.eye(3))
    assert calib.baseline_mm == pytest.approx(130.0)
    np.testing.assert_array_equal(calib.turntable.origin, [65.0, 135.0, 697.5])
    np.testing.assert_array_equal(calib.turntable.axis, [0.0, -1.0, 0.0])
    assert calib.reprojection_error_px == pytest.approx(0.3)


def test_round_trip_through_json_keeps_everything():
    doc = calibration(extra_note="kept", left__dist=[0.01, -0.02, 0.001, 0.0, 0.003, 0.1, 0.2, 0.3])
    calib = StereoCalibration.from_dict(json.loads(json.dumps(doc)), SOURCE)
    out = calib.to_dict()
    assert out == {**doc, "left": {"K": K, "dist": doc["left"]["dist"]}}
    again = StereoCalibration.from_dict(json.loads(json.dumps(out)), SOURCE)
    assert again.to_dict() == out


def test_format_optional_and_reprojection_error_optional():
    calib = StereoCalibration.from_dict(calibration(format=None, reprojection_error_px=None))
    assert calib.reprojection_error_px is None
    assert calib.to_dict()["format"] == CALIBRATION_FORMAT
    assert "reprojection_error_px" not in calib.to_dict()


@pytest.mark.parametrize("n", [4, 5, 8])
def test_distortion_lengths_accepted(n):
    calib = StereoCalibration.from_dict(calibration(left__dist=[0.0] * n), SOURCE)
    assert calib.left.dist.shape == (n,)


def test_axis_is_normalised_within_tolerance():
    calib = StereoCalibration.from_dict(calibration(turntable__axis=[0.0, -1.0005, 0.0]), SOURCE)
    assert np.linalg.norm(calib.turntable.axis) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("doc, field", [
    (calibration(left__K=None), "left.K"),
    (calibration(right__K=None), "right.K"),
    (calibration(right__dist=None), "right.dist"),
    (calibration(left=None), "left"),
    (calibration(image_size=None), "image_size"),
    (calibration(R=None), "R"),
    (calibration(T=None), "T"),
    (calibration(turntable=None), "turntable"),
    (calibration(turntable__axis=None), "turntable.axis"),
    (calibration(turntable__origin=None), "turntable.origin"),
], ids=["left.K", "right.K", "right.dist", "left", "image_size", "R", "T", "turntable",
        "axis", "origin"])
def test_missing_field_is_named(doc, field):
    err = refusal(StereoCalibration.from_dict, doc)
    assert_names(err, field)
    assert "missing" in err.message


@pytest.mark.parametrize("value", [
    [[4638, 0], [0, 4638]],
    [[4638, 0, 2056], [0, 4638, 1504]],
    [4638, 0, 2056, 0, 4638, 1504, 0, 0, 1],
    [[4638, 0, 2056], [0, 4638], [0, 0, 1]],
    "K",
], ids=["2x2", "2x3", "flat", "ragged", "string"])
def test_K_wrong_shape(value):
    assert_names(refusal(StereoCalibration.from_dict, calibration(left__K=value)), "left.K")


@pytest.mark.parametrize("value", [
    [[-4638, 0, 2056], [0, 4638, 1504], [0, 0, 1]],
    [[4638, 0, 2056], [0, 0, 1504], [0, 0, 1]],
    [[4638, 0, 2056], [0, 4638, 1504], [0, 0, 2]],
    [[4638, 0, 2056], [5, 4638, 1504], [0, 0, 1]],
], ids=["fx<0", "fy=0", "last-row", "lower-triangle"])
def test_K_not_a_camera_matrix(value):
    assert_names(refusal(StereoCalibration.from_dict, calibration(right__K=value)), "right.K")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")],
                         ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("field", ["left.K", "right.dist", "T", "turntable.origin", "R"])
def test_non_finite_numbers_refused(field, bad):
    doc = calibration()
    node = doc
    *parents, last = field.split(".")
    for key in parents:
        node = node[key]
    value = copy.deepcopy(node[last])
    if isinstance(value[0], list):
        value[0][0] = bad
    else:
        value[0] = bad
    node[last] = value
    err = refusal(StereoCalibration.from_dict, doc)
    assert_names(err, field)
    assert "non-finite" in err.message


@pytest.mark.parametrize("n", [0, 3, 6, 7, 9, 14])
def test_distortion_wrong_length(n):
    err = refusal(StereoCalibration.from_dict, calibration(left__dist=[0.0] * n))
    assert_names(err, "left.dist")
    assert str(n) in err.message


@pytest.mark.parametrize("R", [
    (2 * np.eye(3)).tolist(),
    np.diag([1.0, 1.0, -1.0]).tolist(),
    np.diag([-1.0, -1.0, -1.0]).tolist(),
    [[1, 0, 0], [0, 1, 1e-3], [0, 0, 1]],
    [[1, 0, 0], [0, 1, 0]],
], ids=["scaled", "reflected", "inverted", "sheared", "2x3"])
def test_R_not_a_rotation(R):
    assert_names(refusal(StereoCalibration.from_dict, calibration(R=R)), "R")


def test_zero_baseline():
    err = refusal(StereoCalibration.from_dict, calibration(T=[0.0, 0.0, 0.0]))
    assert_names(err, "T")
    assert "baseline" in err.message


@pytest.mark.parametrize("axis", [[0.0, -2.0, 0.0], [0.0, 0.0, 0.0], [0.0, -0.99, 0.0]])
def test_axis_not_unit(axis):
    err = refusal(StereoCalibration.from_dict, calibration(turntable__axis=axis))
    assert_names(err, "turntable.axis")
    assert "unit" in err.message


@pytest.mark.parametrize("size", [
    [4112], [4112, 3008, 1], [0, 3008], [4112, -1], [4112.5, 3008], ["4112", "3008"],
    [True, 3008], 4112, None,
], ids=["one", "three", "zero", "negative", "float", "strings", "bool", "scalar", "null"])
def test_image_size_wrong(size):
    assert_names(refusal(StereoCalibration.from_dict, calibration(image_size=size)), "image_size")


@pytest.mark.parametrize("fmt", ["stereolaser.calibration/2", "stereolaser.camera/1", "", None])
def test_wrong_format_string(fmt):
    err = refusal(StereoCalibration.from_dict, calibration(format=fmt) if fmt is not None
                  else {**CONTRACT_CALIBRATION, "format": None})
    assert_names(err, "format")


@pytest.mark.parametrize("rms", [-0.1, float("nan"), "0.3", True])
def test_reprojection_error_must_be_a_non_negative_number(rms):
    assert_names(refusal(StereoCalibration.from_dict, calibration(reprojection_error_px=rms)),
                 "reprojection_error_px")


@pytest.mark.parametrize("doc", [[], "calibration", None, 3])
def test_not_an_object(doc):
    assert_names(refusal(StereoCalibration.from_dict, doc), "")


# -- stereolaser.camera/1 -------------------------------------------------------

def test_camera_example_parses_and_round_trips():
    cam = PlaneCamera.from_dict(CONTRACT_CAMERA, SOURCE)
    assert cam.image_size == (4112, 3008)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.t, [0.0, 0.0, 500.0])
    out = cam.to_dict()
    assert out == json.loads(json.dumps(CONTRACT_CAMERA))
    assert PlaneCamera.from_dict(json.loads(json.dumps(out)), SOURCE).to_dict() == out
    assert PlaneCamera.from_dict(camera(format=None)).to_dict()["format"] == CAMERA_FORMAT


@pytest.mark.parametrize("doc, field", [
    (camera(format="stereolaser.calibration/1"), "format"),
    (camera(plane=None), "plane"),
    (camera(plane__R=None), "plane.R"),
    (camera(plane__t=None), "plane.t"),
    (camera(plane__R=(2 * np.eye(3)).tolist()), "plane.R"),
    (camera(plane__R=np.diag([1.0, 1.0, -1.0]).tolist()), "plane.R"),
    (camera(plane__t=[0.0, 500.0]), "plane.t"),
    (camera(plane__t=[0.0, float("nan"), 500.0]), "plane.t"),
    (camera(K=None), "K"),
    (camera(K=[[4638, 0], [0, 4638]]), "K"),
    (camera(K=[[4638, 0, 2056], [0, 4638, float("inf")], [0, 0, 1]]), "K"),
    (camera(dist=[0.0] * 6), "dist"),
    (camera(dist=[0.0, float("nan"), 0.0, 0.0]), "dist"),
    (camera(image_size=[4112, 0]), "image_size"),
    (camera(plane=[1, 2]), "plane"),
], ids=["format", "no-plane", "no-R", "no-t", "R-scaled", "R-reflected", "t-shape", "t-nan",
        "no-K", "K-shape", "K-inf", "dist-6", "dist-nan", "image_size", "plane-list"])
def test_camera_refusals_name_the_field(doc, field):
    assert_names(refusal(PlaneCamera.from_dict, doc), field)
