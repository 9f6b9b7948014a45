"""The route of a rig calibration: board folders -> detections -> mono and
stereo calibration -> turntable axis -> ``stereolaser.calibration/1``.

The work is in ``stages.rig`` (boards, stereo, turntable); files are ``storage.boards``'s. The
turntable comes from ``turntable_dir`` (left-camera images of a board lying
on the table, named by encoder pulse, e.g. ``000625.png``), or is copied
from an earlier calibration, or, with neither, a placeholder is written and
marked ``"fitted": false`` in ``calibration_report.turntable``.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas.calibration import StereoCalibration, Turntable
from stages.rig.boards import BoardSpec, Detection, DetectParams, common_points, detect_board
from stages.rig.stereo import CalibrationParams, StereoResult, calibrate_stereo, stereo_calibration
from stages.rig.turntable import TurntableFit, TurntableParams, fit_turntable
from stages.render.boards import (pitched, pixel_rays, render_board, stereo_board_poses,
                                  turntable_board_poses)
from stages.render.presets import preset
from stages.render.rig import rig_calibration
from storage.boards import (BoardFolderError, list_board_images, read_board_image,
                            read_calibration, write_board_image, write_calibration, write_json)
from storage.errors import ImageError


class CalibrationFailed(Exception):
    """Nothing to calibrate from: too few boards found, or a turntable fit the
    views do not allow. The message says which folder and why."""


@dataclass(eq=False)
class CalibrationRun:
    """What a calibration found, for the file and the report."""

    board: BoardSpec
    image_size: tuple[int, int]
    keys: list[str]
    paired: list[str]
    missing: dict[str, str]
    stereo: StereoResult
    turntable_source: str
    turntable_fit: TurntableFit | None = None
    turntable_keys: list[str] = field(default_factory=list)
    turntable_missing: list[str] = field(default_factory=list)
    max_rms_px: float = 0.5
    calibration: StereoCalibration | None = None

    @property
    def passed(self) -> bool:
        return self.stereo.passed(self.max_rms_px)


def _detect_all(paths: dict[str, Path], board: BoardSpec, detect: DetectParams,
                workers: int) -> tuple[dict[str, Detection | None], dict[str, tuple[int, int]]]:
    def one(item):
        key, path = item
        image = read_board_image(path)
        return key, detect_board(image, board, detect), (image.shape[1], image.shape[0])

    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(one, paths.items()))
    return {k: d for k, d, _ in results}, {k: s for k, _, s in results}


def _one_size(sizes: dict[str, tuple[int, int]], paths: dict[str, Path],
              expected: tuple[int, int] | None = None) -> tuple[int, int]:
    first = expected or next(iter(sizes.values()))
    for key, size in sizes.items():
        if size != first:
            raise ImageError(str(paths[key]), f"is {size[0]}x{size[1]} px, the other board "
                                              f"images {first[0]}x{first[1]} px")
    return first


def encoder_angles(keys: list[str], pulses_per_rev: int, direction: str) -> np.ndarray | None:
    """Table angles (rad, counter-clockwise seen from above) of views named by
    encoder pulse, or None when a name is not a pulse number."""
    try:
        pulses = np.array([int(k) for k in keys], np.float64)
    except ValueError:
        return None
    sign = 1.0 if direction == "ccw" else -1.0
    return sign * 2 * math.pi * pulses / pulses_per_rev


def _turntable_images(folder: Path) -> dict[str, Path]:
    left = folder / "left"
    return list_board_images(left if left.is_dir() else folder, "left")


def calibrate_folders(left_dir: str | os.PathLike, right_dir: str | os.PathLike, board: BoardSpec,
                      turntable_dir: str | os.PathLike | None = None,
                      turntable_from: str | os.PathLike | None = None,
                      pulses_per_rev: int = 2500, direction: str = "ccw",
                      params: CalibrationParams = CalibrationParams(),
                      detect: DetectParams = DetectParams(),
                      table: TurntableParams = TurntableParams(),
                      workers: int | None = None) -> CalibrationRun:
    """Calibrate the rig from its board folders.

    Raises
    ------
    BoardFolderError, ImageError, SchemaError
        A folder or image cannot be read (the error names it).
    CalibrationFailed
        Too few boards found, or the turntable views do not allow a fit.
    """
    workers = workers or min(8, os.cpu_count() or 1)
    left_paths = list_board_images(left_dir, "left")
    right_paths = list_board_images(right_dir, "right")
    if Path(left_dir).resolve() == Path(right_dir).resolve() and set(left_paths) == set(right_paths) \
            and all(left_paths[k] == right_paths[k] for k in left_paths):
        raise BoardFolderError(str(left_dir), "the same images for both cameras; name them "
                                              "left*/right* or give two folders")
    det_l, size_l = _detect_all(left_paths, board, detect, workers)
    det_r, size_r = _detect_all(right_paths, board, detect, workers)
    size = _one_size(size_l, left_paths)
    _one_size(size_r, right_paths, size)
    keys = sorted(set(left_paths) | set(right_paths))
    paired = [k for k in keys if k in left_paths and k in right_paths]
    missing: dict[str, str] = {}
    for k in keys:
        if k not in right_paths:
            missing[k] = "no right image"
        elif k not in left_paths:
            missing[k] = "no left image"
        elif det_l[k] is None or det_r[k] is None:
            missing[k] = {(True, True): "board not found in either image",
                          (True, False): "board not found in the left image",
                          (False, True): "board not found in the right image"}[
                (det_l[k] is None, det_r[k] is None)]
    empty = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2)))
    pairs = [common_points(det_l[k], det_r[k]) if det_l[k] is not None and det_r[k] is not None
             else empty for k in paired]
    # A board only one camera saw still helps that camera's own calibration.
    extra_l = [(det_l[k].object_points, det_l[k].image_points) for k in paired
               if det_l[k] is not None and det_r[k] is None]
    extra_l += [(det_l[k].object_points, det_l[k].image_points) for k in left_paths
                if k not in right_paths and det_l[k] is not None]
    extra_r = [(det_r[k].object_points, det_r[k].image_points) for k in paired
               if det_r[k] is not None and det_l[k] is None]
    extra_r += [(det_r[k].object_points, det_r[k].image_points) for k in right_paths
                if k not in left_paths and det_r[k] is not None]
    try:
        stereo = calibrate_stereo(pairs, size, params, extra_l, extra_r)
    except ValueError as exc:
        raise CalibrationFailed(f"{left_dir}, {right_dir}: {exc} (board {board.text})") from exc

    fit, source, t_keys, t_missing = None, "none", [], []
    if turntable_dir is not None:
        t_paths = _turntable_images(Path(turntable_dir))
        t_det, t_size = _detect_all(t_paths, board, detect, workers)
        _one_size(t_size, t_paths, size)
        t_keys = [k for k in t_paths if t_det[k] is not None]
        t_missing = [k for k in t_paths if t_det[k] is None]
        angles = encoder_angles(t_keys, pulses_per_rev, direction)
        try:
            fit = fit_turntable([t_det[k] for k in t_keys], stereo.left.K, stereo.left.dist,
                                angles, table)
        except ValueError as exc:
            raise CalibrationFailed(f"{turntable_dir}: {exc}") from exc
        turntable, source = fit.turntable, "fitted"
    elif turntable_from is not None:
        turntable, source = read_calibration(turntable_from).turntable, f"copied from {turntable_from}"
    else:
        turntable = _placeholder_turntable(stereo)
    run = CalibrationRun(board, size, keys, paired, missing, stereo, source, fit, t_keys, t_missing,
                         params.max_rms_px)
    run.calibration = stereo_calibration(stereo, size, turntable,
                                         {"calibration_report": report_dict(run)})
    return run


def _placeholder_turntable(stereo: StereoResult) -> Turntable:
    # Not a measurement: up is the left camera's -y and the origin the mean
    # board position; marked unfitted in the report so scans can refuse it.
    centres = [np.asarray(t, np.float64).ravel() for t in stereo.mono_left.tvecs]
    return Turntable(np.mean(centres, axis=0), np.array([0.0, -1.0, 0.0]))


def report_dict(run: CalibrationRun) -> dict:
    """The report as the ``calibration_report`` field of the file."""
    s = run.stereo
    used = {run.paired[i]: [float(v) for v in s.per_view_px[n]] for n, i in enumerate(s.used)}
    rejected = {run.paired[i]: why for i, why in s.reasons.items()}
    rejected.update({k: why for k, why in run.missing.items() if k not in rejected})
    out = {
        "board": run.board.text,
        "views_used": [run.paired[i] for i in s.used],
        "per_view_rms_px": used,
        "views_not_used": dict(sorted(rejected.items())),
        "mono_rms_px": {"left": s.mono_left.rms_px, "right": s.mono_right.rms_px},
        "stereo_rms_px": s.rms_px,
        "epipolar_rms_px": s.epipolar_rms_px,
        "epipolar_mean_px": s.epipolar_mean_px,
        "baseline_mm": s.baseline_mm,
        "max_rms_px": run.max_rms_px,
        "verdict": "pass" if run.passed else "fail",
        "turntable": {"fitted": run.turntable_fit is not None, "source": run.turntable_source},
    }
    if run.turntable_fit is not None:
        f = run.turntable_fit
        out["turntable"].update({
            "views_used": run.turntable_keys, "views_not_found": run.turntable_missing,
            "residual_px": f.residual_px, "residual_mm": f.residual_mm,
            "encoder_angles": f.encoder_angles, "angles_deg": np.degrees(f.angles_rad).tolist(),
            "board_tilt_deg": f.board_tilt_deg, "board_radius_mm": f.radius_mm,
        })
    return out


def report_lines(run: CalibrationRun) -> list[str]:
    """A short text report: views used and their RMS, errors, baseline, verdict."""
    s = run.stereo
    w, h = run.image_size
    lines = [f"board {run.board.text}, images {w}x{h} px, {len(run.paired)} pairs "
             f"({len(run.keys)} views)",
             f"{'view':<12} {'left px':>8} {'right px':>8}  status"]
    per = {i: s.per_view_px[n] for n, i in enumerate(s.used)}
    index = {k: i for i, k in enumerate(run.paired)}
    for k in run.keys:
        i = index.get(k)
        if i is not None and i in per:
            lines.append(f"{k:<12} {per[i][0]:8.3f} {per[i][1]:8.3f}  used")
        else:
            why = s.reasons.get(i, run.missing.get(k, "not used")) if i is not None else run.missing[k]
            lines.append(f"{k:<12} {'-':>8} {'-':>8}  {why}")
    lines += [
        f"mono RMS: left {s.mono_left.rms_px:.3f} px ({len(s.mono_left.used)} views), "
        f"right {s.mono_right.rms_px:.3f} px ({len(s.mono_right.used)} views)",
        f"stereo RMS {s.rms_px:.3f} px over {len(s.used)} pairs; epipolar error RMS "
        f"{s.epipolar_rms_px:.3f} px, mean {s.epipolar_mean_px:.3f} px",
        f"baseline {s.baseline_mm:.3f} mm, T = [{', '.join(f'{v:.3f}' for v in s.T)}] mm",
        f"left  fx {s.left.K[0, 0]:.2f} fy {s.left.K[1, 1]:.2f} cx {s.left.K[0, 2]:.2f} "
        f"cy {s.left.K[1, 2]:.2f} px",
        f"right fx {s.right.K[0, 0]:.2f} fy {s.right.K[1, 1]:.2f} cx {s.right.K[0, 2]:.2f} "
        f"cy {s.right.K[1, 2]:.2f} px",
    ]
    table = run.calibration.turntable
    if run.turntable_fit is not None:
        f = run.turntable_fit
        angles = "encoder angles" if f.encoder_angles else "angles fitted"
        lines.append(f"turntable: fitted from {len(run.turntable_keys)} views ({angles}"
                     + (f", board not found in {', '.join(run.turntable_missing)}"
                        if run.turntable_missing else "") + ")")
        lines.append(f"  axis [{', '.join(f'{v:.5f}' for v in table.axis)}], origin "
                     f"[{', '.join(f'{v:.3f}' for v in table.origin)}] mm")
        lines.append(f"  fit residual {f.residual_px:.3f} px, {f.residual_mm:.3f} mm; board tilt "
                     f"{f.board_tilt_deg:.3f} deg")
    elif run.turntable_source != "none":
        lines.append(f"turntable: {run.turntable_source}")
    else:
        lines.append("turntable: NOT CALIBRATED (no --turntable views): a placeholder is written; "
                     "scans need a fitted turntable")
    verdict = "PASS" if run.passed else "FAIL"
    op = "<=" if run.passed else ">"
    lines.append(f"verdict: {verdict} (stereo RMS {s.rms_px:.3f} px {op} {run.max_rms_px:g} px)")
    return lines


def write_run(path: str | os.PathLike, run: CalibrationRun) -> None:
    """Write the run's calibration file atomically."""
    write_calibration(path, run.calibration)


def simulate_boards(out_dir: str | os.PathLike, board: BoardSpec, preset_name: str = "demo",
                    views: int = 12, turntable_views: int = 8, seed: int = 0,
                    pitch_deg: float = 0.0, distance_factor: tuple[float, float] = (0.8, 1.2),
                    turntable_offset_mm: tuple[float, float] = (0.0, 0.0)) -> dict[str, Path]:
    """Write simulated board folders of a preset rig, with the true calibration.

    Layout: ``OUT/left/view_NN.png``, ``OUT/right/view_NN.png`` (stereo pairs),
    ``OUT/turntable/left/PPPPPP.png`` (the board lying on the table, named by
    encoder pulse, counter-clockwise), ``OUT/truth.json`` (the rig's true
    ``stereolaser.calibration/1``).

    ``pitch_deg`` tilts the rig down (deg) so that the table is seen less
    obliquely; ``distance_factor`` sets the stereo views' board distances
    as fractions of the camera-to-axis distance.
    """
    rig = preset(preset_name)
    calib = pitched(rig_calibration(rig), pitch_deg) if pitch_deg else rig_calibration(rig)
    out = Path(out_dir)
    lo, hi = (f * rig.axis_distance_mm for f in distance_factor)
    poses = stereo_board_poses(calib, board, views, (lo, hi), seed=seed)
    rays_l = pixel_rays(calib.left.K, calib.left.dist, calib.image_size)
    rays_r = pixel_rays(calib.right.K, calib.right.dist, calib.image_size)
    for i, (R, t) in enumerate(poses):
        write_board_image(out / "left" / f"view_{i:02d}.png",
                          render_board(board, calib.left.K, calib.left.dist, calib.image_size,
                                       (R, t), seed=2 * i + seed * 1000, rays=rays_l))
        write_board_image(out / "right" / f"view_{i:02d}.png",
                          render_board(board, calib.right.K, calib.right.dist, calib.image_size,
                                       (calib.R @ R, calib.R @ t + calib.T),
                                       seed=2 * i + 1 + seed * 1000, rays=rays_r))
    pulses = [int(round(i * rig.pulses_per_rev / turntable_views)) for i in range(turntable_views)]
    angles = np.array([2 * math.pi * p / rig.pulses_per_rev for p in pulses])
    for p, pose in zip(pulses, turntable_board_poses(calib, board, angles, turntable_offset_mm)):
        write_board_image(out / "turntable" / "left" / f"{p:06d}.png",
                          render_board(board, calib.left.K, calib.left.dist, calib.image_size,
                                       pose, seed=seed * 1000 + 500 + p, rays=rays_l))
    truth = calib.to_dict()
    truth["simulated"] = {"preset": preset_name, "board": board.text, "pitch_deg": pitch_deg,
                          "pulses_per_rev": rig.pulses_per_rev, "seed": seed}
    write_json(out / "truth.json", truth)
    return {"left": out / "left", "right": out / "right", "turntable": out / "turntable",
            "truth": out / "truth.json"}
