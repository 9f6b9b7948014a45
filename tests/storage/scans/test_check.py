"""storage.scans.check: every problem of a scan found and named (missing,
extra and misnamed files, unreadable frames, frames of another size or bit
depth, a manifest or calibration that does not hold), one at a time and all
at once."""
import importlib.util
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from storage.scans.folder import ScanFolder

# The scan writers live in this folder's conftest; load it by path (tests are no package).
_spec = importlib.util.spec_from_file_location("scan_kit", Path(__file__).parent / "conftest.py")
kit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kit)
CALIBRATION, FRAMES, frame_image = kit.CALIBRATION, kit.FRAMES, kit.frame_image
_delete, _put, _edit, _truncate, _calibration_file = (
    kit.delete_frame, kit.put_frame, kit.edit_manifest, kit.truncate_frame,
    kit.use_calibration_file)


_NAN_K = json.loads(json.dumps(CALIBRATION))
_NAN_K["left"]["K"][0][0] = math.nan
_NOT_ROTATION = json.loads(json.dumps(CALIBRATION))
_NOT_ROTATION["R"] = [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]


#: (break the scan, camera, frame, file (relative to the scan), words in the message)
BROKEN = {
    "missing frame": (lambda s: _delete(s, "left", 3), "left", 3, "left/000003.png",
                      "missing file"),
    "missing frames": (lambda s: [_delete(s, "left", k) for k in (2, 3, 4)], "left", 2,
                       "left/000002.png", "frames 2 to 4"),
    "extra frame": (lambda s: _put(s, "right", 6, frame_image("right", 0)), "right", 6,
                    "right/000006.png", "extra frame: the manifest has 6 frames"),
    "truncated png": (lambda s: _truncate(s, "right", 2), "right", 2, "right/000002.png",
                      "truncated PNG"),
    "garbage file": (lambda s: (s / "left/000004.png").write_bytes(b"garbage"), "left", 4,
                     "left/000004.png", "not a PNG or TIFF"),
    "colour image": (lambda s: _put(s, "left", 1, np.zeros((32, 40, 3), np.uint8)), "left", 1,
                     "left/000001.png", "colour image"),
    "differing size": (lambda s: _put(s, "right", 5, np.zeros((30, 40), np.uint8)), "right", 5,
                       "right/000005.png", "40x30 px 8-bit, while the other 5 right frames are "
                                           "40x32 px 8-bit"),
    "differing bit depth": (lambda s: _put(s, "left", 2, np.zeros((32, 40), np.uint16)), "left",
                            2, "left/000002.png", "16-bit, while the other 5 left frames"),
    "cameras differ": (lambda s: [_put(s, "right", k, np.zeros((30, 40), np.uint8))
                                  for k in range(FRAMES)], "right", 0, "right/000000.png",
                       "right frames are 40x30 px 8-bit, left frames 40x32 px 8-bit"),
    "outside window": (lambda s: _edit(s, lambda m: m["window"].update(left=[30, 0])), "left",
                       0, "left/000000.png", "does not fit the 64x48 sensor"),
    "misnamed file": (lambda s: shutil.copy(s / "left/000000.png", s / "left/12.png"), "left",
                      None, "left/12.png", "not named as a frame"),
    "missing camera folder": (lambda s: shutil.rmtree(s / "right"), "right", None, "right",
                              "missing camera folder"),
    "NaN in K": (lambda s: _edit(s, lambda m: m.update(calibration=_NAN_K)), None, None,
                 "scan.json", "calibration: left.K: holds a non-finite number"),
    "R not a rotation": (lambda s: _edit(s, lambda m: m.update(calibration=_NOT_ROTATION)),
                         None, None, "scan.json", "R: is not a rotation"),
    "frames > pulses": (lambda s: _edit(s, lambda m: m["encoder"].update(pulses_per_rev=4)),
                        None, None, "scan.json", "frames: 6 frames exceed one revolution"),
    "calibration_file missing": (lambda s: _calibration_file(s, None), None, None, "rig.json",
                                 "calibration_file 'rig.json' not found"),
    "calibration_file bad": (lambda s: _calibration_file(s, _NAN_K), None, None, "rig.json",
                             "left.K: holds a non-finite number"),
    "scan.json not JSON": (lambda s: (s / "scan.json").write_text("{"), None, None, "scan.json",
                           "not valid JSON"),
}


@pytest.mark.parametrize("name", list(BROKEN))
def test_broken_scan_is_reported(scan_dir, name):
    breaker, camera, frame, rel, words = BROKEN[name]
    breaker(scan_dir)
    problems = ScanFolder(scan_dir).problems()
    assert len(problems) == 1, problems
    problem = problems[0]
    assert (problem.camera, problem.frame) == (camera, frame)
    assert problem.path == str(scan_dir / rel)
    assert words in problem.message
    assert str(problem).startswith(str(scan_dir / rel))
    assert problem.source == str(scan_dir)


def test_every_problem_is_reported(scan_dir):
    _delete(scan_dir, "left", 0)
    _truncate(scan_dir, "left", 3)
    (scan_dir / "right/000001.png").write_bytes(b"")
    found = {(p.camera, p.frame) for p in ScanFolder(scan_dir).problems()}
    assert found == {("left", 0), ("left", 3), ("right", 1)}
