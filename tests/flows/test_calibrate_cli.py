"""``calibrate``, ``gauge`` and the simulators through typer, on OpenCV's real
stereo chessboard sample and on small renders of the simulated rig."""
from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from flows.cli.calibrate import (calibrate_command, gauge_command, simulate_boards_command,
                                 simulate_gauge_command)
from schemas.calibration import StereoCalibration
from stages.rig.boards import parse_board
from stages.render.boards import (aim_pitch_deg, pitched, pixel_rays, render_board,
                                  stereo_board_poses, turntable_board_poses)
from stages.render.cylinder import (THESIS_PIXEL_MM, CylinderLook, CylinderSpec, plane_camera,
                                    render_cylinder, thesis_positions)
from stages.render.presets import DEMO
from stages.render.rig import rig_calibration
from storage.boards import list_board_images, write_board_image, write_json, write_plane_camera

DATA = Path("/work/shared/data/opencv-stereo-chessboard")
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="OpenCV's stereo sample is not at hand")

app = typer.Typer()
app.command("calibrate")(calibrate_command)
app.command("gauge")(gauge_command)
app.command("simulate-boards")(simulate_boards_command)
app.command("simulate-gauge")(simulate_gauge_command)
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


# -- real data --------------------------------------------------------------------------------

@needs_data
def test_pairs_by_name_in_one_folder():
    left, right = list_board_images(DATA, "left"), list_board_images(DATA, "right")
    assert list(left) == list(right) == ["01", "02", "03", "04", "05", "06", "07", "08", "09",
                                         "11", "12", "13", "14"]
    assert left["01"].name == "left01.jpg" and right["01"].name == "right01.jpg"


@needs_data
def test_calibrate_opencv_sample(tmp_path):
    out = tmp_path / "calib.json"
    res = run("calibrate", DATA, DATA, "--board", "chessboard:9x6:1", "--out", out)
    assert res.exit_code == 0, res.output
    calib = StereoCalibration.from_dict(json.loads(out.read_text()), str(out))
    assert calib.reprojection_error_px < 0.5
    assert abs(calib.baseline_mm - 3.3) < 0.1                 # in squares
    report = calib.extra["calibration_report"]
    assert report["verdict"] == "pass" and report["board"] == "chessboard:9x6:1"
    assert len(report["views_used"]) >= 11
    assert report["turntable"]["fitted"] is False
    assert "verdict: PASS" in res.output and "epipolar error" in res.output
    assert "baseline 3.3" in res.output and "NOT CALIBRATED" in res.output
    for key in report["views_used"]:
        assert f"\n{key} " in res.output


@needs_data
def test_verdict_failed_is_exit_1(tmp_path):
    out = tmp_path / "calib.json"
    res = run("calibrate", DATA, DATA, "--board", "chessboard:9x6:1", "--out", out,
              "--max-rms-px", "0.05")
    assert res.exit_code == 1, res.output
    assert "verdict: FAIL" in res.output
    assert json.loads(out.read_text())["calibration_report"]["verdict"] == "fail"


@needs_data
def test_wrong_board_finds_nothing(tmp_path):
    for name in ("left01.jpg", "right01.jpg", "left03.jpg", "right03.jpg"):
        shutil.copy(DATA / name, tmp_path / name)
    res = run("calibrate", tmp_path, tmp_path, "--board", "circles:4x11:1",
              "--out", tmp_path / "c.json")
    assert res.exit_code == 1
    assert "0 usable board pairs" in res.output and "circles:4x11:1" in res.output
    assert not (tmp_path / "c.json").exists()


@pytest.mark.parametrize("args, words", [
    (["--board", "chessboard:9x6"], "--board"),
    (["--board", "chessboard:9x6:1", "--direction", "up"], "--direction"),
    (["--board", "chessboard:9x6:1", "--dist-coeffs", "6"], "--dist-coeffs"),
])
def test_bad_usage_is_exit_2(tmp_path, args, words):
    res = run("calibrate", tmp_path, tmp_path, "--out", tmp_path / "c.json", *args)
    assert res.exit_code == 2
    assert words in res.output


def test_missing_or_empty_folder_is_exit_2(tmp_path):
    res = run("calibrate", tmp_path / "nope", tmp_path, "--board", "chessboard:9x6:1",
              "--out", tmp_path / "c.json")
    assert res.exit_code == 2 and "nope: no such folder" in res.output
    res = run("calibrate", tmp_path, tmp_path, "--board", "chessboard:9x6:1",
              "--out", tmp_path / "c.json")
    assert res.exit_code == 2 and "holds no board images" in res.output


@needs_data
def test_one_folder_without_camera_names_is_exit_2(tmp_path):
    for n in (1, 3):
        shutil.copy(DATA / f"left{n:02d}.jpg", tmp_path / f"{n:02d}.jpg")
    res = run("calibrate", tmp_path, tmp_path, "--board", "chessboard:9x6:1",
              "--out", tmp_path / "c.json")
    assert res.exit_code == 2 and "the same images for both cameras" in res.output


@needs_data
def test_unreadable_image_names_the_file(tmp_path):
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for n in (1, 3, 4, 6, 7, 8):
            shutil.copy(DATA / f"{side}{n:02d}.jpg", tmp_path / side / f"{n:02d}.jpg")
    (tmp_path / "right" / "09.jpg").write_bytes(b"not a jpeg at all")
    (tmp_path / "left" / "09.jpg").write_bytes((DATA / "left09.jpg").read_bytes())
    res = run("calibrate", tmp_path / "left", tmp_path / "right", "--board", "chessboard:9x6:1",
              "--out", tmp_path / "c.json")
    assert res.exit_code == 2
    assert str(tmp_path / "right" / "09.jpg") in res.output


# -- simulated rig with turntable -------------------------------------------------------------

@pytest.fixture(scope="module")
def sim_folders(tmp_path_factory):
    """A small rig (640x480) over a turntable it looks down on: 7 stereo pairs,
    and 6 left views of the board on the table named by encoder pulse."""
    root = tmp_path_factory.mktemp("sim")
    rig = replace(DEMO, image_size=(640, 480), focal_px=560.0, axis_distance_mm=500.0,
                  table_below_mm=350.0)
    base = rig_calibration(rig)
    calib = pitched(base, aim_pitch_deg(base))
    board = parse_board("chessboard:9x6:25")
    rl = pixel_rays(calib.left.K, calib.left.dist, calib.image_size)
    rr = pixel_rays(calib.right.K, calib.right.dist, calib.image_size)
    for i, (R, t) in enumerate(stereo_board_poses(calib, board, 7, (450.0, 650.0), seed=3)):
        write_board_image(root / "left" / f"{i:03d}.png",
                          render_board(board, calib.left.K, calib.left.dist, calib.image_size,
                                       (R, t), seed=i, rays=rl))
        write_board_image(root / "right" / f"{i:03d}.png",
                          render_board(board, calib.right.K, calib.right.dist, calib.image_size,
                                       (calib.R @ R, calib.R @ t + calib.T), seed=50 + i, rays=rr))
    pulses = [0, 400, 900, 1300, 1900, 2200]
    angles = 2 * np.pi * np.array(pulses) / 2500
    for p, pose in zip(pulses, turntable_board_poses(calib, board, angles, (20.0, 0.0))):
        write_board_image(root / "table" / "left" / f"{p:06d}.png",
                          render_board(board, calib.left.K, calib.left.dist, calib.image_size,
                                       pose, seed=p, rays=rl))
    write_json(root / "truth.json", calib.to_dict())
    return root, calib


def test_calibrate_with_turntable(sim_folders, tmp_path):
    root, truth = sim_folders
    out = tmp_path / "calib.json"
    res = run("calibrate", root / "left", root / "right", "--board", "chessboard:9x6:25",
              "--out", out, "--turntable", root / "table")
    assert res.exit_code == 0, res.output
    calib = StereoCalibration.from_dict(json.loads(out.read_text()), str(out))
    assert abs(calib.baseline_mm - truth.baseline_mm) < 0.5
    np.testing.assert_allclose(calib.left.K[0, 0], truth.left.K[0, 0], rtol=5e-3)
    angle = np.degrees(np.arccos(min(1.0, calib.turntable.axis @ truth.turntable.axis)))
    assert angle < 0.1
    assert np.linalg.norm(calib.turntable.origin - truth.turntable.origin) < 1.0
    table = calib.extra["calibration_report"]["turntable"]
    assert table["fitted"] and table["encoder_angles"] and table["residual_px"] < 0.2
    np.testing.assert_allclose(table["angles_deg"], [0, 57.6, 129.6, 187.2, 273.6, 316.8])
    assert "turntable: fitted from 6 views (encoder angles)" in res.output
    assert "fit residual" in res.output


def test_turntable_wrong_direction_is_exit_1(sim_folders, tmp_path):
    root, _ = sim_folders
    res = run("calibrate", root / "left", root / "right", "--board", "chessboard:9x6:25",
              "--out", tmp_path / "c.json", "--turntable", root / "table", "--direction", "cw")
    assert res.exit_code == 1
    assert "direction" in res.output and "table" in res.output


def test_turntable_copied_from_an_earlier_file(sim_folders, tmp_path):
    root, truth = sim_folders
    out = tmp_path / "calib.json"
    res = run("calibrate", root / "left", root / "right", "--board", "chessboard:9x6:25",
              "--out", out, "--turntable-from", root / "truth.json")
    assert res.exit_code == 0, res.output
    calib = StereoCalibration.from_dict(json.loads(out.read_text()))
    np.testing.assert_allclose(calib.turntable.origin, truth.turntable.origin)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    res = run("calibrate", root / "left", root / "right", "--board", "chessboard:9x6:25",
              "--out", out, "--turntable-from", bad)
    assert res.exit_code == 2 and str(bad) in res.output


def test_simulate_boards_command(tmp_path):
    res = run("simulate-boards", tmp_path / "sim", "--views", "3", "--turntable-views", "2",
              "--board", "chessboard:9x6:30")
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "sim" / "left").glob("*.png"))) == 3
    assert sorted(p.name for p in (tmp_path / "sim" / "turntable" / "left").iterdir()) == \
        ["000000.png", "000200.png"]
    truth = StereoCalibration.from_dict(json.loads((tmp_path / "sim" / "truth.json").read_text()))
    assert truth.extra["simulated"]["preset"] == "demo"
    assert run("simulate-boards", tmp_path / "x", "--preset", "nope").exit_code == 2


# -- gauge ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def gauge_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("gauge")
    cam = plane_camera((1028, 752), 16.0 / THESIS_PIXEL_MM / 4, 351.94)
    cyl = CylinderSpec(73.0, 125.0)
    centre = thesis_positions(cam, cyl)["right"]
    write_board_image(root / "right.png", render_cylinder(cam, cyl, centre))
    write_plane_camera(root / "camera.json", cam)
    return root


def test_gauge_json(gauge_files):
    res = run("gauge", gauge_files / "right.png", "--calibration", gauge_files / "camera.json",
              "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert abs(out["diameter_mm"] - 73.0) / 73.0 < 0.005
    assert abs(out["height_mm"] - 125.0) / 125.0 < 0.005
    assert out["case"] == 2 and len(out["abcd_px"]) == 4


def test_gauge_text(gauge_files):
    res = run("gauge", gauge_files / "right.png", "--calibration", gauge_files / "camera.json")
    assert res.exit_code == 0
    assert res.output.startswith("diameter 7") and "height   12" in res.output
    assert "a:b:c:d" in res.output


def test_gauge_errors(gauge_files, tmp_path):
    cam = gauge_files / "camera.json"
    res = run("gauge", tmp_path / "none.png", "--calibration", cam)
    assert res.exit_code == 2 and "none.png: no such file" in res.output
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG garbage")
    res = run("gauge", bad, "--calibration", cam)
    assert res.exit_code == 2 and str(bad) in res.output
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"format": "stereolaser.camera/1", "image_size": [10, 10]}))
    res = run("gauge", gauge_files / "right.png", "--calibration", wrong)
    assert res.exit_code == 2 and "wrong.json: plane: missing" in res.output
    blank = tmp_path / "blank.png"
    write_board_image(blank, np.full((752, 1028), 60, np.uint8))
    res = run("gauge", blank, "--calibration", cam)
    assert res.exit_code == 1 and "blank.png" in res.output
    small = tmp_path / "small.png"
    write_board_image(small, np.full((100, 100), 60, np.uint8))
    res = run("gauge", small, "--calibration", cam)
    assert res.exit_code == 2 and "100x100" in res.output


def test_simulate_gauge_then_measure(tmp_path):
    res = run("simulate-gauge", tmp_path, "--diameter-mm", "495", "--height-mm", "370",
              "--distance-mm", "1060.62", "--lens-mm", "8", "--sensor-scale", "0.2")
    assert res.exit_code == 0, res.output
    for name in ("left", "centre", "top"):
        res = run("gauge", tmp_path / f"{name}.png", "--calibration", tmp_path / "camera.json",
                  "--json")
        out = json.loads(res.output)
        assert abs(out["diameter_mm"] - 495.0) / 495.0 < 0.005, name
        assert abs(out["height_mm"] - 370.0) / 370.0 < 0.005, name


def test_gauge_rim_overlay_and_contours(tmp_path):
    """A can with a bright rim (issue 18): measured on its outer boundary and
    its foot, the contours used named in --json and drawn by --overlay; with
    only the rim's two edges to see, exit 1 and say why."""
    cam = plane_camera((1028, 752), 16.0 / THESIS_PIXEL_MM / 4, 351.94)
    cyl = CylinderSpec(73.0, 125.0)
    px_per_mm = cam.K[0, 0] / (351.94 - 125.0)
    look = CylinderLook(rim_width_mm=4.0 / px_per_mm, rim=250.0)
    positions = thesis_positions(cam, cyl)
    write_board_image(tmp_path / "rim.png", render_cylinder(cam, cyl, positions["top"], look))
    write_plane_camera(tmp_path / "camera.json", cam)
    res = run("gauge", tmp_path / "rim.png", "--calibration", tmp_path / "camera.json", "--json",
              "--overlay", tmp_path / "out" / "overlay.png")
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert abs(out["diameter_mm"] - 73.0) / 73.0 < 0.005
    assert abs(out["height_mm"] - 125.0) / 125.0 < 0.005
    used = out["contours_used"]
    roles = {c["index"]: c["role"] for c in out["contours"]}
    assert roles[used["top"]] == "top" and roles[used["bottom"]] == "bottom"
    assert "unused" in roles.values()              # the rim's inner edge
    drawn = cv2.imread(str(tmp_path / "out" / "overlay.png"), cv2.IMREAD_UNCHANGED)
    assert drawn.shape == (752, 1028, 3)
    text = run("gauge", tmp_path / "rim.png", "--calibration", tmp_path / "camera.json")
    assert "top: contour" in text.output and "bottom: contour" in text.output

    flat = CylinderLook(rim_width_mm=4.0 / px_per_mm, rim=250.0, wall_shading=0.0,
                        floor=110.0, inner_wall=110.0)
    write_board_image(tmp_path / "flat.png",
                      render_cylinder(cam, cyl, positions["centre"], flat))
    res = run("gauge", tmp_path / "flat.png", "--calibration", tmp_path / "camera.json",
              "--overlay", tmp_path / "flat-overlay.png")
    assert res.exit_code == 1 and "flat.png" in res.output and "rim" in res.output
    assert not (tmp_path / "flat-overlay.png").exists()
