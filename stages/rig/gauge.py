"""Diameter and height of a cylinder from one calibrated top view (thesis
chapter 7, L1477-1616).

The route: subpixel edge points (Gaussian smoothing, Canny, the gradient
maximum refined along the gradient); lens distortion undone; the points
turned into the view of a virtual camera at the same centre looking straight
down on the measurement plane (for a camera perpendicular to the plane, as
in the thesis, this is the undistorted image itself, and for a slightly
tilted one it makes the thesis's geometry hold exactly); the two elliptical
contours grouped by RANSAC and fitted with Fitzgibbon's direct least squares
(``cv2.fitEllipseDirect``).

Diameter (section 7.3): the inner (bottom) contour's points are projected
onto the plane Z = 0 and an algebraic circle fitted, giving D1.

Height (section 7.4): along the image's horizontal (cases 1 and 2) or
vertical (case 3) through the principal point, a and d are the distances
between the two contours' first and second extreme points, b and c those
of the principal point to the inner contour's extremes (signed, so that the
relations hold wherever the cylinder stands). With x = D1 / (b + c) (7.5),
A = a x and so on (7.2), and Z the camera's distance to the plane,
h = A Z / (A + B) = D Z / (C + D) (7.7). Both are reported; the height is
(A + D) Z / (A + B + C + D), which weights the two sides by how well each
is conditioned.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from schemas.calibration import PlaneCamera


class GaugeError(ValueError):
    """Nothing measurable in the image: fewer than two elliptical contours."""


@dataclass(frozen=True)
class GaugeParams:
    """Parameters of the single-image gauge.

    Attributes
    ----------
    smooth_sigma_px:
        Gaussian smoothing before the gradient (px).
    edge_fraction:
        Canny's high threshold as a fraction of the strongest gradients
        (their ``edge_percentile``); the low threshold is half of it.
    edge_percentile:
        Percentile of the gradient magnitude taken as "the strongest".
    edge_noise_factor:
        ... but at least this many times the median gradient (noise).
    ransac_iterations:
        Circle hypotheses tried per contour.
    ransac_inlier_px:
        Distance (px) within which an edge point supports a hypothesis.
    refine_inlier_px:
        Distance (px) from the fitted ellipse within which points are kept
        for the final fit.
    refine_iterations:
        Fit, re-select inliers, fit again.
    crossing_exclusion_px:
        Points this close (px) to the other contour are left out of the final
        fits: where the two contours cross or touch, their edges mix.
    min_points:
        Fewest edge points a contour must have.
    min_coverage:
        Fraction of the contour's angle (around its centre) its points must
        cover.
    concentric_fraction:
        Case 1 (concentric) when the inner contour's centre lies within this
        fraction of its radius from the principal point.
    seed:
        RANSAC's random seed.
    undistort_iterations, undistort_epsilon_px:
        Stopping rule of point undistortion.
    """

    smooth_sigma_px: float = 1.0
    edge_fraction: float = 0.25
    edge_percentile: float = 99.99
    edge_noise_factor: float = 6.0
    ransac_iterations: int = 600
    ransac_inlier_px: float = 1.5
    refine_inlier_px: float = 0.8
    refine_iterations: int = 3
    crossing_exclusion_px: float = 4.0
    min_points: int = 40
    min_coverage: float = 0.5
    concentric_fraction: float = 0.05
    seed: int = 0
    undistort_iterations: int = 50
    undistort_epsilon_px: float = 1e-10


@dataclass(frozen=True)
class Ellipse:
    """An ellipse in the virtual top view (px): centre, semi-axes, angle (rad)."""

    cx: float
    cy: float
    a: float
    b: float
    angle: float

    def extremes(self, axis: int) -> tuple[float, float]:
        """The smallest and largest coordinate along image axis 0 (x) or 1 (y)."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        if axis == 0:
            half = np.sqrt((self.a * c) ** 2 + (self.b * s) ** 2)
            return self.cx - half, self.cx + half
        half = np.sqrt((self.a * s) ** 2 + (self.b * c) ** 2)
        return self.cy - half, self.cy + half

    @property
    def radius(self) -> float:
        return float(np.sqrt(self.a * self.b))

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Approximate (Sampson) distance of (n, 2) points to the ellipse (px)."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        x = (points[:, 0] - self.cx) * c + (points[:, 1] - self.cy) * s
        y = -(points[:, 0] - self.cx) * s + (points[:, 1] - self.cy) * c
        f = (x / self.a) ** 2 + (y / self.b) ** 2 - 1
        g = 2 * np.hypot(x / self.a ** 2, y / self.b ** 2)
        return np.abs(f) / np.maximum(g, 1e-12)

    def to_dict(self) -> dict:
        return {"centre_px": [self.cx, self.cy], "semi_axes_px": [self.a, self.b],
                "angle_rad": self.angle}


@dataclass(frozen=True)
class GaugeResult:
    """A cylinder measured in one image.

    Attributes
    ----------
    diameter_mm:
        D1, from the inner (bottom) contour in the plane Z = 0.
    height_mm:
        (A + D) Z / (A + B + C + D).
    height_first_mm, height_second_mm:
        The thesis's A Z / (A + B) and its cross-check D Z / (C + D) (7.7).
    case:
        1 (concentric), 2 (horizontal shift) or 3 (vertical shift).
    abcd_px:
        a, b, c, d in the virtual top view (px, signed).
    scale_mm_per_px:
        x = D1 / (b + c) (7.5).
    distance_mm:
        Z, the camera centre's distance to the plane.
    bottom, top:
        The fitted contours in the virtual top view.
    points:
        Edge points used for (bottom, top).
    fit_rms_px:
        RMS distance of the used points to their ellipse, (bottom, top).
    circle_rms_mm:
        RMS residual of the circle fitted in the plane.
    """

    diameter_mm: float
    height_mm: float
    height_first_mm: float
    height_second_mm: float
    case: int
    abcd_px: tuple[float, float, float, float]
    scale_mm_per_px: float
    distance_mm: float
    bottom: Ellipse
    top: Ellipse
    points: tuple[int, int]
    fit_rms_px: tuple[float, float]
    circle_rms_mm: float

    def to_dict(self) -> dict:
        return {
            "diameter_mm": self.diameter_mm, "height_mm": self.height_mm,
            "height_first_mm": self.height_first_mm, "height_second_mm": self.height_second_mm,
            "case": self.case, "abcd_px": list(self.abcd_px),
            "scale_mm_per_px": self.scale_mm_per_px, "distance_mm": self.distance_mm,
            "bottom_ellipse": self.bottom.to_dict(), "top_ellipse": self.top.to_dict(),
            "points": list(self.points), "fit_rms_px": list(self.fit_rms_px),
            "circle_rms_mm": self.circle_rms_mm,
        }


# -- edges ------------------------------------------------------------------------------------

def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return cv2.remap(img, x.astype(np.float32).reshape(-1, 1), y.astype(np.float32).reshape(-1, 1),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()


def edge_points(image: np.ndarray, params: GaugeParams = GaugeParams()) -> np.ndarray:
    """Subpixel edge points of an image (distorted pixel coordinates, px).

    Canny's edge pixels, each moved along its gradient to the maximum of a
    parabola through the gradient magnitude at -1, 0 and +1 px.

    Returns
    -------
    numpy.ndarray
        (n, 2) float64 (x, y) px.
    """
    img = np.asarray(image, np.float32)
    if image.dtype == np.uint16:
        img = img / 256.0
    smooth = cv2.GaussianBlur(img, (0, 0), params.smooth_sigma_px)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    mag = np.hypot(gx, gy)
    strong = float(np.percentile(mag, params.edge_percentile))
    high = max(params.edge_fraction * strong, params.edge_noise_factor * float(np.median(mag)))
    # Canny on the smoothed image, its thresholds on Sobel's unnormalised scale (x8).
    smooth8 = np.clip(np.rint(smooth), 0, 255).astype(np.uint8)
    edges = cv2.Canny(smooth8, 4 * high, 8 * high, apertureSize=3, L2gradient=True)
    rows, cols = np.nonzero(edges)
    if rows.size == 0:
        return np.zeros((0, 2))
    x, y = cols.astype(np.float64), rows.astype(np.float64)
    nx, ny = gx[rows, cols], gy[rows, cols]
    norm = np.maximum(np.hypot(nx, ny), 1e-12)
    nx, ny = nx / norm, ny / norm
    m0 = mag[rows, cols].astype(np.float64)
    mm = _bilinear(mag, x - nx, y - ny).astype(np.float64)
    mp = _bilinear(mag, x + nx, y + ny).astype(np.float64)
    curv = mm - 2 * m0 + mp
    ok = (curv < 0) & (m0 >= mm) & (m0 >= mp)
    delta = np.where(ok, 0.5 * (mm - mp) / np.where(ok, curv, -1.0), 0.0)
    ok &= np.abs(delta) <= 0.5
    return np.stack([x + delta * nx, y + delta * ny], axis=-1)[ok]


# -- the virtual top view ---------------------------------------------------------------------

def _up(camera: PlaneCamera) -> float:
    return 1.0 if (-camera.R.T @ camera.t)[2] > 0 else -1.0


def top_view_frame(camera: PlaneCamera) -> np.ndarray:
    """Rotation from the real camera's frame to the virtual top-view camera's
    (same centre, optical axis along the plane's downward normal, x axis the
    real camera's x projected onto the plane)."""
    up = _up(camera)
    z = np.array([0.0, 0.0, -up])                   # looking down, in the plane frame
    x = camera.R[0] - (camera.R[0] @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    virtual = np.stack([x, y, z])                   # plane -> virtual camera
    return virtual @ camera.R.T                     # real camera -> virtual camera


def distance_to_plane(camera: PlaneCamera) -> float:
    """Z: the camera centre's distance to the measurement plane (mm)."""
    return float(abs((-camera.R.T @ camera.t)[2]))


def to_top_view(points: np.ndarray, camera: PlaneCamera,
                params: GaugeParams = GaugeParams()) -> np.ndarray:
    """Distorted image points (n, 2) -> the virtual top view (n, 2), px, with
    the real camera's focal length and principal point."""
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, params.undistort_iterations,
            params.undistort_epsilon_px)
    norm = cv2.undistortPoints(np.asarray(points, np.float64).reshape(-1, 1, 2), camera.K,
                               camera.dist, criteria=crit).reshape(-1, 2)
    rays = np.column_stack([norm, np.ones(len(norm))]) @ top_view_frame(camera).T
    f, cx, cy = camera.K[0, 0], camera.K[0, 2], camera.K[1, 2]
    return np.column_stack([f * rays[:, 0] / rays[:, 2] + cx, f * rays[:, 1] / rays[:, 2] + cy])


def top_view_to_plane(points: np.ndarray, camera: PlaneCamera) -> np.ndarray:
    """Top-view points (n, 2) px -> their lines of sight cut with Z = 0, in
    the virtual camera's axes centred below the camera (n, 2) mm."""
    f, cx, cy = camera.K[0, 0], camera.K[0, 2], camera.K[1, 2]
    z = distance_to_plane(camera)
    return np.column_stack([(points[:, 0] - cx) / f * z, (points[:, 1] - cy) / f * z])


# -- contours ---------------------------------------------------------------------------------

def fit_ellipse(points: np.ndarray) -> Ellipse:
    """Fitzgibbon's direct least-squares ellipse through (n >= 5, 2) points (px)."""
    (cx, cy), (w, h), angle = cv2.fitEllipseDirect(np.asarray(points, np.float32).reshape(-1, 1, 2))
    return Ellipse(float(cx), float(cy), float(w) / 2, float(h) / 2, float(np.radians(angle)))


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic (Kasa) circle fit: centre (2,), radius and RMS residual, in
    the points' units."""
    A = np.column_stack([2 * points, np.ones(len(points))])
    b = (points ** 2).sum(axis=1)
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    centre = sol[:2]
    radius = float(np.sqrt(sol[2] + centre @ centre))
    rms = float(np.sqrt(np.mean((np.linalg.norm(points - centre, axis=1) - radius) ** 2)))
    return centre, radius, rms


def _circle_from_three(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    a, b, c = p
    d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
    if abs(d) < 1e-9:
        return None
    sa, sb, sc = a @ a, b @ b, c @ c
    ux = (sa * (b[1] - c[1]) + sb * (c[1] - a[1]) + sc * (a[1] - b[1])) / d
    uy = (sa * (c[0] - b[0]) + sb * (a[0] - c[0]) + sc * (b[0] - a[0])) / d
    centre = np.array([ux, uy])
    return centre, float(np.linalg.norm(a - centre))


def _coverage(points: np.ndarray, ellipse: Ellipse, bins: int = 72) -> float:
    ang = np.arctan2(points[:, 1] - ellipse.cy, points[:, 0] - ellipse.cx)
    hist = np.bincount(((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins, minlength=bins)
    return float((hist > 0).mean())


def _ransac_circle(points: np.ndarray, rng: np.random.Generator, params: GaugeParams,
                   max_radius: float) -> np.ndarray:
    best = np.zeros(len(points), bool)
    n = len(points)
    for _ in range(params.ransac_iterations):
        circle = _circle_from_three(points[rng.choice(n, 3, replace=False)])
        if circle is None or circle[1] > max_radius:
            continue
        centre, radius = circle
        inl = np.abs(np.linalg.norm(points - centre, axis=1) - radius) < params.ransac_inlier_px
        if inl.sum() > best.sum():
            best = inl
    return best


def _refine(points: np.ndarray, seed_mask: np.ndarray, params: GaugeParams) -> tuple[Ellipse, np.ndarray]:
    mask = seed_mask
    ellipse = fit_ellipse(points[mask])
    for _ in range(params.refine_iterations):
        mask = ellipse.distances(points) < params.refine_inlier_px
        if mask.sum() < 5:
            break
        ellipse = fit_ellipse(points[mask])
    return ellipse, mask


def find_contours(points: np.ndarray, params: GaugeParams = GaugeParams(),
                  max_radius_px: float = np.inf) -> list[tuple[Ellipse, np.ndarray]]:
    """Group top-view edge points into the two largest elliptical contours.

    Returns
    -------
    list of (Ellipse, mask)
        Up to two contours, each with the mask of the points it was fitted
        to, the fits repeated without the points near the other contour.
    """
    rng = np.random.default_rng(params.seed)
    remaining = np.ones(len(points), bool)
    found: list[tuple[Ellipse, np.ndarray]] = []
    for _ in range(2):
        idx = np.flatnonzero(remaining)
        if len(idx) < params.min_points:
            break
        seed = _ransac_circle(points[idx], rng, params, max_radius_px)
        if seed.sum() < params.min_points:
            break
        mask = np.zeros(len(points), bool)
        mask[idx[seed]] = True
        ellipse, mask = _refine(points, mask, params)
        if mask.sum() < params.min_points or _coverage(points[mask], ellipse) < params.min_coverage:
            break
        found.append((ellipse, mask))
        # Points of this contour, and what lies on it, are no one else's.
        remaining &= ellipse.distances(points) >= params.ransac_inlier_px
    if len(found) == 2:
        refits = []
        for k, (ellipse, _) in enumerate(found):
            other = found[1 - k][0]
            keep = ellipse.distances(points) < params.refine_inlier_px
            keep &= other.distances(points) >= params.crossing_exclusion_px
            if keep.sum() >= params.min_points:
                ellipse, keep = _refine(points, keep, params)
                keep &= other.distances(points) >= params.crossing_exclusion_px
                ellipse = fit_ellipse(points[keep])
            refits.append((ellipse, keep))
        found = refits
    return found


# -- measurement ------------------------------------------------------------------------------

def thesis_case(bottom: Ellipse, principal: tuple[float, float], concentric_fraction: float) -> int:
    """1 (concentric), 2 (shifted mostly horizontally) or 3 (vertically)."""
    dx, dy = bottom.cx - principal[0], bottom.cy - principal[1]
    if np.hypot(dx, dy) <= concentric_fraction * bottom.radius:
        return 1
    return 2 if abs(dx) >= abs(dy) else 3


def measure_cylinder(bottom: Ellipse, top: Ellipse, bottom_points: np.ndarray,
                     camera: PlaneCamera, params: GaugeParams = GaugeParams()) -> dict:
    """Diameter and height from the two contours (thesis sections 7.3-7.4).

    Parameters
    ----------
    bottom, top:
        The inner (bottom, in the plane) and outer (top rim) contours in the
        virtual top view (px).
    bottom_points:
        (n, 2) top-view points of the bottom contour (px).
    camera:
        The calibrated camera.

    Returns
    -------
    dict
        ``diameter_mm``, ``height_mm``, ``height_first_mm``,
        ``height_second_mm``, ``case``, ``abcd_px``, ``scale_mm_per_px``,
        ``distance_mm``, ``circle_rms_mm``.
    """
    z = distance_to_plane(camera)
    _, radius, circle_rms = fit_circle(top_view_to_plane(bottom_points, camera))
    d1 = 2 * radius
    principal = (float(camera.K[0, 2]), float(camera.K[1, 2]))
    case = thesis_case(bottom, principal, params.concentric_fraction)
    axis = 1 if case == 3 else 0
    p1, p2 = (v - principal[axis] for v in bottom.extremes(axis))
    q1, q2 = (v - principal[axis] for v in top.extremes(axis))
    a, b, c, d = p1 - q1, -p1, p2, q2 - p2
    x = d1 / (b + c)
    A, B, C, D = a * x, b * x, c * x, d * x
    return {
        "diameter_mm": float(d1),
        "height_mm": float((A + D) * z / (A + B + C + D)),
        "height_first_mm": float(A * z / (A + B)) if abs(A + B) > 0 else float("nan"),
        "height_second_mm": float(D * z / (C + D)) if abs(C + D) > 0 else float("nan"),
        "case": case,
        "abcd_px": (float(a), float(b), float(c), float(d)),
        "scale_mm_per_px": float(x),
        "distance_mm": z,
        "circle_rms_mm": circle_rms,
    }


def gauge(image: np.ndarray, camera: PlaneCamera, params: GaugeParams = GaugeParams()) -> GaugeResult:
    """Measure an open cylinder standing on the calibrated plane in one top view.

    Parameters
    ----------
    image:
        2D uint8 or uint16 array (rows, cols), the full sensor.
    camera:
        The camera and the measurement plane's pose (``stereolaser.camera/1``).
    params:
        Edge, grouping and case parameters.

    Raises
    ------
    GaugeError
        Fewer than two elliptical contours found.
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"expected a single-channel image, got shape {image.shape}")
    w, h = camera.image_size
    if image.shape != (h, w):
        raise ValueError(f"image is {image.shape[1]}x{image.shape[0]} px, the calibration's "
                         f"sensor {w}x{h} px")
    raw = edge_points(image, params)
    if len(raw) < 2 * params.min_points:
        raise GaugeError(f"only {len(raw)} edge points; no cylinder contours in the image")
    pts = to_top_view(raw, camera, params)
    contours = find_contours(pts, params, max_radius_px=float(np.hypot(w, h)))
    if len(contours) < 2:
        raise GaugeError(f"found {len(contours)} elliptical contour(s); a top view of a cylinder "
                         "shows two (its rim and its foot)")
    # The rim is nearer the camera, so its image is the larger.
    (bottom, mb), (top, mt) = sorted(contours, key=lambda c: c[0].radius)
    m = measure_cylinder(bottom, top, pts[mb], camera, params)
    rms = tuple(float(np.sqrt(np.mean(e.distances(pts[mk]) ** 2))) for e, mk in ((bottom, mb), (top, mt)))
    return GaugeResult(m["diameter_mm"], m["height_mm"], m["height_first_mm"],
                       m["height_second_mm"], m["case"], m["abcd_px"], m["scale_mm_per_px"],
                       m["distance_mm"], bottom, top, (int(mb.sum()), int(mt.sum())), rms,
                       m["circle_rms_mm"])
