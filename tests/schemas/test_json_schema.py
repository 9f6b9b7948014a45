"""The JSON Schema files for integrators say what the Python validators say.

Checks JSON Schema cannot state (a rotation's orthonormality, a unit axis,
frames <= pulses_per_rev, NaN, which standard JSON cannot hold) are listed in
the schemas' descriptions and tested here as Python-only refusals.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

import schemas
from schemas.calibration import PlaneCamera, StereoCalibration
from schemas.errors import SchemaError
from schemas.scan import parse_manifest
from contract_examples import CONTRACT_CALIBRATION as CALIBRATION, CONTRACT_CAMERA as CAMERA

jsonschema = pytest.importorskip("jsonschema")
referencing = pytest.importorskip("referencing")

SCHEMA_DIR = Path(schemas.__file__).parent / "json"
FILES = {"scan": "stereolaser.scan-1.schema.json",
         "calibration": "stereolaser.calibration-1.schema.json",
         "camera": "stereolaser.camera-1.schema.json"}

SCAN = {
    "format": "stereolaser.scan/1", "part_id": "D-000123", "lot_id": "L-2026-12-13-A",
    "product": "drum", "rig_id": "rig-1", "captured_at": "2026-12-13T08:00:00Z",
    "encoder": {"pulses_per_rev": 2500, "direction": "ccw"}, "frames": 2500,
    "window": {"left": [0, 0], "right": [0, 0]}, "calibration": CALIBRATION,
}
EXAMPLES = {"scan": SCAN, "calibration": CALIBRATION, "camera": CAMERA}


@pytest.fixture(scope="module")
def validators() -> dict:
    docs = {kind: json.loads((SCHEMA_DIR / name).read_text()) for kind, name in FILES.items()}
    registry = referencing.Registry().with_resources(
        (doc["$id"], referencing.Resource.from_contents(doc)) for doc in docs.values())
    out = {}
    for kind, doc in docs.items():
        jsonschema.Draft202012Validator.check_schema(doc)
        out[kind] = jsonschema.Draft202012Validator(doc, registry=registry)
    return out


def python_accepts(kind: str, doc) -> bool:
    parse = {"scan": parse_manifest, "calibration": StereoCalibration.from_dict,
             "camera": PlaneCamera.from_dict}[kind]
    try:
        if kind == "scan" and isinstance(doc, dict) and doc.get("calibration_file"):
            # The caller (storage) loads calibration_file; stand in for it.
            parse(doc, "scan.json", calibration=StereoCalibration.from_dict(CALIBRATION))
        else:
            parse(doc, "doc.json")
    except SchemaError:
        return False
    return True


def edit(kind: str, **changes) -> dict:
    """An example with ``a__b`` fields replaced (``None`` deletes)."""
    out = copy.deepcopy(EXAMPLES[kind])
    for path, value in changes.items():
        *parents, last = path.split("__")
        node = out
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if value is None:
            del node[last]
        else:
            node[last] = value
    return out


def test_schema_files_are_valid_draft_2020_12(validators):
    for kind, name in FILES.items():
        doc = json.loads((SCHEMA_DIR / name).read_text())
        assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert doc["$id"] == name


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_contract_examples_validate(validators, kind):
    validators[kind].validate(EXAMPLES[kind])
    assert python_accepts(kind, EXAMPLES[kind])


def test_what_the_python_side_writes_validates(validators):
    calib = StereoCalibration.from_dict(CALIBRATION).to_dict()
    validators["calibration"].validate(calib)
    validators["camera"].validate(PlaneCamera.from_dict(CAMERA).to_dict())
    manifest = parse_manifest(SCAN)
    validators["scan"].validate(manifest.to_dict())


def test_simulated_manifest_validates(validators, tmp_path):
    from flows.simulate import simulate_lot

    folders = simulate_lot(tmp_path, parts=0, frames=1, scheduler="synchronous")
    assert len(folders) == 1
    doc = json.loads((folders[0] / "scan.json").read_text())
    validators["scan"].validate(doc)
    validators["calibration"].validate(doc["calibration"])
    assert python_accepts("scan", doc)


ROTATED = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]

#: (kind, document, both validators accept it)
CASES = {
    # accepted variants
    "calib-no-format": ("calibration", edit("calibration", format=None), True),
    "calib-no-rms": ("calibration", edit("calibration", reprojection_error_px=None), True),
    "calib-rms-null": ("calibration", edit("calibration", reprojection_error_px=None) | {
        "reprojection_error_px": None}, True),
    "calib-dist-4": ("calibration", edit("calibration", left__dist=[0, 0, 0, 0]), True),
    "calib-dist-8": ("calibration", edit("calibration", left__dist=[0.1] * 8), True),
    "calib-dist-one-row": ("calibration", edit("calibration", left__dist=[[0.1] * 5]), True),
    "calib-extra-field": ("calibration", edit("calibration") | {"board": "chessboard"}, True),
    "calib-rotated-R": ("calibration", edit("calibration", R=ROTATED), True),
    "calib-skew": ("calibration", edit("calibration", left__K=[[4638, 0.5, 2056],
                                                               [0, 4638, 1504], [0, 0, 1]]), True),
    "scan-file-calibration": ("scan", edit("scan", calibration=None,
                                           calibration_file="calib.json"), True),
    "scan-minimal": ("scan", {k: SCAN[k] for k in ("format", "part_id", "lot_id", "product",
                                                   "encoder", "frames", "calibration")}, True),
    "scan-cw": ("scan", edit("scan", encoder__direction="cw"), True),
    "scan-extra-field": ("scan", edit("scan") | {"simulated": True}, True),
    "camera-no-format": ("camera", edit("camera", format=None), True),
    # broken documents
    "calib-no-left-K": ("calibration", edit("calibration", left__K=None), False),
    "calib-K-2x2": ("calibration", edit("calibration", left__K=[[1, 0], [0, 1]]), False),
    "calib-K-fx-negative": ("calibration", edit("calibration", right__K=[[-1, 0, 2], [0, 1, 2],
                                                                         [0, 0, 1]]), False),
    "calib-K-last-row": ("calibration", edit("calibration", right__K=[[1, 0, 2], [0, 1, 2],
                                                                      [0, 0, 2]]), False),
    "calib-dist-6": ("calibration", edit("calibration", left__dist=[0.0] * 6), False),
    "calib-dist-3": ("calibration", edit("calibration", left__dist=[0.0] * 3), False),
    "calib-R-2x3": ("calibration", edit("calibration", R=[[1, 0, 0], [0, 1, 0]]), False),
    "calib-R-scaled": ("calibration", edit("calibration", R=[[2, 0, 0], [0, 2, 0], [0, 0, 2]]),
                       False),
    "calib-T-zero": ("calibration", edit("calibration", T=[0, 0.0, 0]), False),
    "calib-T-short": ("calibration", edit("calibration", T=[-130.0, 0.0]), False),
    "calib-axis-long": ("calibration", edit("calibration", turntable__axis=[0, -2, 0]), False),
    "calib-image-size-3": ("calibration", edit("calibration", image_size=[1, 2, 3]), False),
    "calib-image-size-zero": ("calibration", edit("calibration", image_size=[0, 3008]), False),
    "calib-image-size-fraction": ("calibration", edit("calibration", image_size=[4112.5, 3008]),
                                  False),
    "calib-format": ("calibration", edit("calibration", format="stereolaser.calibration/2"),
                     False),
    "calib-rms-negative": ("calibration", edit("calibration", reprojection_error_px=-1), False),
    "calib-rms-string": ("calibration", edit("calibration", reprojection_error_px="0.3"), False),
    "calib-no-turntable": ("calibration", edit("calibration", turntable=None), False),
    "calib-array": ("calibration", [CALIBRATION], False),
    "scan-no-format": ("scan", edit("scan", format=None), False),
    "scan-format": ("scan", edit("scan", format="stereolaser.scan/2"), False),
    "scan-slash-id": ("scan", edit("scan", part_id="D/000123"), False),
    "scan-space-id": ("scan", edit("scan", lot_id="L 1"), False),
    "scan-empty-product": ("scan", edit("scan", product=""), False),
    "scan-dot-id": ("scan", edit("scan", part_id=".D"), False),
    "scan-long-id": ("scan", edit("scan", part_id="x" * 129), False),
    "scan-direction": ("scan", edit("scan", encoder__direction="CW"), False),
    "scan-frames-zero": ("scan", edit("scan", frames=0), False),
    "scan-frames-string": ("scan", edit("scan", frames="2500"), False),
    "scan-no-frames": ("scan", edit("scan", frames=None), False),
    "scan-no-pulses": ("scan", edit("scan", encoder={"direction": "ccw"}), False),
    "scan-window-negative": ("scan", edit("scan", window__left=[-1, 0]), False),
    "scan-window-3": ("scan", edit("scan", window__right=[0, 0, 0]), False),
    "scan-no-calibration": ("scan", edit("scan", calibration=None), False),
    "scan-bad-inline-calibration": ("scan", edit("scan", calibration__left__dist=[0.0] * 6),
                                    False),
    "scan-rig-id-number": ("scan", edit("scan", rig_id=1), False),
    "camera-no-plane": ("camera", edit("camera", plane=None), False),
    "camera-t-short": ("camera", edit("camera", plane__t=[0, 0]), False),
    "camera-dist-7": ("camera", edit("camera", dist=[0.0] * 7), False),
    "camera-format": ("camera", edit("camera", format="stereolaser.calibration/1"), False),
}

#: Where the two disagree today, with why (kind, document, the right verdict,
#: what is wrong). The Python validator is the one to change: see each reason.
DISAGREE = {
    "calib-K-strings": ("calibration", edit("calibration", left__K=[["4638", "0", "2056"],
                                                                    ["0", "4638", "1504"],
                                                                    ["0", "0", "1"]]), False,
                        "schemas/calibration.py _matrix converts strings to numbers"),
    "calib-T-bool": ("calibration", edit("calibration", T=[True, False, False]), False,
                     "schemas/calibration.py _matrix converts booleans to 1.0 and 0.0"),
    "calib-dist-2x2": ("calibration", edit("calibration", left__dist=[[0, 0], [0, 0]]), False,
                       "schemas/calibration.py _distortion ravels any shape of 4, 5 or 8"),
    "scan-id-newline": ("scan", edit("scan", part_id="D-000123\n"), False,
                        "schemas/scan.py _ID ends in '$', which in Python also matches "
                        "before a final newline"),
    "scan-calibration-file-number": ("scan", edit("scan", calibration_file=5), False,
                                     "schemas/scan.py does not check calibration_file's type "
                                     "when the calibration is inline"),
    "calib-image-size-integral-float": ("calibration",
                                        edit("calibration", image_size=[4112.0, 3008.0]), True,
                                        "JSON's integer includes 4112.0; schemas/calibration.py "
                                        "_image_size wants a Python int"),
    "scan-frames-integral-float": ("scan", edit("scan", frames=2500.0), True,
                                   "JSON's integer includes 2500.0; schemas/scan.py _count "
                                   "wants a Python int"),
}


def _cases():
    for name, case in CASES.items():
        yield pytest.param(*case, id=name)
    # Cases where the two once disagreed (the reason says how); now fixed.
    for name, (kind, doc, accepted, why) in DISAGREE.items():
        yield pytest.param(kind, doc, accepted, id=name)


@pytest.mark.parametrize("kind, doc, accepted", list(_cases()))
def test_python_validator_and_json_schema_agree(validators, kind, doc, accepted):
    schema_ok = validators[kind].is_valid(doc)
    assert schema_ok == accepted, "JSON Schema verdict"
    assert python_accepts(kind, doc) == accepted, "Python verdict"


#: Refused by the tool, beyond what JSON Schema can say (listed in the
#: schemas' descriptions): the schema accepts them, Python does not.
PYTHON_ONLY = {
    "calib-R-reflected": ("calibration", edit("calibration", R=[[1, 0, 0], [0, 1, 0],
                                                                [0, 0, -1]])),
    "calib-R-sheared": ("calibration", edit("calibration", R=[[1, 0, 0], [0, 1, 1e-3],
                                                              [0, 0, 1]])),
    "calib-axis-short": ("calibration", edit("calibration", turntable__axis=[0, -0.9, 0])),
    "calib-K-nan": ("calibration", edit("calibration", left__K=[[float("nan"), 0, 1], [0, 1, 1],
                                                                [0, 0, 1]])),
    "scan-frames-exceed": ("scan", edit("scan", frames=2501)),
    "camera-R-reflected": ("camera", edit("camera", plane__R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])),
}


@pytest.mark.parametrize("kind, doc", [pytest.param(*c, id=n) for n, c in PYTHON_ONLY.items()])
def test_checks_beyond_json_schema(validators, kind, doc):
    assert validators[kind].is_valid(doc)
    assert not python_accepts(kind, doc)
