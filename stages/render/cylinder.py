"""A top view of an open cylinder standing on the measurement plane (thesis
chapter 7): a can or a drum, open at the top, seen by one calibrated camera
(``stereolaser.camera/1``).

Each pixel's line of sight is traced: it meets the thin wall (its outer face
or, through the opening, its inner face), the cylinder's floor, or the table
around it. Pixels where the surface changes are supersampled, so the rim
(the top circle) and the foot of the wall (the bottom circle) are
anti-aliased where the pinhole-plus-distortion model puts them; then optics
blur, shot and read noise.

The thesis's five positions (section 7.5) are the cylinder's axis through
the point below the camera (centre: concentric contours, case 1), moved
along the image's horizontal (left, right: case 2) or vertical (top,
bottom: case 3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.calibration import PlaneCamera
from stages.camera import project
from stages.render.boards import expose, pixel_rays, undistort_normalised

POSITIONS = ("left", "right", "centre", "top", "bottom")
#: The thesis's camera (Genie Nano M4020): sensor (px) and pixel pitch (mm).
THESIS_SENSOR_PX = (4112, 3008)
THESIS_PIXEL_MM = 3.45e-3
#: Surface labels of a traced ray.
TABLE, FLOOR, INNER_WALL, OUTER_WALL = 0, 1, 2, 3


@dataclass(frozen=True)
class CylinderSpec:
    """A right circular cylinder, open at the top, with a thin wall (mm)."""

    diameter_mm: float
    height_mm: float


@dataclass(frozen=True)
class CylinderLook:
    """Grey levels (8-bit scale), lighting and sensor of a cylinder view.

    Attributes
    ----------
    table, floor, inner_wall, outer_wall:
        Mean grey level of each surface.
    wall_shading:
        Amplitude of the walls' brightness change around the cylinder
        (grey levels), the light coming from ``light_azimuth_deg``.
    light_azimuth_deg:
        Direction of the light in the plane (deg from the plane's +X).
    supersample:
        Samples per pixel side where surfaces meet.
    blur_px, read_noise, shot_gain, bit_depth:
        As for :func:`stages.render.boards.expose`.
    """

    table: float = 45.0
    floor: float = 215.0
    inner_wall: float = 110.0
    outer_wall: float = 160.0
    wall_shading: float = 15.0
    light_azimuth_deg: float = 30.0
    supersample: int = 8
    blur_px: float = 0.7
    read_noise: float = 1.0
    shot_gain: float = 0.03
    bit_depth: int = 8


def plane_camera(image_size: tuple[int, int], focal_px: float, distance_mm: float,
                 dist: tuple[float, ...] = (-0.08, 0.1, 0.0, 0.0, 0.0),
                 tilt_deg: tuple[float, float] = (0.0, 0.0),
                 principal_offset_px: tuple[float, float] = (3.0, -2.0)) -> PlaneCamera:
    """A camera ``distance_mm`` above the measurement plane looking down.

    The plane frame has +Z up (toward the camera); the camera's x axis is
    the plane's +X and its centre lies above the plane origin. ``tilt_deg``
    turns the camera about its own x and y axes (deg), for cameras that are
    not quite perpendicular to the plane.
    """
    w, h = image_size
    K = np.array([[focal_px, 0.0, (w - 1) / 2 + principal_offset_px[0]],
                  [0.0, focal_px, (h - 1) / 2 + principal_offset_px[1]],
                  [0.0, 0.0, 1.0]])
    ax, ay = np.radians(tilt_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    R = ry @ rx @ np.diag([1.0, -1.0, -1.0])
    centre = np.array([0.0, 0.0, distance_mm])
    return PlaneCamera((int(w), int(h)), K, np.asarray(dist, np.float64), R, -R @ centre)


def camera_centre(camera: PlaneCamera) -> np.ndarray:
    """The camera's centre in the plane frame (mm)."""
    return -camera.R.T @ camera.t


def _trace(camera: PlaneCamera, rays: np.ndarray, cylinder: CylinderSpec,
           centre_xy: np.ndarray, look: CylinderLook) -> tuple[np.ndarray, np.ndarray]:
    """Surface label and grey level of each normalised ray (..., 2)."""
    shape = rays.shape[:-1]
    d_cam = np.concatenate([rays.reshape(-1, 2), np.ones((int(np.prod(shape)), 1))], axis=1)
    d = d_cam @ camera.R                           # directions in the plane frame
    c = camera_centre(camera)
    up = 1.0 if c[2] > 0 else -1.0
    r = cylinder.diameter_mm / 2
    ox, oy = c[0] - centre_xy[0], c[1] - centre_xy[1]
    # |(o + lam d)_xy| = r
    qa = d[:, 0] ** 2 + d[:, 1] ** 2
    qb = 2 * (ox * d[:, 0] + oy * d[:, 1])
    qc = ox ** 2 + oy ** 2 - r ** 2
    disc = qb ** 2 - 4 * qa * qc
    hit = disc >= 0
    sq = np.sqrt(np.where(hit, disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        lam1 = np.where(hit, (-qb - sq) / (2 * qa), np.inf)
        lam2 = np.where(hit, (-qb + sq) / (2 * qa), np.inf)
        lam_g = -c[2] / d[:, 2]
    lam_g = np.where(np.isfinite(lam_g) & (lam_g > 0), lam_g, np.inf)

    def on_wall(lam):
        z = up * (c[2] + lam * d[:, 2])
        return np.isfinite(lam) & (lam > 0) & (z >= 0) & (z <= cylinder.height_mm)

    l1 = np.where(on_wall(lam1), lam1, np.inf)
    l2 = np.where(on_wall(lam2), lam2, np.inf)
    first = np.minimum(np.minimum(l1, l2), lam_g)
    gx, gy = ox + lam_g * d[:, 0], oy + lam_g * d[:, 1]
    inside = gx ** 2 + gy ** 2 <= r ** 2
    label = np.where(inside, FLOOR, TABLE)
    label = np.where(first == l2, INNER_WALL, label)
    label = np.where(first == l1, OUTER_WALL, label)
    label = np.where(np.isfinite(first), label, TABLE)
    lam_w = np.where(np.isfinite(first), first, 0.0)
    phi = np.arctan2(oy + lam_w * d[:, 1], ox + lam_w * d[:, 0])
    shade = look.wall_shading * np.cos(phi - np.radians(look.light_azimuth_deg))
    grey = np.choose(label, [np.full(label.shape, look.table), np.full(label.shape, look.floor),
                             look.inner_wall - shade, look.outer_wall + shade])
    return label.reshape(shape), grey.reshape(shape)


def render_cylinder(camera: PlaneCamera, cylinder: CylinderSpec,
                    centre_xy: tuple[float, float] = (0.0, 0.0),
                    look: CylinderLook = CylinderLook(), seed: int = 0,
                    rays: np.ndarray | None = None) -> np.ndarray:
    """Render the camera's image of an open cylinder standing on the plane.

    Parameters
    ----------
    camera:
        The camera over the measurement plane.
    cylinder:
        Diameter and height (mm).
    centre_xy:
        The cylinder's axis on the plane, in the plane frame (mm).
    look:
        Grey levels, lighting, blur and noise.
    seed:
        Noise seed.
    rays:
        ``pixel_rays(camera.K, camera.dist, camera.image_size)`` when at hand.

    Returns
    -------
    numpy.ndarray
        (height, width) uint8 (uint16 for ``look.bit_depth == 16``).
    """
    if rays is None:
        rays = pixel_rays(camera.K, camera.dist, camera.image_size)
    centre = np.asarray(centre_xy, np.float64)
    w, h = camera.image_size
    grey = np.full((h, w), look.table, np.float64)
    # Away from the cylinder's outline everything is table: trace only its box.
    c0, r0, c1, r1 = _outline_box(camera, cylinder, centre)
    if c1 - c0 < 2 or r1 - r0 < 2:
        return expose(grey, look.blur_px, look.read_noise, look.shot_gain, look.bit_depth,
                      np.random.default_rng([seed, 29]))
    label, box = _trace(camera, rays[r0:r1, c0:c1], cylinder, centre, look)
    grey[r0:r1, c0:c1] = box
    # Pixels whose neighbourhood holds more than one surface are supersampled.
    mixed = np.zeros(label.shape, bool)
    mixed[:, 1:] |= label[:, 1:] != label[:, :-1]
    mixed[:, :-1] |= label[:, 1:] != label[:, :-1]
    mixed[1:, :] |= label[1:, :] != label[:-1, :]
    mixed[:-1, :] |= label[1:, :] != label[:-1, :]
    grown = mixed.copy()
    grown[1:, :] |= mixed[:-1, :]
    grown[:-1, :] |= mixed[1:, :]
    grown[:, 1:] |= mixed[:, :-1]
    grown[:, :-1] |= mixed[:, 1:]
    rows, cols = np.nonzero(grown)
    rows, cols = rows + r0, cols + c0
    n = look.supersample
    offs = (np.arange(n) + 0.5) / n - 0.5
    du, dv = np.meshgrid(offs, offs)
    sub = np.stack([cols[:, None] + du.ravel()[None], rows[:, None] + dv.ravel()[None]], axis=-1)
    sub_rays = undistort_normalised(sub, camera.K, camera.dist)
    _, sub_grey = _trace(camera, sub_rays, cylinder, centre, look)
    grey[rows, cols] = sub_grey.mean(axis=1)
    return expose(grey, look.blur_px, look.read_noise, look.shot_gain, look.bit_depth,
                  np.random.default_rng([seed, 29]))


def _outline_box(camera: PlaneCamera, cylinder: CylinderSpec, centre_xy: np.ndarray,
                 pad_px: int = 4, samples: int = 361) -> tuple[int, int, int, int]:
    """Pixel box (c0, r0, c1, r1) holding the cylinder's image, padded."""
    r = cylinder.diameter_mm / 2
    up = 1.0 if camera_centre(camera)[2] > 0 else -1.0
    phi = np.linspace(0, 2 * np.pi, samples)
    ring = [np.stack([centre_xy[0] + r * np.cos(phi), centre_xy[1] + r * np.sin(phi),
                      np.full_like(phi, z)], axis=-1) for z in (0.0, up * cylinder.height_mm)]
    cam = np.concatenate(ring) @ camera.R.T + camera.t
    w, h = camera.image_size
    if np.any(cam[:, 2] <= 0):
        return 0, 0, w, h
    uv = project(cam, camera.K, camera.dist)
    if not np.all(np.isfinite(uv)):
        return 0, 0, w, h
    c0, r0 = np.floor(uv.min(axis=0)).astype(int) - pad_px
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + pad_px + 1
    return max(int(c0), 0), max(int(r0), 0), min(int(c1), w), min(int(r1), h)


def _fits(camera: PlaneCamera, cylinder: CylinderSpec, centre_xy: np.ndarray,
          margin_px: float) -> bool:
    r = cylinder.diameter_mm / 2
    up = 1.0 if camera_centre(camera)[2] > 0 else -1.0
    phi = np.linspace(0, 2 * np.pi, 181)
    pts = []
    for z in (0.0, up * cylinder.height_mm):
        pts.append(np.stack([centre_xy[0] + r * np.cos(phi), centre_xy[1] + r * np.sin(phi),
                             np.full_like(phi, z)], axis=-1))
    cam = np.concatenate(pts) @ camera.R.T + camera.t
    if np.any(cam[:, 2] <= 0):
        return False
    uv = project(cam, camera.K, camera.dist)
    w, h = camera.image_size
    return bool(np.all(np.isfinite(uv)) and uv[:, 0].min() >= margin_px
                and uv[:, 1].min() >= margin_px and uv[:, 0].max() <= w - 1 - margin_px
                and uv[:, 1].max() <= h - 1 - margin_px)


def thesis_positions(camera: PlaneCamera, cylinder: CylinderSpec, fill: float = 0.8,
                     margin_px: float = 20.0) -> dict[str, tuple[float, float]]:
    """The thesis's five positions of the cylinder's axis on the plane (mm).

    ``centre`` is the point below the camera centre; ``left``/``right`` and
    ``top``/``bottom`` move it along the plane directions that the image's
    rows and columns run in, by ``fill`` times the farthest shift that keeps
    both contours ``margin_px`` inside the image.
    """
    c = camera_centre(camera)
    nadir = np.array([c[0], c[1]])
    ex = camera.R[0, :2] / np.linalg.norm(camera.R[0, :2])    # image +u in the plane
    ey = camera.R[1, :2] / np.linalg.norm(camera.R[1, :2])    # image +v in the plane
    out = {"centre": (float(nadir[0]), float(nadir[1]))}
    if not _fits(camera, cylinder, nadir, margin_px):
        raise ValueError(f"a cylinder of {cylinder.diameter_mm:g} x {cylinder.height_mm:g} mm "
                         "does not fit in the image at the centre position")
    for name, direction in (("left", -ex), ("right", ex), ("top", -ey), ("bottom", ey)):
        lo, hi = 0.0, 1.0
        while _fits(camera, cylinder, nadir + hi * direction, margin_px):
            lo, hi = hi, 2 * hi
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _fits(camera, cylinder, nadir + mid * direction, margin_px) \
                else (lo, mid)
        p = nadir + fill * lo * direction
        out[name] = (float(p[0]), float(p[1]))
    return {k: out[k] for k in POSITIONS}
