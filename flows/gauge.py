"""The route of a single-image gauge: image + ``stereolaser.camera/1`` ->
``stages.rig.gauge`` -> diameter and height (thesis chapter 7)."""
from __future__ import annotations

import os
from pathlib import Path

from stages.rig.gauge import GaugeParams, GaugeResult, gauge, overlay
from stages.render.boards import pixel_rays
from stages.render.cylinder import CylinderSpec, plane_camera, render_cylinder, thesis_positions
from storage.boards import (read_board_image, read_plane_camera, write_board_image, write_json,
                            write_overlay_image, write_plane_camera)
from storage.errors import ImageError


def gauge_file(image_path: str | os.PathLike, camera_path: str | os.PathLike,
               params: GaugeParams = GaugeParams(),
               overlay_path: str | os.PathLike | None = None) -> GaugeResult:
    """Measure the cylinder in one image file; with ``overlay_path``, also
    write the image with the chosen contours and the figures drawn on it.

    Raises
    ------
    ImageError
        The image cannot be read or does not match the calibration's sensor.
    SchemaError
        The camera file cannot be read or is not ``stereolaser.camera/1``.
    GaugeError
        Nothing measurable: fewer than two elliptical contours.
    """
    camera = read_plane_camera(camera_path)
    image = read_board_image(image_path)
    w, h = camera.image_size
    if image.shape != (h, w):
        raise ImageError(os.fspath(image_path),
                         f"is {image.shape[1]}x{image.shape[0]} px, the camera in {camera_path} "
                         f"{w}x{h} px")
    result = gauge(image, camera, params)
    if overlay_path is not None:
        write_overlay_image(overlay_path, overlay(image, camera, result))
    return result


def gauge_lines(result: GaugeResult) -> list[str]:
    """A short text report of one measurement."""
    a, b, c, d = result.abcd_px
    top, bottom = result.top, result.bottom
    beyond = (f", the rim's outer edge {result.rim_outer_px:.2f} px outside it" if result.rim_outer_px
              else "")
    return [
        f"diameter {result.diameter_mm:.3f} mm (inner contour in the plane, circle RMS "
        f"{result.circle_rms_mm:.4f} mm)",
        f"height   {result.height_mm:.3f} mm (A Z/(A+B) {result.height_first_mm:.3f}, "
        f"D Z/(C+D) {result.height_second_mm:.3f})",
        f"case {result.case}; a:b:c:d = {a:.2f}:{b:.2f}:{c:.2f}:{d:.2f} px; "
        f"x = {result.scale_mm_per_px:.5f} mm/px; Z = {result.distance_mm:.3f} mm",
        f"contours: {result.points[0]} and {result.points[1]} edge points, ellipse RMS "
        f"{result.fit_rms_px[0]:.3f} / {result.fit_rms_px[1]:.3f} px",
        f"top: contour {result.top_index} of {len(result.contours)}{beyond} (r {top.radius:.2f} px at "
        f"{top.cx:.1f}, {top.cy:.1f}); bottom: contour {result.bottom_index} (r "
        f"{bottom.radius:.2f} px at {bottom.cx:.1f}, {bottom.cy:.1f}), top-view px",
    ]


def simulate_gauge(out_dir: str | os.PathLike, diameter_mm: float, height_mm: float,
                   distance_mm: float, focal_px: float, image_size: tuple[int, int],
                   seed: int = 0, tilt_deg: tuple[float, float] = (0.0, 0.0)) -> dict[str, Path]:
    """Write top views of a cylinder at the thesis's five positions with the
    camera file: ``OUT/camera.json``, ``OUT/<position>.png``, ``OUT/truth.json``."""
    out = Path(out_dir)
    camera = plane_camera(image_size, focal_px, distance_mm, tilt_deg=tilt_deg)
    cylinder = CylinderSpec(diameter_mm, height_mm)
    rays = pixel_rays(camera.K, camera.dist, camera.image_size)
    positions = thesis_positions(camera, cylinder)
    paths = {}
    for n, (name, centre) in enumerate(positions.items()):
        paths[name] = out / f"{name}.png"
        write_board_image(paths[name], render_cylinder(camera, cylinder, centre, seed=seed + n,
                                                       rays=rays))
    write_plane_camera(out / "camera.json", camera)
    write_json(out / "truth.json", {"diameter_mm": diameter_mm, "height_mm": height_mm,
                                    "distance_mm": distance_mm,
                                    "positions_mm": {k: list(v) for k, v in positions.items()}})
    paths["camera"] = out / "camera.json"
    return paths
