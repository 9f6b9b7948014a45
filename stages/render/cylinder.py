"""A top view of an open cylinder standing on the measurement plane (thesis
chapter 7): a can or a drum, open at the top, seen by one calibrated camera
(``stereolaser.camera/1``).

Each pixel's line of sight is traced: it meets the thin wall (its outer face
or, through the opening, its inner face), the cylinder's floor, or the table
around it. Pixels where the surface changes are supersampled, so the rim
(the top circle) and the foot of the wall (the bottom circle) are
anti-aliased where the pinhole-plus-distortion model puts them; then optics
blur, shot and read noise.

A look may add what real top views show: a rim (the rolled top edge, a
ring on the plane z = height just inside the wall's outer radius) brighter
or darker than its surroundings; an inner wall whose grey level changes with
depth; a floor with a texture and a specular spot; a textured table. Textures
are sums of plane waves in plane coordinates (mm), so supersampling sees the
same surface as the pixel centres.

The thesis's five positions (section 7.5) are the cylinder's axis through
the point below the camera (centre: concentric contours, case 1), moved
along the image's horizontal (left, right: case 2) or vertical (top,
bottom: case 3).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from schemas.calibration import PlaneCamera
from stages.camera import project
from stages.render.boards import expose, undistort_normalised

POSITIONS = ("left", "right", "centre", "top", "bottom")
#: The thesis's camera (Genie Nano M4020): sensor (px) and pixel pitch (mm).
THESIS_SENSOR_PX = (4112, 3008)
THESIS_PIXEL_MM = 3.45e-3
#: Surface labels of a traced ray.
TABLE, FLOOR, INNER_WALL, OUTER_WALL, RIM = 0, 1, 2, 3, 4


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
    rim_width_mm:
        Radial width of the rim ring at the top (mm); 0 for none. It lies
        inside the wall's outer radius, so the cylinder's outline keeps its
        true diameter.
    rim:
        Grey level of the rim ring.
    inner_depth_shading:
        Change of the inner wall's grey level from the rim down to the floor
        (grey levels, linear in depth).
    floor_texture, table_texture:
        Amplitude (grey levels, per wave) of the floor's and table's texture.
    texture_waves:
        Plane waves per texture.
    texture_wavelength_mm:
        Shortest and longest wavelength of the texture waves (mm).
    texture_seed:
        Seed of the waves' directions, wavelengths and phases.
    spot_gain:
        Grey levels a specular spot adds to the floor at its centre; 0 for none.
    spot_offset:
        The spot's centre relative to the cylinder's axis, as fractions of
        the radius along plane X and Y.
    spot_radii:
        The spot's semi-axes as fractions of the radius.
    spot_angle_deg:
        Direction of the spot's first axis (deg from plane +X).
    spot_softness:
        Width of the spot's fall-off as a fraction of its semi-axes (0 for a
        sharp edge).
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
    rim_width_mm: float = 0.0
    rim: float = 245.0
    inner_depth_shading: float = 0.0
    floor_texture: float = 0.0
    table_texture: float = 0.0
    texture_waves: int = 6
    texture_wavelength_mm: tuple[float, float] = (2.0, 30.0)
    texture_seed: int = 0
    spot_gain: float = 0.0
    spot_offset: tuple[float, float] = (0.0, 0.0)
    spot_radii: tuple[float, float] = (0.15, 0.1)
    spot_angle_deg: float = 0.0
    spot_softness: float = 0.5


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
    if look.rim_width_mm > 0:
        # The rim ring lies on the top plane, above everything else.
        with np.errstate(divide="ignore", invalid="ignore"):
            lam_t = (up * cylinder.height_mm - c[2]) / d[:, 2]
        rho2 = (ox + lam_t * d[:, 0]) ** 2 + (oy + lam_t * d[:, 1]) ** 2
        r_in = max(r - look.rim_width_mm, 0.0)
        rim = np.isfinite(lam_t) & (lam_t > 0) & (rho2 <= r ** 2) & (rho2 >= r_in ** 2)
        label = np.where(rim, RIM, label)
    lam_w = np.where(np.isfinite(first), first, 0.0)
    phi = np.arctan2(oy + lam_w * d[:, 1], ox + lam_w * d[:, 0])
    shade = look.wall_shading * np.cos(phi - np.radians(look.light_azimuth_deg))
    depth = np.clip(cylinder.height_mm - up * (c[2] + lam_w * d[:, 2]), 0.0,
                    cylinder.height_mm) / cylinder.height_mm
    floor = np.full(label.shape, look.floor, np.float64)
    table = np.full(label.shape, look.table, np.float64)
    if look.floor_texture > 0 or look.table_texture > 0 or look.spot_gain > 0:
        # Plane coordinates relative to the axis (mm) where the ray meets Z = 0.
        px, py = np.where(np.isfinite(gx), gx, 0.0), np.where(np.isfinite(gy), gy, 0.0)
        waves = _texture_waves(look)
        on_floor, on_table = label == FLOOR, label == TABLE
        fx, fy = px[on_floor], py[on_floor]
        if look.floor_texture > 0:
            floor[on_floor] += look.floor_texture * _texture(fx, fy, waves[0])
        if look.spot_gain > 0:
            floor[on_floor] += look.spot_gain * _spot(fx / r, fy / r, look)
        if look.table_texture > 0:
            table[on_table] += look.table_texture * _texture(px[on_table] + centre_xy[0],
                                                             py[on_table] + centre_xy[1], waves[1])
    grey = np.choose(label, [table, floor,
                             look.inner_wall - shade + look.inner_depth_shading * depth,
                             look.outer_wall + shade, np.full(label.shape, look.rim)])
    return label.reshape(shape), grey.reshape(shape)


def _texture_waves(look: CylinderLook) -> tuple[np.ndarray, np.ndarray]:
    """(kx, ky, phase) of the floor's and the table's plane waves (rad/mm, rad)."""
    rng = np.random.default_rng([look.texture_seed, 31])
    out = []
    lo, hi = look.texture_wavelength_mm
    for _ in range(2):
        lam = np.exp(rng.uniform(np.log(lo), np.log(hi), look.texture_waves))
        theta = rng.uniform(0, np.pi, look.texture_waves)
        k = 2 * np.pi / lam
        out.append(np.stack([k * np.cos(theta), k * np.sin(theta),
                             rng.uniform(0, 2 * np.pi, look.texture_waves)], axis=-1))
    return out[0], out[1]


def _texture(x: np.ndarray, y: np.ndarray, waves: np.ndarray) -> np.ndarray:
    """Sum of unit plane waves at plane points (mm), scaled to unit RMS."""
    out = np.zeros(np.shape(x), np.result_type(x, np.float32))
    for kx, ky, ph in waves:
        out += np.sin(x * out.dtype.type(kx) + y * out.dtype.type(ky) + out.dtype.type(ph))
    return out * np.sqrt(2.0 / max(len(waves), 1))


def _spot(u: np.ndarray, v: np.ndarray, look: CylinderLook) -> np.ndarray:
    """A specular spot's profile (0..1) at floor points in radii from the axis."""
    a = np.radians(look.spot_angle_deg)
    du, dv = u - look.spot_offset[0], v - look.spot_offset[1]
    s = (du * np.cos(a) + dv * np.sin(a)) / look.spot_radii[0]
    t = (-du * np.sin(a) + dv * np.cos(a)) / look.spot_radii[1]
    q = np.sqrt(s ** 2 + t ** 2)
    soft = max(look.spot_softness, 1e-6)
    return np.clip((1.0 - q) / soft + 0.5, 0.0, 1.0)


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
    centre = np.asarray(centre_xy, np.float64)
    w, h = camera.image_size
    grey = _table(camera, look)
    # Away from the cylinder's outline everything is table: trace only its box.
    c0, r0, c1, r1 = _outline_box(camera, cylinder, centre)
    if c1 - c0 < 2 or r1 - r0 < 2:
        return expose(grey, look.blur_px, look.read_noise, look.shot_gain, look.bit_depth,
                      np.random.default_rng([seed, 29]))
    if rays is None:
        u, v = np.meshgrid(np.arange(c0, c1, dtype=np.float64), np.arange(r0, r1, dtype=np.float64))
        box_rays = undistort_normalised(np.stack([u, v], axis=-1), camera.K, camera.dist)
    else:
        box_rays = rays[r0:r1, c0:c1]
    label, box = _trace(camera, box_rays, cylinder, centre, look)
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


def _table(camera: PlaneCamera, look: CylinderLook, step_px: int = 8) -> np.ndarray:
    """Grey level of the bare table in every pixel (its texture where it has one).

    The texture's plane coordinates are traced on a grid every ``step_px``
    and interpolated between: they change smoothly across the sensor, while
    tracing every pixel would cost more than the rest of the render.
    """
    w, h = camera.image_size
    if look.table_texture <= 0:
        return np.full((h, w), look.table, np.float64)
    nu, nv = -(-w // step_px), -(-h // step_px)
    # Grid point j sits at pixel step*j + (step-1)/2: cv2.resize's pixel-centre convention.
    u, v = np.meshgrid(step_px * np.arange(nu) + (step_px - 1) / 2,
                       step_px * np.arange(nv) + (step_px - 1) / 2)
    rays = undistort_normalised(np.stack([u, v], axis=-1), camera.K, camera.dist)
    c = camera_centre(camera)
    d = np.concatenate([rays, np.ones((nv, nu, 1))], axis=-1) @ camera.R
    lam = -c[2] / d[..., 2]
    maps = [cv2.resize((c[k] + lam * d[..., k]).astype(np.float32), (nu * step_px, nv * step_px),
                       interpolation=cv2.INTER_LINEAR)[:h, :w] for k in (0, 1)]
    return look.table + look.table_texture * _texture(maps[0], maps[1],
                                                      _texture_waves(look)[1]).astype(np.float64)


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


#: How far (normalised image coordinates) a contour point's pixel may
#: undistort from its own ray and still count as in view (about 0.1 px at the
#: thesis's focal length; a folded point lands tenths off).
FOLD_TOLERANCE = 1e-4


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
    # Beyond the radius where the distortion polynomial turns, the forward
    # projection folds points back into the image, but the lens shows them
    # nowhere (each pixel's ray is the inverse's, inside the fold): a
    # contour there is out of view. Its pixels undistort to another ray.
    ideal = cam[:, :2] / cam[:, 2:3]
    back = undistort_normalised(uv, camera.K, camera.dist)
    if not np.all(np.abs(back - ideal) <= FOLD_TOLERANCE):
        return False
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


@dataclass(frozen=True)
class GaugeViewRanges:
    """The ranges a randomized gauge view is drawn from (uniform unless said).

    Attributes
    ----------
    tilt_max_deg:
        Largest tilt of the camera away from perpendicular (deg), in a
        random direction.
    k1, k2:
        Radial distortion coefficients.
    tangential_max:
        Largest |p1|, |p2|.
    principal_offset_px:
        Largest offset of the principal point from the sensor centre (px).
    fill:
        How far toward the image border an off-centre position moves, as a
        fraction of the farthest shift that keeps the cylinder in view.
    centre_jitter:
        Offset of the centre position from the nadir, as a fraction of the
        diameter (random direction).
    rim_kinds:
        Rim kinds drawn from, equally likely: bright, dark, absent.
    rim_width_px:
        Width of the rim ring in the image (px).
    rim_contrast:
        Grey levels a bright rim lies above (a dark one below) its
        brightest (darkest) neighbour.
    table:
        The table's grey level.
    inner_contrast, outer_contrast:
        Inner and outer wall above the table at the rim (grey levels).
    depth_shading:
        Change of the inner wall's grey level from rim to floor.
    floor_contrast:
        Floor against the inner wall at the floor, either sign.
    wall_shading:
        Amplitude of the walls' change around the cylinder.
    texture:
        Amplitude of each floor and table texture wave.
    spot_gain:
        Specular spot's brightness on the floor (0: none).
    blur_px, read_noise, shot_gain:
        Optics and sensor.
    """

    tilt_max_deg: float = 2.0
    k1: tuple[float, float] = (-0.15, 0.05)
    k2: tuple[float, float] = (-0.1, 0.15)
    tangential_max: float = 5e-4
    principal_offset_px: float = 20.0
    fill: tuple[float, float] = (0.3, 0.95)
    centre_jitter: float = 0.02
    rim_kinds: tuple[str, ...] = ("bright", "dark", "absent")
    rim_width_px: tuple[float, float] = (1.0, 8.0)
    rim_contrast: tuple[float, float] = (15.0, 60.0)
    table: tuple[float, float] = (20.0, 80.0)
    inner_contrast: tuple[float, float] = (40.0, 110.0)
    outer_contrast: tuple[float, float] = (50.0, 140.0)
    depth_shading: tuple[float, float] = (-40.0, 40.0)
    floor_contrast: tuple[float, float] = (35.0, 90.0)
    wall_shading: tuple[float, float] = (0.0, 25.0)
    texture: tuple[float, float] = (0.0, 12.0)
    spot_gain: tuple[float, float] = (0.0, 80.0)
    blur_px: tuple[float, float] = (0.5, 1.5)
    read_noise: tuple[float, float] = (0.5, 3.0)
    shot_gain: tuple[float, float] = (0.01, 0.08)


@dataclass(frozen=True)
class GaugeView:
    """One randomized view: the camera, where the cylinder stands, its look."""

    camera: PlaneCamera
    cylinder: CylinderSpec
    centre_xy: tuple[float, float]
    look: CylinderLook
    position: str
    rim_kind: str
    rim_width_px: float
    tilt_deg: tuple[float, float]

    def describe(self) -> dict:
        return {"position": self.position, "centre_mm": list(self.centre_xy),
                "rim": self.rim_kind, "rim_width_px": self.rim_width_px,
                "tilt_deg": list(self.tilt_deg), "dist": self.camera.dist.tolist(),
                "blur_px": self.look.blur_px, "spot_gain": self.look.spot_gain}


def random_gauge_view(rng: np.random.Generator, cylinder: CylinderSpec, distance_mm: float,
                      focal_px: float, image_size: tuple[int, int], position: str,
                      ranges: GaugeViewRanges = GaugeViewRanges()) -> GaugeView:
    """Draw a camera, a position of the kind ``position`` (one of
    :data:`POSITIONS`) and a look for a cylinder, from ``ranges``."""
    u = rng.uniform
    tilt_mag, tilt_dir = ranges.tilt_max_deg * np.sqrt(u(0, 1)), u(0, 2 * np.pi)
    tilt = (float(tilt_mag * np.cos(tilt_dir)), float(tilt_mag * np.sin(tilt_dir)))
    tm = ranges.tangential_max
    dist = (u(*ranges.k1), u(*ranges.k2), u(-tm, tm), u(-tm, tm), 0.0)
    po = ranges.principal_offset_px
    camera = plane_camera(image_size, focal_px, distance_mm, dist=dist, tilt_deg=tilt,
                          principal_offset_px=(u(-po, po), u(-po, po)))
    positions = thesis_positions(camera, cylinder, fill=u(*ranges.fill))
    centre = np.asarray(positions[position])
    if position == "centre":
        a = u(0, 2 * np.pi)
        centre = centre + ranges.centre_jitter * cylinder.diameter_mm * u(0, 1) * \
            np.array([np.cos(a), np.sin(a)])
    kind = ranges.rim_kinds[int(rng.integers(len(ranges.rim_kinds)))]
    width_px = u(*ranges.rim_width_px)
    # Image scale at the rim: px per mm at the top plane.
    px_per_mm = focal_px / (distance_mm - cylinder.height_mm)
    table = u(*ranges.table)
    inner = table + u(*ranges.inner_contrast)
    outer = table + u(*ranges.outer_contrast)
    inner_floor = inner + u(*ranges.depth_shading)
    floor = inner_floor + rng.choice([-1.0, 1.0]) * u(*ranges.floor_contrast)
    if not 10.0 <= floor <= 245.0:
        floor = inner_floor - (floor - inner_floor)
    floor = float(np.clip(floor, 5.0, 250.0))
    if kind == "bright":
        rim = min(max(inner, outer, table) + u(*ranges.rim_contrast), 255.0)
    else:
        rim = max(min(inner, table) - u(*ranges.rim_contrast), 0.0)
    look = CylinderLook(
        table=table, floor=floor, inner_wall=inner, outer_wall=outer,
        wall_shading=u(*ranges.wall_shading), light_azimuth_deg=u(0, 360),
        blur_px=u(*ranges.blur_px), read_noise=u(*ranges.read_noise),
        shot_gain=u(*ranges.shot_gain),
        rim_width_mm=0.0 if kind == "absent" else width_px / px_per_mm, rim=rim,
        inner_depth_shading=inner_floor - inner,
        floor_texture=u(*ranges.texture), table_texture=u(*ranges.texture),
        texture_seed=int(rng.integers(2 ** 31)),
        spot_gain=u(*ranges.spot_gain),
        spot_offset=tuple(0.7 * np.sqrt(u(0, 1)) * np.array([np.cos(a := u(0, 2 * np.pi)),
                                                               np.sin(a)])),
        spot_radii=(u(0.05, 0.25), u(0.05, 0.25)), spot_angle_deg=u(0, 180),
        spot_softness=u(0.1, 1.0))
    return GaugeView(camera, cylinder, (float(centre[0]), float(centre[1])), look, position,
                     kind, 0.0 if kind == "absent" else float(width_px), tilt)
