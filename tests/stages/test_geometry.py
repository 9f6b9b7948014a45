"""The contract's frames (section 3) and the projection model."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from schemas.calibration import StereoCalibration
from stages.camera import project
from stages.geometry import (camera_to_world, right_camera_centre, rot_z, turntable_frame,
                             world_to_camera)
from contract_examples import K, CONTRACT_CALIBRATION



def contract_calibration(**changes) -> StereoCalibration:
    doc = {**CONTRACT_CALIBRATION, **changes}
    return StereoCalibration.from_dict(doc, "contract example")


def test_right_camera_centre():
    np.testing.assert_allclose(right_camera_centre(np.eye(3), np.array([-130.0, 0, 0])),
                               [130.0, 0, 0])
    rot = Rotation.from_euler("xyz", [3, -10, 2], degrees=True).as_matrix()
    centre = np.array([120.0, 4.0, -3.0])
    np.testing.assert_allclose(right_camera_centre(rot, -rot @ centre), centre, atol=1e-12)


def test_turntable_frame_on_the_contract_example():
    calib = contract_calibration()
    r_cw, t_cw = turntable_frame(calib)
    # The axis points up (-y of the camera), the cameras look along +z at it,
    # so +X (toward the cameras) is -z of the camera and +Y = Z x X is +x.
    np.testing.assert_allclose(r_cw, [[0, 1, 0], [0, 0, -1], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(t_cw, [65.0, 135.0, 697.5])


@pytest.mark.parametrize("calib", [
    contract_calibration(),
    contract_calibration(
        R=Rotation.from_euler("xyz", [0.3, -2.0, 0.5], degrees=True).as_matrix().tolist(),
        T=(-Rotation.from_euler("xyz", [0.3, -2.0, 0.5], degrees=True).as_matrix()
           @ [128.0, 3.0, -5.0]).tolist(),
        turntable={"origin": [60.0, 140.0, 700.0],
                   "axis": (np.array([0.02, -1.0, -0.05]) / np.linalg.norm([0.02, -1.0, -0.05])
                            ).tolist()}),
], ids=["contract", "tilted"])
def test_turntable_frame_axes(calib):
    r_cw, t_cw = turntable_frame(calib)
    x, y, z = r_cw.T
    np.testing.assert_allclose(r_cw.T @ r_cw, np.eye(3), atol=1e-12)
    assert np.linalg.det(r_cw) == pytest.approx(1.0)               # right-handed
    np.testing.assert_allclose(np.cross(z, x), y, atol=1e-12)     # +Y = Z x X
    np.testing.assert_allclose(z, calib.turntable.axis, atol=1e-12)
    np.testing.assert_allclose(t_cw, calib.turntable.origin)
    # The origin is the axis point in the table-top plane.
    np.testing.assert_allclose(camera_to_world(calib.turntable.origin, r_cw, t_cw), 0, atol=1e-9)
    # +X points from the axis toward the midpoint of the two camera centres:
    # in the world, that midpoint lies in the half plane y = 0, x > 0.
    midpoint = 0.5 * (np.zeros(3) + right_camera_centre(calib.R, calib.T))
    m = camera_to_world(midpoint, r_cw, t_cw)
    assert m[0] > 0
    assert abs(m[1]) < 1e-9
    # X is horizontal: perpendicular to the axis.
    assert abs(x @ z) < 1e-12


def test_turntable_frame_undefined_when_the_cameras_sit_on_the_axis():
    # The axis through the camera midpoint (65, 0, 0), along the optical axis.
    calib = contract_calibration(turntable={"origin": [65.0, 0.0, 697.5],
                                            "axis": [0.0, 0.0, 1.0]})
    with pytest.raises(ValueError, match="axis"):
        turntable_frame(calib)


def test_rot_z():
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-15)
    np.testing.assert_allclose(rot_z(0.0), np.eye(3))
    a, b = 0.7, -2.1
    np.testing.assert_allclose(rot_z(a) @ rot_z(b), rot_z(a + b), atol=1e-15)
    np.testing.assert_allclose(rot_z(-a), rot_z(a).T, atol=1e-15)
    assert np.linalg.det(rot_z(a)) == pytest.approx(1.0)
    # Frame k of 2500 pulses: a part point on +X moves toward +Y (ccw from above).
    theta = 2 * np.pi * 10 / 2500
    assert (rot_z(theta) @ [247.5, 0, 100])[1] > 0


def test_camera_to_world_inverts_world_to_camera():
    rng = np.random.default_rng(0)
    rot = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    trans = rng.normal(scale=300, size=3)
    pts = rng.normal(scale=200, size=(4, 5, 3))
    cam = world_to_camera(pts, rot, trans)
    assert cam.shape == pts.shape
    np.testing.assert_allclose(cam[1, 2], rot @ pts[1, 2] + trans)
    np.testing.assert_allclose(camera_to_world(cam, rot, trans), pts, atol=1e-9)
    np.testing.assert_allclose(world_to_camera(camera_to_world(pts, rot, trans), rot, trans),
                               pts, atol=1e-9)


@pytest.mark.parametrize("dist", [
    [-0.08, 0.1, 0.0, 0.0],
    [-0.08, 0.1, 0.0, 0.0, 0.0],
    [-0.21, 0.13, 0.0013, -0.0021, -0.04],
    [-0.21, 0.13, 0.0013, -0.0021, -0.04, 0.02, -0.01, 0.005],
    [0.35, -1.2, -0.002, 0.003, 1.1, 0.4, -1.0, 1.5],
], ids=["4", "5-contract", "5", "8", "8-rational"])
def test_project_agrees_with_opencv(dist):
    rng = np.random.default_rng(len(dist))
    k = np.array([[4638.0, 0, 2059.5], [0, 4631.0, 1501.5], [0, 0, 1]])
    # Points over the whole field of view, 300 to 900 mm away.
    z = rng.uniform(300, 900, 500)
    pts = np.stack([rng.uniform(-0.45, 0.45, 500) * z, rng.uniform(-0.33, 0.33, 500) * z, z], -1)
    ours = project(pts, k, np.asarray(dist))
    theirs, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k,
                                  np.asarray(dist, float))
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), rtol=0, atol=1e-6)


def test_project_keeps_shape_and_refuses_points_behind():
    k = np.array(K, float)
    pts = np.array([[[0.0, 0.0, 500.0], [10.0, -5.0, 0.0]], [[1.0, 2.0, -3.0], [0, 0, 1]]])
    uv = project(pts, k, np.array([-0.08, 0.1, 0, 0, 0]))
    assert uv.shape == (2, 2, 2)
    np.testing.assert_allclose(uv[0, 0], [2056, 1504])
    np.testing.assert_allclose(uv[1, 1], [2056, 1504])
    assert np.isnan(uv[0, 1]).all() and np.isnan(uv[1, 0]).all()
