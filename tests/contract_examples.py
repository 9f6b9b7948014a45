"""The documents of CONTRACT.md section 2, verbatim, shared by the tests."""
from __future__ import annotations

K = [[4638, 0, 2056], [0, 4638, 1504], [0, 0, 1]]

CONTRACT_CALIBRATION = {
    "format": "stereolaser.calibration/1",
    "image_size": [4112, 3008],
    "left": {"K": K, "dist": [-0.08, 0.1, 0, 0, 0]},
    "right": {"K": K, "dist": [-0.08, 0.1, 0, 0, 0]},
    "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    "T": [-130.0, 0.0, 0.0],
    "turntable": {"origin": [65.0, 135.0, 697.5], "axis": [0.0, -1.0, 0.0]},
    "reprojection_error_px": 0.3,
}

#: The section 2 camera example with its placeholders filled in: the camera
#: 500 mm above the plane, looking straight down at it.
CONTRACT_CAMERA = {
    "format": "stereolaser.camera/1", "image_size": [4112, 3008],
    "K": K, "dist": [-0.08, 0.1, 0.0, 0.0, 0.0],
    "plane": {"R": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "t": [0.0, 0.0, 500.0]},
}
