"""Diameter and height of a cylinder from one calibrated top view (thesis
chapter 7, L1477-1616).

The route: subpixel edge points (Gaussian smoothing, Canny, the gradient
maximum refined along the gradient); lens distortion undone; the points
turned into the view of a virtual camera at the same centre looking straight
down on the measurement plane (for a camera perpendicular to the plane, as
in the thesis, this is the undistorted image itself, and for a slightly
tilted one it makes the thesis's geometry hold exactly); every closed elliptical
contour in the view enumerated (centres voted for along the edge normals,
radii from the points around each centre) and fitted with Fitzgibbon's
direct least squares (``cv2.fitEllipseDirect``).

The two contours chosen are then located on the image's grey levels, not on
their gradient maxima: a blurred step beside a shading slope (an inner wall
shaded with depth) has its gradient maximum displaced by about
slope x blur^2 / step, and two edges a few px apart (a rim's) push each
other's maxima apart; a tenth of a px of the small cylinder's top radius is
half a percent of its height. Profiles across each contour, averaged over
sectors, are fitted with blurred steps that have a level and a slope on
either side (:func:`refine_edge` for the bottom, which gives the blur too;
:func:`refine_beside_rim` for the top, a rim's two edges fitted on all
sectors at once with one width, since they are concentric circles in the
top view; a rim narrower than the blur, whose edges merge with the step
into one blurred edge, as a box of one width and one grey level all round
at the step's outer edge, :func:`rim_box_fit`), each sector weighted by
its fit's precision, and circles fitted to the located points (in the
top view every circle of the cylinder is one). Profiles that would reach
the other contour or the wall's silhouette (:func:`silhouette_lines`) are
left out.

Which two contours are the top and the bottom is decided by geometry, not
by edge strength: in the virtual top view the image of a circle at height z
is a circle with centre pp + f P / (Z - z) and radius f r / (Z - z) (pp the
principal point, P the axis's offset from the nadir), so the bottom is the
top scaled about the principal point by s = (Z - h) / Z, 0 < s < 1. The top
is the outermost contour that has such a partner; the bottom is the
innermost of its best-supported partners. A pair that is concentric and only a rim's width apart
is what a rolled or polished top edge looks like (its two edges), not a top
and a bottom, and is rejected. Only contours that an edge runs along for
most of their length count (:func:`edge_support`): a textured floor gives
hundreds of circles through its edges that pass the other tests, and some
fit the model by chance inside the foot. Where no pair fits the model the gauge says
so rather than measuring the wrong contours. Where the first search finds
no pair, it is repeated with the model's family of bottoms searched, then
once more on the edges at a weaker threshold (a texture lifts the global
one above a contour's edge). Around each centre peak circles are also
sought by RANSAC: on a textured surface the normals scatter and the peaks
lie px off, too far for the radius seeds.

The top is the cylinder's outer boundary even where its edge is too weak
for the edge threshold (a dark rim against a dark textured table): beyond
the contour taken as the top, profiles averaged along it are searched for
the rim's outer step (opposite in sign to the contour's own), and where
most of the circle agrees on one, that is the top.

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

from dataclasses import dataclass, replace

import cv2
import numpy as np

from schemas.calibration import PlaneCamera
from stages.camera import project


class GaugeError(ValueError):
    """Nothing measurable in the image: no pair of elliptical contours that
    fits a cylinder's top and bottom."""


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
        Seed of the subsample of edge points that vote for centres.
    undistort_iterations, undistort_epsilon_px:
        Stopping rule of point undistortion.
    vote_bin_px:
        Cell size of the centre accumulator and step along the normals (px).
    vote_points:
        Most edge points that vote for centres (a random subsample).
    max_centres:
        Most accumulator peaks examined as contour centres.
    centre_peak_fraction:
        Peaks weaker than this fraction of the strongest are not examined.
    min_radius_px:
        Smallest contour radius considered (px).
    peak_error_px:
        How far (px) an accumulator peak may lie from a contour's centre.
    align_cos:
        An edge point belongs to a circle around a centre only where its
        normal is within arccos(align_cos) of the radial direction.
    seed_band_px:
        Half width of the band of points around a seed radius that a first
        circle is fitted to (px).
    min_circularity:
        Smallest minor/major axis ratio of a contour: in the top view every
        circle of the cylinder is a circle.
    max_fit_rms_px:
        Largest RMS distance of a contour's points to its ellipse (px).
    max_axis_difference_px:
        Largest difference (px) of a contour's semi-axes. A circle's image in
        the top view is a circle; an "ellipse" whose axes differ by px is
        fitted through two edges' points (the foot's and a texture's beside
        it, the top's and the foot's where they run close), off centre.
    min_density:
        Fewest edge points per px of a contour's circumference.
    sibling_reach_px:
        How far (px) beside each contour further concentric edges are looked
        for (the two edges of a rim).
    model_tolerance_px, model_tolerance_fraction:
        A bottom candidate fits the model when its centre lies within
        ``model_tolerance_px + model_tolerance_fraction * radius`` of the
        top's centre scaled toward the principal point by the radius ratio.
    top_radius_error_px:
        Error (px) of the top's radius before it is re-located beside a rim,
        allowed for in the model test.
    concentric_px:
        Two contours whose centres are closer than this (px) are concentric.
    rim_max_px:
        Contours at most this far apart (px, in radius; centres within it
        too) are edges of one rim, not a top and a bottom: the top is the
        outermost of them, and no bottom lies within it of the top.
    min_ratio, max_ratio:
        Bottom/top radius ratio s = (Z - h) / Z allowed: heights from
        (1 - max_ratio) Z to (1 - min_ratio) Z.
    rim_sectors:
        Sectors whose averaged profiles locate the top beside a rim.
    rim_margin_px:
        How far (px) the profiles reach beyond the top and the rim's other edge.
    rim_step_px:
        Sample spacing along the profiles (px).
    rim_sigma0_px:
        Starting blur (1 sigma, px) of the two-step fit.
    rim_sigma_range_px:
        Blurs outside this range mark a sector's fit as failed.
    rim_max_shift_px:
        Largest move (px) of the top by the fit; sectors beyond it are dropped.
    rim_line_guess_px:
        Beside a top with no other edge resolved, how much farther (px) than
        ``rim_margin_px`` the profiles reach either side (an unresolved
        rim's other edge lies within them).
    rim_two_step_gain:
        Beside a top with no other edge resolved, a rim's two edges (an
        unresolved rim, :func:`rim_box_fit`) replace one step where their
        RMS residual is below this fraction of
        one step's in at least ``min_coverage`` of the sectors.
    rim_unresolved_max_px:
        Widest (px) a rim that was not resolved as a contour of its own is
        taken to be: a wider box is no such rim.
    rim_width_starts_px, rim_level_start_contrasts:
        Widths (px) and grey levels (these many below the darkest and above
        the brightest level beside it) an unresolved rim's fit
        (:func:`rim_box_fit`) searches for its start.
    weak_edge_fraction, weak_edge_noise_factor:
        ``edge_fraction`` and ``edge_noise_factor`` of the second, weaker
        edge threshold, used where no pair fits at the first.
    ransac_reach_px:
        Around each accumulator peak, circles are also sought by RANSAC
        among the points whose normal lines pass this close (px), with
        centres this close to the peak.
    ransac_iterations:
        Circles through three points tried per RANSAC search.
    ransac_circles:
        Circles taken per peak (each from the points the ones before left).
    ransac_points:
        Most points (a random subsample) that RANSAC scores circles on.
    rim_outer_min_px:
        Nearest (px) outside the top that a rim's outer edge is looked for
        (closer, it is the same edge's blur).
    rim_outer_sigma_px:
        Smoothing (1 sigma, px) of the profiles before their slope is taken.
    rim_outer_snr:
        A sector's step outside the top counts where its mean slope is this
        many standard errors (over the sector's profiles) strong.
    rim_outer_agree_px:
        Sectors' outer steps within this (px) of their median are one edge.
    edge_refine_passes:
        Times the profiles across an isolated contour are taken and its
        edge located on them (:func:`refine_edge`), each pass around the
        ellipse the one before found.
    edge_outlier_mads:
        A sector whose located edge lies farther off the ellipse through
        all sectors than this many robust standard deviations (1.4826 MAD)
        of the sectors' is left out.
    edge_mad_floor_px:
        ... the deviation taken as at least this (px): sectors that agree
        to a hundredth of a px are not thinned by the rule.
    edge_se_floor_px:
        Located edge points are weighted by their sector's inverse variance
        (the fit's standard error of the step's position), the error taken
        as at least this (px), so that no few sectors carry the fit.
    support_arc_px:
        Length (px) of the arcs a contour's circumference is cut into to
        measure the fraction of it an edge runs along (:func:`edge_support`).
    support_tie:
        Bottom candidates whose support lies within this of the best
        candidate's are taken as equally well supported (the innermost of
        them is the foot).
    min_support:
        Least support of a closed contour (found, or taken as the top or the
        bottom): a contour of the cylinder is an edge along most of its
        length, a circle fitted through a texture's edges is bare between them.
    """

    smooth_sigma_px: float = 1.0
    edge_fraction: float = 0.1
    edge_percentile: float = 99.99
    edge_noise_factor: float = 6.0
    refine_inlier_px: float = 0.8
    refine_iterations: int = 3
    crossing_exclusion_px: float = 4.0
    min_points: int = 40
    min_coverage: float = 0.5
    concentric_fraction: float = 0.05
    seed: int = 0
    undistort_iterations: int = 50
    undistort_epsilon_px: float = 1e-10
    vote_bin_px: float = 2.0
    vote_points: int = 40000
    max_centres: int = 16
    centre_peak_fraction: float = 0.05
    min_radius_px: float = 8.0
    peak_error_px: float = 3.0
    align_cos: float = 0.9
    seed_band_px: float = 0.75
    min_circularity: float = 0.97
    max_fit_rms_px: float = 0.6
    max_axis_difference_px: float = 1.0
    min_density: float = 0.4
    sibling_reach_px: float = 12.0
    model_tolerance_px: float = 1.5
    model_tolerance_fraction: float = 0.004
    top_radius_error_px: float = 2.5
    concentric_px: float = 1.5
    rim_max_px: float = 10.0
    min_ratio: float = 0.02
    max_ratio: float = 0.995
    rim_sectors: int = 36
    rim_margin_px: float = 5.0
    rim_step_px: float = 0.25
    rim_sigma0_px: float = 1.2
    rim_sigma_range_px: tuple[float, float] = (0.3, 4.0)
    rim_max_shift_px: float = 3.0
    rim_line_guess_px: float = 1.5
    rim_two_step_gain: float = 0.7
    rim_unresolved_max_px: float = 3.0
    rim_width_starts_px: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    rim_level_start_contrasts: tuple[float, ...] = (10.0, 30.0, 60.0, 100.0)
    weak_edge_fraction: float = 0.05
    weak_edge_noise_factor: float = 3.0
    ransac_reach_px: float = 30.0
    ransac_iterations: int = 256
    ransac_circles: int = 2
    ransac_points: int = 6000
    rim_outer_min_px: float = 1.5
    rim_outer_sigma_px: float = 0.5
    rim_outer_snr: float = 4.0
    rim_outer_agree_px: float = 1.0
    edge_refine_passes: int = 2
    edge_outlier_mads: float = 3.0
    edge_mad_floor_px: float = 0.02
    edge_se_floor_px: float = 0.005
    support_arc_px: float = 2.0
    support_tie: float = 0.1
    min_support: float = 0.5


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
        Points used for (bottom, top): the bottom's are its edge located on
        the grey levels (:func:`refine_edge`, one per profile angle kept;
        its gradient maxima where that failed); where the top is a rim's outer
        edge located from the image's profiles (:func:`outer_rim_edge`), the
        top's are the edge points within ``refine_inlier_px`` of it (often
        none: the edge was too weak for the edge threshold).
    fit_rms_px:
        RMS distance of the used points to their ellipse, (bottom, top);
        NaN where there are none.
    circle_rms_mm:
        RMS residual of the circle fitted in the plane.
    contours:
        Every closed elliptical contour found, largest first.
    top_index, bottom_index:
        Which of ``contours`` were taken as the top and the bottom.
    rim_outer_px:
        Where the top contour found was a rim's inner edge: how far (px,
        top view) outside it the rim's outer edge, the top, was located;
        0 where the top is the contour found.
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
    contours: tuple[Contour, ...] = ()
    top_index: int = -1
    bottom_index: int = -1
    rim_outer_px: float = 0.0

    def to_dict(self) -> dict:
        return {
            "diameter_mm": self.diameter_mm, "height_mm": self.height_mm,
            "height_first_mm": self.height_first_mm, "height_second_mm": self.height_second_mm,
            "case": self.case, "abcd_px": list(self.abcd_px),
            "scale_mm_per_px": self.scale_mm_per_px, "distance_mm": self.distance_mm,
            "bottom_ellipse": self.bottom.to_dict(), "top_ellipse": self.top.to_dict(),
            "points": list(self.points), "fit_rms_px": list(self.fit_rms_px),
            "circle_rms_mm": self.circle_rms_mm,
            "contours_used": {"top": self.top_index, "bottom": self.bottom_index,
                              "top_beyond_px": self.rim_outer_px},
            "contours": [dict(c.to_dict(), role=self.role(c.index)) for c in self.contours],
        }

    def role(self, index: int) -> str:
        """What contour ``index`` was taken for: top, bottom or unused."""
        return {self.top_index: "top", self.bottom_index: "bottom"}.get(index, "unused")


# -- edges ------------------------------------------------------------------------------------

def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray, width: int = 4096) -> np.ndarray:
    # remap's maps are images (each side < 32767): lay the points out in rows.
    n = len(x)
    rows = -(-n // width)
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:n], my[:n] = x, y
    return cv2.remap(img, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).ravel()[:n]


def edge_points(image: np.ndarray, params: GaugeParams = GaugeParams()) -> np.ndarray:
    """Subpixel edge points of an image (distorted pixel coordinates, px).

    Canny's edge pixels, each moved along its gradient to the maximum of a
    parabola through the gradient magnitude at -1, 0 and +1 px.

    Returns
    -------
    numpy.ndarray
        (n, 2) float64 (x, y) px.
    """
    return edge_points_and_normals(image, params)[0]


def edge_points_and_normals(image: np.ndarray, params: GaugeParams = GaugeParams()
                            ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`edge_points` and each point's unit gradient direction, (n, 2) each."""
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
        return np.zeros((0, 2)), np.zeros((0, 2))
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
    return (np.stack([x + delta * nx, y + delta * ny], axis=-1)[ok],
            np.stack([nx, ny], axis=-1)[ok].astype(np.float64))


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


def normals_to_top_view(points: np.ndarray, normals: np.ndarray, top_points: np.ndarray,
                        camera: PlaneCamera, params: GaugeParams = GaugeParams(),
                        step_px: float = 0.5) -> np.ndarray:
    """Unit normals (n, 2) in the top view of image points with image normals.

    The edge's tangent is carried through the mapping (a normal is not: the
    undistortion stretches radially and tangentially by different amounts),
    and turned back by 90 degrees, keeping the normal's side."""
    tangent = np.column_stack([-normals[:, 1], normals[:, 0]])
    ahead = to_top_view(points + step_px * tangent, camera, params) - top_points
    out = np.column_stack([ahead[:, 1], -ahead[:, 0]])
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def from_top_view(points: np.ndarray, camera: PlaneCamera) -> np.ndarray:
    """Top-view points (n, 2) px -> distorted image pixels (n, 2)."""
    f, cx, cy = camera.K[0, 0], camera.K[0, 2], camera.K[1, 2]
    rays = np.column_stack([(points[:, 0] - cx) / f, (points[:, 1] - cy) / f, np.ones(len(points))])
    return project(rays @ top_view_frame(camera), camera.K, camera.dist)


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


def fit_circle_weighted(points: np.ndarray, weights: np.ndarray) -> Ellipse:
    """A circle through (n, 2) points (px) with a weight per point, as an
    Ellipse with equal semi-axes: the algebraic fit, then Gauss-Newton on
    the geometric distances.

    Located edge points (:func:`refine_edge`, :func:`refine_beside_rim`)
    are fitted with circles, not ellipses: in the virtual top view every
    circle of the cylinder is a circle, and where a sector's step is weak
    (a floor a few grey levels from the outer wall beside it, under a
    texture) an ellipse's two extra degrees of freedom follow it, while a
    circle is held by the rest of the contour."""
    pts = np.asarray(points, np.float64)
    w = np.asarray(weights, np.float64)
    w = w / w.sum()
    mean = w @ pts
    d = pts - mean
    A = np.column_stack([2 * d, np.ones(len(d))]) * np.sqrt(w)[:, None]
    sol = np.linalg.lstsq(A, (d ** 2).sum(axis=1) * np.sqrt(w), rcond=None)[0]
    c = sol[:2]
    r = float(np.sqrt(sol[2] + c @ c))
    for _ in range(10):
        v = d - c
        rho = np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-12)
        res = rho - r
        J = np.column_stack([-v / rho[:, None], -np.ones(len(d))])
        step = np.linalg.lstsq(J * np.sqrt(w)[:, None], -res * np.sqrt(w), rcond=None)[0]
        c, r = c + step[:2], r + float(step[2])
        if np.abs(step).max() < 1e-9:
            break
    return Ellipse(float(mean[0] + c[0]), float(mean[1] + c[1]), r, r, 0.0)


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


def _coverage(points: np.ndarray, ellipse: Ellipse, bins: int = 72) -> float:
    ang = np.arctan2(points[:, 1] - ellipse.cy, points[:, 0] - ellipse.cx)
    hist = np.bincount(((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins, minlength=bins)
    return float((hist > 0).mean())


@dataclass(frozen=True)
class Contour:
    """A closed elliptical contour found in the virtual top view.

    Attributes
    ----------
    index:
        Its number among the contours found (largest first).
    ellipse:
        The Fitzgibbon fit (px).
    points:
        Edge points fitted.
    coverage:
        Fraction of the angle around its centre that its points cover.
    rms_px:
        RMS distance of its points to the ellipse (px).
    support:
        Fraction of its circumference along which an edge runs
        (:func:`edge_support`).
    """

    index: int
    ellipse: Ellipse
    points: int
    coverage: float
    rms_px: float
    support: float = 1.0

    def to_dict(self) -> dict:
        return {"index": self.index, **self.ellipse.to_dict(), "radius_px": self.ellipse.radius,
                "points": self.points, "coverage": self.coverage, "rms_px": self.rms_px,
                "support": self.support}


def edge_support(points: np.ndarray, normals: np.ndarray, ellipse: Ellipse,
                 params: GaugeParams = GaugeParams()) -> float:
    """Fraction of an ellipse's circumference along which an edge runs.

    The circumference is cut into arcs of ``support_arc_px``; an arc is
    supported where an edge point lies within ``refine_inlier_px`` of the
    ellipse with its normal across it (within arccos(align_cos) of the
    radial direction). A contour's own edge, continuous, supports every arc
    (Canny's points lie at most sqrt(2) px apart along it), except where
    its contrast fades. A circle fitted through a texture's edges is
    supported only where one of them happens to run along it for a few px:
    those edges cross it as often, and the arcs between are bare.
    """
    if len(points) == 0:
        return 0.0
    d = points - np.array([ellipse.cx, ellipse.cy])
    r = np.hypot(d[:, 0], d[:, 1])
    near = ellipse.distances(points) < params.refine_inlier_px
    near &= np.abs((d * normals).sum(axis=1)) >= params.align_cos * np.maximum(r, 1e-9)
    arcs = max(int(2 * np.pi * ellipse.radius / params.support_arc_px), 8)
    ang = np.arctan2(d[near, 1], d[near, 0])
    hit = np.zeros(arcs, bool)
    hit[((ang + np.pi) / (2 * np.pi) * arcs).astype(int) % arcs] = True
    return float(hit.mean())


def _centre_peaks(points: np.ndarray, normals: np.ndarray, params: GaugeParams) -> np.ndarray:
    """Candidate circle centres (k, 2) px: every edge point votes along its
    normal, both ways, at the distances a contour's radius may have."""
    rng = np.random.default_rng(params.seed)
    if len(points) > params.vote_points:
        pick = rng.choice(len(points), params.vote_points, replace=False)
        points, normals = points[pick], normals[pick]
    lo = points.min(axis=0)
    span = points.max(axis=0) - lo
    bin_px = params.vote_bin_px
    nx, ny = (np.ceil(span / bin_px).astype(int) + 1)
    r_max = 0.5 * float(np.hypot(*span)) + bin_px
    steps = np.arange(params.min_radius_px, r_max, bin_px)
    steps = np.concatenate([-steps[::-1], steps])
    acc = np.zeros(nx * ny, np.float64)
    chunk = max(1, 4_000_000 // max(len(steps), 1))
    for k in range(0, len(points), chunk):
        p, n = points[k:k + chunk], normals[k:k + chunk]
        cx = ((p[:, 0:1] + steps[None] * n[:, 0:1] - lo[0]) / bin_px).round().astype(np.int64)
        cy = ((p[:, 1:2] + steps[None] * n[:, 1:2] - lo[1]) / bin_px).round().astype(np.int64)
        ok = (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
        acc += np.bincount((cy[ok] * nx + cx[ok]), minlength=nx * ny)
    acc = cv2.GaussianBlur(acc.reshape(ny, nx).astype(np.float32), (0, 0), 1.0)
    peak = (acc >= cv2.dilate(acc, np.ones((7, 7), np.uint8))) & \
        (acc >= params.centre_peak_fraction * float(acc.max())) & (acc > 0)
    rows, cols = np.nonzero(peak)
    order = np.argsort(-acc[rows, cols])[: params.max_centres]
    return np.column_stack([cols[order] * bin_px + lo[0], rows[order] * bin_px + lo[1]])


def _refine_centre(points: np.ndarray, normals: np.ndarray, centre: np.ndarray,
                   params: GaugeParams) -> np.ndarray:
    """The point nearest (least squares) to the normal lines that pass near
    ``centre``: every circle around it sends its normals through it."""
    c = np.asarray(centre, np.float64)
    for reach in (2 * params.vote_bin_px, params.vote_bin_px, 0.5 * params.vote_bin_px):
        d = points - c
        perp = np.abs(d[:, 0] * normals[:, 1] - d[:, 1] * normals[:, 0])
        use = (perp < reach) & (np.hypot(d[:, 0], d[:, 1]) >= params.min_radius_px)
        if use.sum() < params.min_points:
            break
        n = normals[use]
        # (I - n n^T) summed, and applied to the points.
        m = np.eye(2)[None] - n[:, :, None] * n[:, None, :]
        c = np.linalg.solve(m.sum(axis=0), np.einsum("kij,kj->i", m, points[use]))
    return c


def _band_centre(points: np.ndarray, normals: np.ndarray, centre: np.ndarray, radius: float,
                 params: GaugeParams) -> np.ndarray | None:
    """Centre of the circle through the aligned points within the peak error
    of (centre, radius); concentric edges in the band share it."""
    d = points - centre
    r = np.hypot(d[:, 0], d[:, 1])
    band = np.abs(r - radius) < params.peak_error_px + 0.5
    band &= np.abs((d * normals).sum(axis=1)) >= params.align_cos * np.maximum(r, 1e-9)
    if band.sum() < params.min_points:
        return None
    c, rad, _ = fit_circle(points[band])
    keep = band & (np.abs(np.hypot(*(points - c).T) - rad) < params.peak_error_px)
    if keep.sum() < params.min_points:
        return c
    return fit_circle(points[keep])[0]


def _radius_seeds(points: np.ndarray, normals: np.ndarray, centre: np.ndarray,
                  params: GaugeParams, bins: int = 72, step_px: float = 0.25,
                  window_px: float = 0.75) -> list[float]:
    """Radii around ``centre`` at which aligned edge points cover enough of
    the angle to be a closed contour (local maxima of the coverage)."""
    d = points - centre
    r = np.hypot(d[:, 0], d[:, 1])
    ok = r >= params.min_radius_px
    ok[ok] = np.abs((d[ok] * normals[ok]).sum(axis=1)) >= params.align_cos * r[ok]
    if ok.sum() < params.min_points:
        return []
    rr = r[ok]
    ang = np.arctan2(d[ok, 1], d[ok, 0])
    a_bin = ((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    r_bin = (rr / step_px).astype(int)
    nr = int(r_bin.max()) + 1
    hist = np.zeros((nr, bins), bool)
    hist[r_bin, a_bin] = True
    w = int(round(window_px / step_px))
    spread = hist.copy()
    for k in range(1, w + 1):
        spread[k:] |= hist[:-k]
        spread[:-k] |= hist[k:]
    cover = spread.mean(axis=1)
    # Local maxima over +-1 px, the plateau's middle taken once.
    reach = int(round(1.0 / step_px))
    pad = np.pad(cover, reach)
    best = np.max([pad[k:k + nr] for k in range(2 * reach + 1)], axis=0)
    cand = np.flatnonzero((cover >= best) & (cover >= 0.8 * params.min_coverage))
    seeds: list[float] = []
    for k in cand:
        if seeds and (k + 0.5) * step_px - seeds[-1] < 1.0:
            continue
        seeds.append((k + 0.5) * step_px)
    return [v for v in seeds if v >= params.min_radius_px]


def _model_seeds(points: np.ndarray, normals: np.ndarray, top: Ellipse,
                 principal: tuple[float, float], params: GaugeParams, bins: int = 72,
                 step_px: float = 0.5) -> list[tuple[np.ndarray, float]]:
    """Bottom candidates for ``top`` by the model: circles of centre
    pp + s (c_top - pp) and radius s r_top, s in [min_ratio, max_ratio],
    at which aligned edge points cover enough of the angle.

    Each point's s solves |q - s v|^2 = s^2 r^2 (q = p - pp, v = c_top - pp),
    so the family is searched in one pass; the centre vote can miss a foot
    whose votes drown beside the top's (the rim's lines pass near it)."""
    pp = np.asarray(principal, np.float64)
    v = np.array([top.cx, top.cy]) - pp
    r = top.radius
    q = points - pp
    qa = float(v @ v - r * r)
    qb = -2.0 * (q @ v)
    qc = (q * q).sum(axis=1)
    roots = []
    if abs(qa) < 1e-9:
        with np.errstate(divide="ignore", invalid="ignore"):
            roots.append(-qc / qb)
    else:
        disc = np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))
        roots += [(-qb + disc) / (2 * qa), (-qb - disc) / (2 * qa)]
    r_bins, a_bins = [], []
    for sv in roots:
        ok = np.isfinite(sv) & (sv >= params.min_ratio) & (sv <= params.max_ratio)
        if not ok.any():
            continue
        sv, p, n = sv[ok], points[ok], normals[ok]
        d = p - (pp + sv[:, None] * v)
        rad = sv * r
        aligned = np.abs((d * n).sum(axis=1)) >= params.align_cos * np.maximum(rad, 1e-9)
        ang = np.arctan2(d[aligned, 1], d[aligned, 0])
        r_bins.append((rad[aligned] / step_px).astype(int))
        a_bins.append(((ang + np.pi) / (2 * np.pi) * bins).astype(int) % bins)
    if not r_bins:
        return []
    rb, ab = np.concatenate(r_bins), np.concatenate(a_bins)
    if rb.size < params.min_points:
        return []
    nr = int(rb.max()) + 1
    hist = np.zeros((nr + 2, bins), bool)
    hist[rb, ab] = True
    spread = hist.copy()
    spread[1:] |= hist[:-1]
    spread[:-1] |= hist[1:]
    cover = spread.mean(axis=1)
    reach = int(round(1.0 / step_px))
    pad = np.pad(cover, reach)
    best = np.max([pad[k:k + len(cover)] for k in range(2 * reach + 1)], axis=0)
    seeds = []
    for k in np.flatnonzero((cover >= best) & (cover >= 0.8 * params.min_coverage)):
        radius = (k + 0.5) * step_px
        if radius < params.min_radius_px or (seeds and radius - seeds[-1][1] < 1.0):
            continue
        sv = radius / r
        seeds.append((pp + sv * v, radius))
    return seeds


def _ransac_circles(points: np.ndarray, normals: np.ndarray, peak: np.ndarray,
                    params: GaugeParams, rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    """Circles (centre, radius) around an accumulator peak, by RANSAC.

    The peak can lie 10 px or more from a large contour's centre: on a
    textured surface the edge normals scatter by a few degrees, which at a
    radius of 400 px spreads the votes over tens of px, and another
    contour's votes beside them pull the peak toward it; the radius seeds
    around such a peak cover too little of the angle. Circles through three
    edge points whose normal lines pass near the peak are scored by the
    aligned points within a px of them; the best, then the best of the
    points left, are returned.
    """
    d = points - peak
    perp = np.abs(d[:, 0] * normals[:, 1] - d[:, 1] * normals[:, 0])
    sel = np.flatnonzero((perp < params.ransac_reach_px) &
                         (np.hypot(d[:, 0], d[:, 1]) >= params.min_radius_px))
    if len(sel) > params.ransac_points:
        sel = np.sort(rng.choice(sel, params.ransac_points, replace=False))
    out = []
    for _ in range(params.ransac_circles):
        if len(sel) < params.min_points:
            break
        p, n = points[sel], normals[sel]
        tri = rng.integers(0, len(sel), (params.ransac_iterations, 3))
        a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
        # The circumcentre of each triple.
        den = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1])
                   + c[:, 0] * (a[:, 1] - b[:, 1]))
        ok = np.abs(den) > 1e-9
        den = np.where(ok, den, 1.0)
        sa, sb, sc = (a ** 2).sum(1), (b ** 2).sum(1), (c ** 2).sum(1)
        ux = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / den
        uy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / den
        centres = np.column_stack([ux, uy])
        radii = np.hypot(*(a - centres).T)
        ok &= (np.hypot(*(centres - peak).T) < params.ransac_reach_px) & \
            (radii >= params.min_radius_px)
        if not ok.any():
            break
        centres, radii = centres[ok], radii[ok]
        score = np.zeros(len(centres))
        for k in range(0, len(centres), 64):
            dd = p[None] - centres[k:k + 64, None]
            r = np.hypot(dd[..., 0], dd[..., 1])
            aligned = np.abs((dd * n[None]).sum(-1)) >= params.align_cos * r
            score[k:k + 64] = ((np.abs(r - radii[k:k + 64, None]) < 1.0) & aligned).sum(1)
        best = int(np.argmax(score))
        if score[best] < params.min_points:
            break
        out.append((centres[best], float(radii[best])))
        r = np.hypot(*(p - centres[best]).T)
        sel = sel[np.abs(r - radii[best]) >= 2.0]
    return out


def _refine(points: np.ndarray, mask: np.ndarray, params: GaugeParams) -> tuple[Ellipse, np.ndarray]:
    ellipse = fit_ellipse(points[mask])
    for _ in range(params.refine_iterations):
        mask = ellipse.distances(points) < params.refine_inlier_px
        if mask.sum() < 5:
            break
        ellipse = fit_ellipse(points[mask])
    return ellipse, mask


def _contour_at(points: np.ndarray, normals: np.ndarray, centre: np.ndarray, radius: float,
                params: GaugeParams, near: np.ndarray | None = None
                ) -> tuple[Ellipse, np.ndarray] | None:
    """The closed contour through the edge points around (centre, radius), or None."""
    d = points - centre
    r = np.hypot(d[:, 0], d[:, 1])
    band = np.abs(r - radius) < params.seed_band_px
    band &= np.abs((d * normals).sum(axis=1)) >= params.align_cos * np.maximum(r, 1e-9)
    if near is not None:
        band &= near
    if band.sum() < params.min_points:
        return None
    # A seed centre a px or two off: widen the band, then narrow it as the
    # fit closes in, so that an arc the first band missed is taken up.
    for width in (2.0, 1.2):
        c, rad, _ = fit_circle(points[band])
        band = np.abs(np.hypot(*(points - c).T) - rad) < width
        if near is not None:
            band &= near
        if band.sum() < params.min_points:
            return None
    try:
        ellipse, mask = _refine(points, band, params)
    except cv2.error:
        return None
    if not _acceptable(points, normals, mask, ellipse, params):
        return None
    return ellipse, mask


def _acceptable(points: np.ndarray, normals: np.ndarray, mask: np.ndarray, ellipse: Ellipse,
                params: GaugeParams) -> bool:
    n = int(mask.sum())
    if n < params.min_points or not np.isfinite([ellipse.a, ellipse.b, ellipse.cx]).all():
        return False
    if min(ellipse.a, ellipse.b) < params.min_circularity * max(ellipse.a, ellipse.b) or \
            abs(ellipse.a - ellipse.b) > params.max_axis_difference_px:
        return False
    if ellipse.radius < params.min_radius_px:
        return False
    if n < params.min_density * 2 * np.pi * ellipse.radius:
        return False
    rms = float(np.sqrt(np.mean(ellipse.distances(points[mask]) ** 2)))
    if rms > params.max_fit_rms_px or _coverage(points[mask], ellipse) < params.min_coverage:
        return False
    # A circle through a texture's scattered edges covers the angle in coarse
    # bins but is bare between them; left in, each would seed searches of
    # its own (hundreds on a textured floor).
    return edge_support(points[mask], normals[mask], ellipse, params) >= params.min_support


def find_contours(points: np.ndarray, normals: np.ndarray,
                  params: GaugeParams = GaugeParams(),
                  principal: tuple[float, float] | None = None
                  ) -> list[tuple[Contour, np.ndarray]]:
    """Every closed elliptical contour among the top-view edge points.

    Parameters
    ----------
    points, normals:
        (n, 2) top-view edge points (px) and their unit normals.
    principal:
        The principal point (px); given, every contour found is also
        searched for bottoms along the model's family (:func:`_model_seeds`).

    Returns
    -------
    list of (Contour, mask)
        Largest first, each with the mask of the points fitted; contours
        that coincide (centres and radii within a refinement band) once.
    """
    found: list[tuple[Ellipse, np.ndarray]] = []

    def add(hit):
        if hit is None:
            return
        e, m = hit
        for k, (f, fm) in enumerate(found):
            if np.hypot(e.cx - f.cx, e.cy - f.cy) < params.concentric_px and \
                    abs(e.radius - f.radius) < 2 * params.refine_inlier_px:
                if m.sum() > fm.sum():
                    found[k] = (e, m)
                return
        found.append((e, m))

    seen: list[tuple[np.ndarray, float]] = []
    rng = np.random.default_rng(params.seed)
    for peak in _centre_peaks(points, normals, params):
        # The peak is a few px off (normals are good to a degree or two):
        # coarse radii first, a circle through each coarse band for a better
        # centre, then the fine radii around that centre.
        for coarse in _radius_seeds(points, normals, peak, params, step_px=0.5,
                                    window_px=params.peak_error_px):
            centre = _band_centre(points, normals, peak, coarse, params)
            if centre is None or any(np.hypot(*(centre - c)) < params.concentric_px and
                                     abs(coarse - r) < params.peak_error_px for c, r in seen):
                continue
            seen.append((centre, coarse))
            for radius in _radius_seeds(points, normals, centre, params):
                if abs(radius - coarse) <= params.peak_error_px + params.sibling_reach_px:
                    add(_contour_at(points, normals, centre, radius, params))
        for centre, radius in _ransac_circles(points, normals, peak, params, rng):
            add(_contour_at(points, normals, centre, radius, params))
    # Around each contour's own centre: the concentric edges beside it (a
    # rim's other edge).
    for e, _ in list(found):
        centre = np.array([e.cx, e.cy])
        for radius in _radius_seeds(points, normals, centre, params):
            if abs(radius - e.radius) <= params.sibling_reach_px:
                add(_contour_at(points, normals, centre, radius, params))
    if principal is not None:
        # Only around the outermost contour of each rim's group (a top
        # candidate, see choose_pair): bottoms are searched for tops.
        for e, _ in list(found):
            if any(f.radius > e.radius and f.radius - e.radius <= params.rim_max_px and
                   np.hypot(f.cx - e.cx, f.cy - e.cy) <= params.rim_max_px for f, _ in found):
                continue
            for centre, radius in _model_seeds(points, normals, e, principal, params):
                add(_contour_at(points, normals, centre, radius, params))
    found.sort(key=lambda c: -c[0].radius)
    return [(Contour(k, e, int(m.sum()), _coverage(points[m], e),
                     float(np.sqrt(np.mean(e.distances(points[m]) ** 2))),
                     edge_support(points[m], normals[m], e, params)), m)
            for k, (e, m) in enumerate(found)]


def model_mismatch(top: Ellipse, bottom: Ellipse, principal: tuple[float, float]) -> float:
    """Distance (px) of the bottom's centre from where the model puts it: the
    top's centre scaled toward the principal point by the radius ratio."""
    s = bottom.radius / top.radius
    px, py = principal
    return float(np.hypot(bottom.cx - (px + s * (top.cx - px)), bottom.cy - (py + s * (top.cy - py))))


def choose_pair(contours: list[Contour], principal: tuple[float, float],
                params: GaugeParams = GaugeParams()) -> tuple[int, int]:
    """The top and bottom among the contours, by the cylinder's geometry.

    Only contours that an edge runs along for at least ``min_support`` of
    their circumference count (:attr:`Contour.support`): a circle fitted
    through a texture's scattered edges (a textured floor or table gives
    hundreds) is bare between them. The top is the outermost contour with a
    partner that fits the model; the bottom is chosen among its partners.
    A partner fits when its radius ratio to the top lies in
    [min_ratio, max_ratio] and its centre within the model tolerance of the
    top's centre scaled toward the principal point by that ratio; a partner
    at most ``rim_max_px`` inside the top is the rim's other edge and does
    not count, and a contour with a larger one at most ``rim_max_px``
    beside it is an edge inside a rim, never the top (the top is the outer
    boundary).

    Of the partners, the best supported are kept (within ``support_tie`` of
    the best): a texture circle that happens to fit the model is supported
    along part of its length only, while the foot's edge runs all round.
    Of those the innermost is the bottom, the foot (the thesis's inner
    contour), and of its near twins (one foot's edge fitted twice) the best
    supported.

    Returns
    -------
    (top index, bottom index) into ``contours``.

    Raises
    ------
    GaugeError
        No pair fits; the message says what was found.
    """
    if len(contours) < 2:
        raise GaugeError(f"found {len(contours)} elliptical contour(s); a top view of a cylinder "
                         "shows two (its rim and its foot)")
    supported = [k for k in range(len(contours)) if contours[k].support >= params.min_support]
    order = sorted(supported, key=lambda k: -contours[k].ellipse.radius)
    rims = []
    inner_edges = 0
    for i in order:
        top = contours[i].ellipse
        # The top is the cylinder's outer boundary: a contour with a larger
        # one beside it (centres and radii within a rim's width; a rim's
        # edges, or a shading edge between them, may be fitted a few px off
        # centre and cross it) is an edge inside the rim, not the top.
        if any(contours[k].ellipse.radius > top.radius and
               contours[k].ellipse.radius - top.radius <= params.rim_max_px and
               np.hypot(contours[k].ellipse.cx - top.cx, contours[k].ellipse.cy - top.cy)
               <= params.rim_max_px for k in order if k != i):
            inner_edges += 1
            continue
        partners = []
        for j in order:
            bottom = contours[j].ellipse
            if j == i or bottom.radius >= top.radius:
                continue
            s = bottom.radius / top.radius
            if not params.min_ratio <= s <= params.max_ratio:
                continue
            # An error dr in the top's radius (a rim beside it moves its edge)
            # moves the predicted centre by about dr |c_top - pp| / r_top.
            lever = np.hypot(top.cx - principal[0], top.cy - principal[1]) / top.radius
            tol = (params.model_tolerance_px + params.model_tolerance_fraction * bottom.radius
                   + params.top_radius_error_px * lever)
            if model_mismatch(top, bottom, principal) > tol:
                continue
            # Within a rim's width in radius only its displacement toward the
            # principal point tells a foot from the rim's other edge (or a
            # shading edge in the rim, fitted a few px off centre): the
            # displacement the model predicts must be resolved, at least a
            # rim's width, and the contour must follow it within half of it.
            shift = (1.0 - s) * np.hypot(top.cx - principal[0], top.cy - principal[1])
            resolved = (shift >= params.rim_max_px and
                        model_mismatch(top, bottom, principal) <= 0.5 * shift)
            if top.radius - bottom.radius <= params.rim_max_px and not resolved:
                rims.append((i, j))
                continue
            partners.append(j)
        if partners:
            best = max(contours[k].support for k in partners)
            partners = [k for k in partners if contours[k].support >= best - params.support_tie]
            # The innermost partner's group: partners within a rim's width of
            # it (radius and centre) are one foot's edge fitted twice (a
            # shading edge beside it, fitted a few px off over part of the
            # angle); the best-supported of them is the foot.
            inner = min(partners, key=lambda k: contours[k].ellipse.radius)
            e = contours[inner].ellipse
            group = [k for k in partners
                     if contours[k].ellipse.radius - e.radius <= params.rim_max_px and
                     np.hypot(contours[k].ellipse.cx - e.cx, contours[k].ellipse.cy - e.cy)
                     <= params.rim_max_px]
            return i, max(group, key=lambda k: (contours[k].support, contours[k].points,
                                                -contours[k].ellipse.radius))
    shown = [contours[k] for k in order] or list(contours)
    radii = ", ".join(f"{c.ellipse.radius:.1f}" for c in shown[:8])
    why = ""
    if len(order) < len(contours):
        why += (f"; {len(contours) - len(order)} contour(s) with an edge along less than "
                f"{params.min_support:.0%} of their length (circles through a texture's "
                "edges) were left out")
    if rims:
        why += (f"; {len(rims)} pair(s) at most {params.rim_max_px:g} px apart in radius, the two "
                "edges of a rim, were left out")
    if inner_edges:
        why += (f"; {inner_edges} contour(s) within {params.rim_max_px:g} px inside a larger one "
                "(edges inside a rim) were not taken as the top")
    raise GaugeError(f"found {len(contours)} elliptical contours ({len(order)} supported, radii "
                     f"{radii} px) but no pair that fits a cylinder's top and bottom (the bottom "
                     f"the top scaled toward the principal point){why}")


# -- the top edge beside a rim ---------------------------------------------------------------

def _erf(x: np.ndarray) -> np.ndarray:
    """Abramowitz-Stegun 7.1.26 (|error| < 1.5e-7)."""
    sign = np.sign(x)
    x = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * x)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
                                                                         + t * 1.061405429))))
    return sign * (1.0 - poly * np.exp(-x * x))


#: Bounds of a fitted blur's logarithm (px): a fit that runs beyond them has
#: lost the edge, and its basis would overflow.
_LOG_SIGMA = (np.log(0.05), np.log(50.0))


def _steps_basis(t: np.ndarray, positions: np.ndarray, sigma: float) -> np.ndarray:
    """The linear part of the blurred piecewise-linear profile model.

    A profile that is linear on each side of each step (a constant level
    plus a slope: the walls' shading with depth, a floor's or table's
    gradient), seen through a Gaussian blur of ``sigma``: columns 1, t, and
    per step t_j its jump Phi(u) and its change of slope sigma (u Phi(u) +
    phi(u)) (the blurred ramp that starts at t_j), u = (t - t_j) / sigma.
    """
    cols = [np.ones_like(t), t]
    for p in positions:
        cols += list(_blurred_step((t - p) / sigma, sigma))
    return np.column_stack(cols)


def _blurred_step(u: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A unit step and a unit change of slope at u = 0 (u in blurs of
    ``sigma`` from it), each seen through the blur: Phi(u) and
    sigma (u Phi(u) + phi(u))."""
    cdf = 0.5 * (1 + _erf(u / np.sqrt(2)))
    pdf = np.exp(-0.5 * u * u) / np.sqrt(2 * np.pi)
    return cdf, sigma * (u * cdf + pdf)


def _fitted_residuals(basis: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Residuals (k, n) of profiles ``target`` (k, n) after each is fitted
    by least squares on its own basis (k, n, columns)."""
    bt = np.swapaxes(basis, 1, 2)
    normal = bt @ basis + 1e-9 * np.eye(basis.shape[-1])
    coef = np.linalg.solve(normal, bt @ target[:, :, None])
    return target - (basis @ coef)[:, :, 0]


def _steps_fit(t: np.ndarray, profile: np.ndarray, t0: np.ndarray, sigma0: float,
               iterations: int = 30, fixed_sigma: bool = False
               ) -> tuple[np.ndarray, float, float] | None:
    """Fit the blurred piecewise-linear model (:func:`_steps_basis`) to a
    profile: step positions t_j and blur sigma by Levenberg-Marquardt, the
    levels and slopes by linear least squares at each step (variable
    projection). Returns (t_j, sigma, rms, standard errors of t_j).

    The slopes are what makes the positions unbiased: a blurred step of
    height A beside a slope s on one side has its gradient maximum (and a
    flat-sided step model's best fit) displaced by about s sigma^2 / A, a
    tenth of a px for a wall shaded by 2 grey levels per px against a step
    of 50 at a blur of 1.5 px."""
    def solve(x):
        sig = sigma0 if fixed_sigma else np.exp(np.clip(x[-1], *_LOG_SIGMA))
        basis = _steps_basis(t, x[:-1], sig)
        coef = np.linalg.lstsq(basis, profile, rcond=None)[0]
        return profile - basis @ coef

    def normal_equations(x, r):
        # Dense forward differences; a held blur's column stays zero.
        J = np.zeros((len(t), len(x)))
        for k in range(len(x) - int(fixed_sigma)):
            dx = np.zeros_like(x)
            dx[k] = 1e-5
            J[:, k] = (solve(x + dx) - r) / 1e-5
        return J.T @ J, J.T @ r

    x = np.concatenate([np.asarray(t0, np.float64), [np.log(sigma0)]])
    x, r = _levenberg_marquardt(solve, normal_equations, x, iterations)
    if not np.all(np.isfinite(x)):
        return None
    sigma = sigma0 if fixed_sigma else float(np.exp(np.clip(x[-1], *_LOG_SIGMA)))
    # The positions' standard errors from the curvature at the solution.
    free = len(x) - int(fixed_sigma)
    J = np.zeros((len(t), free))
    for k in range(free):
        dx = np.zeros_like(x)
        dx[k] = 1e-5
        J[:, k] = (solve(x + dx) - r) / 1e-5
    dof = max(len(t) - free - 2 - 2 * len(t0), 1)
    try:
        cov = np.linalg.inv(J.T @ J) * float(r @ r) / dof
        se = np.sqrt(np.maximum(np.diag(cov)[:len(t0)], 0.0))
    except np.linalg.LinAlgError:
        se = np.full(len(t0), np.inf)
    return x[:-1], sigma, float(np.sqrt(np.mean(r ** 2))), se


def _joint_basis(t: np.ndarray, positions: np.ndarray, sigma: float) -> np.ndarray:
    """:func:`_steps_basis` for many profiles at once, each with its own
    step positions: positions (k, j) -> basis (k, len(t), columns).

    One step: levels 1, t, its jump Phi and its change of slope (the blurred
    ramp). Two steps (a rim's edges): the slope changes half at each, so the
    rim between them takes the mean of its sides' slopes; a rim a few px
    wide has no slope of its own that its edges' positions would not trade
    against."""
    cdf, ramp = _blurred_step((t[None, None, :] - positions[:, :, None]) / sigma, sigma)
    k = positions.shape[0]
    cols = [np.ones((k, len(t))), np.broadcast_to(t, (k, len(t)))]
    cols += [cdf[:, j] for j in range(positions.shape[1])]
    cols.append(ramp.mean(axis=1))
    return np.stack(cols, axis=-1)


def _joint_residuals(t: np.ndarray, profiles: np.ndarray, positions: np.ndarray,
                     sigma: float) -> np.ndarray:
    """Residuals (k, len(t)) of the profiles after their levels and slopes
    are fitted by least squares beside the given steps."""
    return _fitted_residuals(_joint_basis(t, positions, sigma), profiles)


def joint_steps_fit(t: np.ndarray, profiles: np.ndarray, offset0: float | None,
                    sigma0: float, fit_sigma: bool = True, iterations: int = 40
                    ) -> tuple[np.ndarray, float | None, float, np.ndarray] | None:
    """One edge in every sector's profile, fitted jointly.

    Each profile (k, len(t)) has a blurred step at its own position p_k; with
    ``offset0`` given, a second one (a rim's other edge) at p_k + w, the
    offset w shared by all sectors: a rim's two edges are concentric circles
    in the top view (both lie in the top plane), so its width is one
    number, and a narrow rim's, which a single profile cannot tell from its
    edges' blur and contrast, is fitted on all of them together. The blur
    is shared too (fitted, or held at ``sigma0``). Levels and slopes either
    side (:func:`_joint_basis`) are solved per sector by linear least squares
    at each step (variable projection); positions, offset and blur by
    Levenberg-Marquardt.

    Returns
    -------
    (p (k,), w or None, sigma, rms (k,), standard error of p (k,)) or None
    where the fit diverged.
    """
    k = profiles.shape[0]
    two = offset0 is not None
    x = np.concatenate([np.zeros(k), [offset0] if two else [], [np.log(sigma0)]])

    def unpack(x):
        p = x[:k]
        pos = np.column_stack([p, p + x[k]]) if two else p[:, None]
        return pos, (np.exp(np.clip(x[-1], *_LOG_SIGMA)) if fit_sigma else sigma0)

    def res(x):
        return _joint_residuals(t, profiles, *unpack(x))

    n_glob = int(two) + int(fit_sigma)
    h = 1e-5
    x, r = _sectors_lm(res, x, k, n_glob, iterations, h)
    if not np.all(np.isfinite(x)):
        return None
    sigma = float(np.exp(np.clip(x[-1], *_LOG_SIGMA))) if fit_sigma else sigma0
    # Each position's standard error, from its own curvature.
    jp = (res(np.concatenate([x[:k] + h, x[k:]])) - r) / h
    dof = max(profiles.shape[1] - 2 - 3 * (1 + int(two)), 1)
    se = np.sqrt((r ** 2).sum(axis=1) / dof / np.maximum((jp ** 2).sum(axis=1), 1e-12))
    return x[:k], (float(x[k]) if two else None), sigma, np.sqrt((r ** 2).mean(axis=1)), se


def _levenberg_marquardt(res, normal_equations, x: np.ndarray, iterations: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt: ``normal_equations(x, r)`` gives J^T J and
    J^T r for the first len(J^T r) parameters (any after them are held);
    a step that lowers the squared residual is taken and the damping
    lowered, else the damping raised, until a step below 1e-5 is taken or
    the damping passes 1e6. Returns (x, residuals at x)."""
    r = res(x)
    lam = 1e-3
    for _ in range(iterations):
        H, g = normal_equations(x, r)
        step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
        full = np.zeros_like(x)
        full[:len(step)] = step
        r_new = res(x + full)
        if (r_new ** 2).sum() < (r ** 2).sum():
            x, r, lam = x + full, r_new, lam * 0.3
            if np.abs(full).max() < 1e-5:
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    return x, r


def _sectors_lm(res, x: np.ndarray, k: int, n_glob: int, iterations: int,
                h: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_levenberg_marquardt` on residuals (k, n) whose first k
    parameters are one per sector (parameter j moves only row j's
    residuals) and the next ``n_glob`` are shared by all sectors; any after
    them are held. The Jacobian is taken by forward differences of step
    ``h``, the sectors' columns all at once (the normal equations are
    sparse: each sector's own parameter meets only the shared ones)."""
    def normal_equations(x, r):
        jp = (res(np.concatenate([x[:k] + h, x[k:]])) - r) / h          # (k, n)
        jg = []
        for g in range(n_glob):
            dx = np.zeros_like(x)
            dx[k + g] = h
            jg.append((res(x + dx) - r) / h)
        jg = np.stack(jg, axis=-1) if jg else np.zeros(r.shape + (0,))   # (k, n, g)
        H = np.zeros((k + n_glob, k + n_glob))
        H[np.arange(k), np.arange(k)] = (jp * jp).sum(axis=1)
        cross = np.einsum("kn,kng->kg", jp, jg)
        H[:k, k:] = cross
        H[k:, :k] = cross.T
        H[k:, k:] = np.einsum("kng,knh->gh", jg, jg)
        return H, np.concatenate([(jp * r).sum(axis=1), np.einsum("kng,kn->g", jg, r)])

    return _levenberg_marquardt(res, normal_equations, x, iterations)


def _box_residuals(t: np.ndarray, profiles: np.ndarray, outer: np.ndarray, width: float,
                   level: float, sigma: float) -> np.ndarray:
    """Residuals (k, len(t)) of the profiles after the rim-box model's levels
    and slopes are fitted by least squares (:func:`rim_box_fit`).

    Per sector: a level and a slope inside, the rim from outer - width to
    outer at the grey level ``level`` (shared), a level outside and the
    change of slope (half at each edge, as in :func:`_joint_basis`), all
    blurred by ``sigma``. The rim's level is where the inside's line, jumped
    at the rim's inner edge, stands at the rim's middle: with c0 + c1 t + c2
    Phi_in + c3 Phi_out + c4 ramp the model, c2 = level - c0 - c1 m
    (m = outer - width / 2), so that the inside's columns become 1 - Phi_in
    and t - m Phi_in and level Phi_in is known."""
    inner = outer - width
    cdf_in, ramp_in = _blurred_step((t[None, :] - inner[:, None]) / sigma, sigma)
    cdf_out, ramp_out = _blurred_step((t[None, :] - outer[:, None]) / sigma, sigma)
    ramp = 0.5 * (ramp_in + ramp_out)
    mid = (outer - 0.5 * width)[:, None]
    basis = np.stack([1 - cdf_in, t[None, :] - mid * cdf_in, cdf_out, ramp], axis=-1)
    return _fitted_residuals(basis, profiles - level * cdf_in)


def rim_box_fit(t: np.ndarray, profiles: np.ndarray, sigma0: float, fit_sigma: bool,
                widths: tuple[float, ...], contrasts: tuple[float, ...], shifts: np.ndarray,
                max_width: float, starts: int = 3, iterations: int = 40
                ) -> tuple[np.ndarray, float, float, float, np.ndarray, np.ndarray] | None:
    """A rim of any width, down to far below the blur, at the outer edge of a
    step, fitted on all sectors' profiles (k, len(t)) at once.

    The top's edge is the rim's outer edge; the rim is a ring of one finish
    in the top plane, so its width and its grey level are each one number
    all round (and the blur, fitted or held at ``sigma0``). Only the outer
    edge's position is the sector's own, with the levels and slopes inside
    and outside it (:func:`_box_residuals`). A rim narrower than the blur
    moves a profile much as a move of the step would (a line's blurred
    image is the step's derivative), so one sector cannot tell where its
    outer edge lies; the width and the level shared by every sector,
    whose insides and outsides differ (inner wall or floor inside, table or
    outer wall outside), can.

    For the same reason the fit has far-apart minima (a dark rim at the
    edge against a bright one a little inside, a line of no width): it is
    started where a search finds the profiles best fitted, over the
    ``widths`` (px), levels ``contrasts`` below the darkest and above the
    brightest grey level of the profiles' ends, and each sector's outer
    edge at ``shifts`` (px; given a width and a level the sectors are
    independent). The best ``starts`` of the search are refined by
    Levenberg-Marquardt (the outer edges, the width, the level and, if
    ``fit_sigma``, the blur).

    Returns
    -------
    (outer (k,), width, level, sigma, rms (k,), standard error of outer (k,))
    of the best fit, or None where every start diverged or the best left the
    width outside 0..``max_width``.
    """
    k, n_s = profiles.shape[0], len(shifts)
    ends = np.concatenate([profiles[:, :4], profiles[:, -4:]], axis=1)
    dark, bright = float(ends.min()), float(ends.max())
    levels = [dark - c for c in contrasts] + [bright + c for c in contrasts]
    # The search: every sector at every shift at once, for each width and level.
    rep = np.repeat(profiles, n_s, axis=0)
    pos = np.tile(np.asarray(shifts, np.float64), k)
    found = []
    for w in widths:
        for level in levels:
            sse = (_box_residuals(t, rep, pos, w, level, sigma0) ** 2).sum(axis=1).reshape(k, n_s)
            found.append((float(sse.min(axis=1).sum()), w, level,
                          np.asarray(shifts, np.float64)[sse.argmin(axis=1)]))
    found.sort(key=lambda f: f[0])
    n_glob = 2 + int(fit_sigma)

    def unpack(x):
        sig = np.exp(np.clip(x[k + 2], *_LOG_SIGMA))
        return x[:k], float(np.exp(np.clip(x[k], -8.0, 3.0))), float(x[k + 1]), sig

    def res(x):
        return _box_residuals(t, profiles, *unpack(x))

    best = None
    for _, w0, level0, p0 in found[:starts]:
        x0 = np.concatenate([p0, [np.log(w0), level0, np.log(sigma0)]])
        x, r = _sectors_lm(res, x0, k, n_glob, iterations)
        if not np.all(np.isfinite(x)):
            continue
        sse = float((r ** 2).sum())
        if best is None or sse < best[0]:
            best = (sse, x, r)
    if best is None:
        return None
    _, x, r = best
    outer, width, level, sigma = unpack(x)
    if not width <= max_width:
        return None
    h = 1e-5
    jp = (_box_residuals(t, profiles, outer + h, width, level, sigma) - r) / h
    dof = max(profiles.shape[1] - 1 - 4, 1)
    se = np.sqrt((r ** 2).sum(axis=1) / dof / np.maximum((jp ** 2).sum(axis=1), 1e-12))
    return outer, width, level, float(sigma), np.sqrt((r ** 2).mean(axis=1)), se


def silhouette_lines(top: Ellipse, bottom: Ellipse) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The wall's silhouette in the top view: the two circles' outer common
    tangents, each as the segment between its points of contact (px).

    A cylinder seen from above is outlined by its top circle, its foot
    circle and the two generators of the wall that join them; near where a
    generator leaves a circle it runs within a px or two of it, over some
    tens of degrees of the circle, a second edge beside the circle's own
    (the outer wall against the table). None where one circle holds the
    other (no wall seen from outside)."""
    c1, c2 = np.array([top.cx, top.cy]), np.array([bottom.cx, bottom.cy])
    r1, r2 = top.radius, bottom.radius
    d = float(np.hypot(*(c2 - c1)))
    if d <= abs(r1 - r2) + 1e-9:
        return ()
    u = (c2 - c1) / d
    cos_a = (r1 - r2) / d
    sin_a = np.sqrt(max(1.0 - cos_a * cos_a, 0.0))
    out = []
    for sign in (1.0, -1.0):
        n = np.array([u[0] * cos_a - sign * u[1] * sin_a, sign * u[0] * sin_a + u[1] * cos_a])
        out.append((c1 + r1 * n, c2 + r2 * n))
    return tuple(out)


def _segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    f = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.hypot(*(points - a - f[:, None] * ab).T)


def _profiles(image: np.ndarray, camera: PlaneCamera, contour: Ellipse, t: np.ndarray,
              avoid: Ellipse, params: GaugeParams, segments=()):
    """Image profiles across a top-view contour: points (720, 2), outward
    normals, profiles (720, len(t)) and which angles are usable (those whose
    profile keeps ``crossing_exclusion_px`` from ``avoid`` and from the
    ``segments``, (a, b) pairs: the wall's silhouette)."""
    img = np.asarray(image, np.float32)
    if image.dtype == np.uint16:
        img = img / 256.0
    phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    c, s = np.cos(contour.angle), np.sin(contour.angle)
    x, y = contour.a * np.cos(phi), contour.b * np.sin(phi)
    q = np.column_stack([contour.cx + x * c - y * s, contour.cy + x * s + y * c])
    normal = q - np.array([contour.cx, contour.cy])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    samples = q[:, None, :] + t[None, :, None] * normal[:, None, :]
    keep = avoid.distances(samples.reshape(-1, 2)).reshape(len(q), len(t)).min(axis=1) > \
        params.crossing_exclusion_px
    for a, b in segments:
        keep &= _segment_distances(samples.reshape(-1, 2), a, b).reshape(len(q), len(t)).min(
            axis=1) > params.crossing_exclusion_px
    uv = from_top_view(samples.reshape(-1, 2), camera)
    ok = np.isfinite(uv).all(axis=1)
    uv = np.where(ok[:, None], uv, 0.0)
    prof = _bilinear(img, uv[:, 0], uv[:, 1]).reshape(len(q), len(t)).astype(np.float64)
    keep &= ok.reshape(len(q), len(t)).all(axis=1)
    return q, normal, prof, keep


@dataclass(frozen=True)
class RefinedEdge:
    """A contour located on the image's grey levels (:func:`refine_edge`).

    Attributes
    ----------
    ellipse:
        The contour fitted to the located edge points (px, top view).
    points:
        (n, 2) located edge points (px, top view), one per profile angle
        kept.
    sigma_px:
        The edge's blur (1 sigma, px): the median of the sectors' fits.
    sectors:
        Sectors whose fits were kept.
    """

    ellipse: Ellipse
    points: np.ndarray
    sigma_px: float
    sectors: int


def _sector_outliers(points: np.ndarray, sector: np.ndarray, ellipse: Ellipse,
                     params: GaugeParams) -> np.ndarray:
    """Which points' sectors lie off the ellipse fitted through all of them
    (a specular spot or a texture across the edge moves a sector's step):
    the sector's mean signed distance beyond ``edge_outlier_mads`` robust
    standard deviations (1.4826 MAD) of the sectors'."""
    d = _signed_distances(ellipse, points)
    ids, inv = np.unique(sector, return_inverse=True)
    mean = np.bincount(inv, d) / np.bincount(inv)
    med = float(np.median(mean))
    mad = 1.4826 * float(np.median(np.abs(mean - med)))
    bad = np.abs(mean - med) > params.edge_outlier_mads * max(mad, params.edge_mad_floor_px)
    return bad[inv]


def _signed_distances(ellipse: Ellipse, points: np.ndarray) -> np.ndarray:
    """:meth:`Ellipse.distances` signed, positive outside (px)."""
    c, s = np.cos(ellipse.angle), np.sin(ellipse.angle)
    x = (points[:, 0] - ellipse.cx) * c + (points[:, 1] - ellipse.cy) * s
    y = -(points[:, 0] - ellipse.cx) * s + (points[:, 1] - ellipse.cy) * c
    return np.sign((x / ellipse.a) ** 2 + (y / ellipse.b) ** 2 - 1) * ellipse.distances(points)


def refine_edge(image: np.ndarray, camera: PlaneCamera, contour: Ellipse, avoid: Ellipse,
                params: GaugeParams = GaugeParams(), segments=()) -> RefinedEdge | None:
    """An isolated contour located on the image's grey levels, not on its
    gradient maxima.

    The gradient maximum of a blurred step is displaced by a shading slope
    beside it (about s sigma^2 / A for a slope s on one side of a step A,
    sigma the blur and the edge smoothing together): a tenth of a px on an
    inner wall shaded with depth, which the small cylinder's height feels
    at once. Here the image is sampled across the contour (``rim_margin_px``
    either side, top-view normals mapped into the image), the profiles
    averaged over ``rim_sectors`` sectors (texture averages out along the
    contour, the edge does not), and in each sector one blurred step with a
    level and a slope on either side is fitted (:func:`_steps_fit`): its
    position is the edge's, whatever the shading. Sectors whose fit fails
    (a blur outside ``rim_sigma_range_px``, a move beyond
    ``rim_max_shift_px``) or lies off the others (:func:`_sector_outliers`)
    are left out; the ellipse is refitted to the located points, and the
    profiles taken again around it ``edge_refine_passes`` times.

    Returns
    -------
    RefinedEdge or None
        None where fewer than ``min_coverage`` of the profile angles gave a
        fit to trust.
    """
    t = np.arange(-params.rim_margin_px, params.rim_margin_px + 1e-9, params.rim_step_px)
    n_angles, sectors = 720, params.rim_sectors
    per = n_angles // sectors
    out = None
    for _ in range(params.edge_refine_passes):
        q, normal, prof, keep = _profiles(image, camera, contour, t, avoid, params, segments)
        shift = np.full(n_angles, np.nan)
        weight = np.zeros(n_angles)
        sigmas = []
        for k in range(sectors):
            idx = np.arange(k * per, (k + 1) * per)
            idx = idx[keep[idx]]
            if len(idx) < per // 2:
                continue
            fit = _steps_fit(t, prof[idx].mean(axis=0), np.array([0.0]), params.rim_sigma0_px)
            if fit is None or abs(fit[0][0]) > params.rim_max_shift_px or \
                    not params.rim_sigma_range_px[0] <= fit[1] <= params.rim_sigma_range_px[1]:
                continue
            shift[idx] = fit[0][0]
            weight[idx] = 1.0 / max(float(fit[3][0]), params.edge_se_floor_px) ** 2
            sigmas.append(fit[1])
        good = np.isfinite(shift)
        if good.sum() < params.min_coverage * n_angles:
            return out
        points = q[good] + shift[good, None] * normal[good]
        sector, wts = np.flatnonzero(good) // per, weight[good]
        ellipse = fit_circle_weighted(points, wts)
        bad = _sector_outliers(points, sector, ellipse, params)
        if (~bad).sum() < params.min_coverage * n_angles:
            return out
        if bad.any():
            points, sector, wts = points[~bad], sector[~bad], wts[~bad]
            ellipse = fit_circle_weighted(points, wts)
        out = RefinedEdge(ellipse, points, float(np.median(sigmas)), len(np.unique(sector)))
        contour = ellipse
    return out


def outer_rim_edge(image: np.ndarray, camera: PlaneCamera, contour: Ellipse, avoid: Ellipse,
                   params: GaugeParams = GaugeParams(), segments=()
                   ) -> tuple[Ellipse, float] | None:
    """The rim's outer edge outside a top contour that is the rim's inner one.

    A rim (bright or dark) is brighter or darker than everything around it,
    so its two edges step in opposite directions. Where the outer one is too
    weak for the global edge threshold (a dark rim against a dark textured
    table) the contour found is the inner one, and the height reads low by
    the rim's width. Here the image is sampled across the contour out to
    ``rim_max_px`` beyond it, profiles averaged over sectors (a texture
    averages out along the circle, a rim's edge does not), and in each
    sector the strongest step of the opposite direction outside the contour
    is taken where it stands ``rim_outer_snr`` standard errors (over the
    sector's profiles) above nothing. The top is the outer boundary, so
    where most sectors agree on such a step, within ``rim_outer_agree_px``
    of their median, that is the top.

    Returns
    -------
    (Ellipse, float) or None
        The outer edge's contour and its offset from ``contour`` (px,
        outward); None where no consistent step lies outside.
    """
    t = np.arange(-params.rim_margin_px, params.rim_max_px + params.rim_margin_px + 1e-9,
                  params.rim_step_px)
    q, normal, prof, keep = _profiles(image, camera, contour, t, avoid, params, segments)
    smooth = cv2.GaussianBlur(prof.astype(np.float32), (0, 0), sigmaX=params.rim_outer_sigma_px
                              / params.rim_step_px, sigmaY=1e-6).astype(np.float64)
    deriv = np.gradient(smooth, params.rim_step_px, axis=1)
    at_edge = np.abs(t) <= 1.0
    outside = (t >= params.rim_outer_min_px) & (t <= params.rim_max_px)
    n_angles, sectors = len(q), params.rim_sectors
    per = n_angles // sectors
    offset = np.full(n_angles, np.nan)
    usable = 0
    for k in range(sectors):
        idx = np.arange(k * per, (k + 1) * per)
        idx = idx[keep[idx]]
        if len(idx) < per // 2:
            continue
        usable += 1
        mean = deriv[idx].mean(axis=0)
        err = deriv[idx].std(axis=0) / np.sqrt(len(idx)) + 1e-9
        sign = np.sign(mean[at_edge][np.argmax(np.abs(mean[at_edge]))])
        against = np.where(outside, -sign * mean, -np.inf)
        j = int(np.argmax(against))
        if not against[j] >= params.rim_outer_snr * err[j] or j in (0, len(t) - 1):
            continue
        # The extremum to a fraction of a sample (a parabola through three).
        y0, y1, y2 = against[j - 1], against[j], against[j + 1]
        curv = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / curv if np.isfinite(curv) and curv < 0 else 0.0
        offset[idx] = t[j] + np.clip(frac, -0.5, 0.5) * params.rim_step_px
    good = np.isfinite(offset)
    if usable == 0 or good.sum() < params.min_coverage * usable * per:
        return None
    med = float(np.median(offset[good]))
    good &= np.abs(np.nan_to_num(offset, nan=1e9) - med) <= params.rim_outer_agree_px
    if good.sum() < params.min_coverage * usable * per:
        return None
    ellipse = fit_ellipse(q[good] + offset[good, None] * normal[good])
    return ellipse, float(np.median(offset[good]))


def refine_beside_rim(image: np.ndarray, camera: PlaneCamera, contour: Ellipse,
                      sibling_offset_px: float | None, avoid: Ellipse,
                      params: GaugeParams = GaugeParams(),
                      sigma_px: float | None = None, segments=()) -> Ellipse | None:
    """The top contour located on the image's grey levels, a rim's other
    edge beside it or not.

    Two blurred edges a few px apart push each other's gradient maxima apart
    (or pull them together), and a shading slope beside an edge moves its
    maximum too, so the edge points of the top lie off the true outline by
    up to a px, which the height feels at once. Here the image is sampled
    across the contour, profiles averaged over sectors, and the steps fitted
    to all sectors together (:func:`joint_steps_fit`: a position per sector,
    the rim's width and the blur shared, levels and slopes per sector); the
    outer step's position moves the contour.

    Parameters
    ----------
    sibling_offset_px:
        Where the rim's other edge lies, radially from ``contour`` (px, top
        view; negative inside); None where no other edge was resolved (a rim
        narrower than the blur, or none): then a rim at most
        ``rim_unresolved_max_px`` wide, of one width and grey level all round
        (:func:`rim_box_fit`), is kept only where it fits clearly better than
        a single step (``rim_two_step_gain`` of its RMS residual in at least
        ``min_coverage`` of the sectors), and the single step is located
        otherwise.
    avoid:
        The other chosen contour: sectors whose profiles would cross it are
        left out.
    sigma_px:
        The blur measured elsewhere (the bottom's edge), where the fit starts.

    Returns
    -------
    Ellipse or None
        None where too few sectors gave a fit to trust: the contour is then
        kept as found.
    """
    resolved = sibling_offset_px is not None
    guess = params.rim_line_guess_px
    reach = abs(sibling_offset_px) if resolved else guess
    lo = (-reach if not resolved or sibling_offset_px < 0 else 0.0) - params.rim_margin_px
    hi = (reach if not resolved or sibling_offset_px > 0 else 0.0) + params.rim_margin_px
    t = np.arange(lo, hi + 1e-9, params.rim_step_px)
    q, normal, prof, keep = _profiles(image, camera, contour, t, avoid, params, segments)
    # The blur where it was measured on the bottom's isolated edge: beside a
    # rim a few px wide, a wider rim and a sharper blur fit the profiles
    # almost as well as the truth (the rim's width and the blur trade
    # against each other), and the top moves by a fraction of a px.
    fit_sigma = sigma_px is None
    sigma0 = params.rim_sigma0_px if fit_sigma else sigma_px
    n_angles, sectors = 720, params.rim_sectors
    per = n_angles // sectors
    idx = [np.arange(k * per, (k + 1) * per) for k in range(sectors)]
    idx = [i[keep[i]] for i in idx]
    used = np.array([len(i) >= per // 2 for i in idx])
    if used.sum() * per < params.min_coverage * n_angles:
        return None
    means = np.stack([prof[i].mean(axis=0) for i, u in zip(idx, used) if u])

    def locate(means):
        if resolved:
            fit = joint_steps_fit(t, means, sibling_offset_px, sigma0, fit_sigma)
            if fit is None or not params.rim_sigma_range_px[0] <= fit[2] <= \
                    params.rim_sigma_range_px[1]:
                return None
            # The top is the outer of the two steps.
            return fit[0] + max(fit[1], 0.0), fit[4]
        one = joint_steps_fit(t, means, None, sigma0, fit_sigma)
        # A rim narrower than the blur, bright or dark, anywhere in the
        # merged edge: a box of one width and one grey level all round at
        # the outer edge of a step. It replaces the single step where it
        # fits clearly better in most sectors: a rim runs all round, while
        # a few sectors' second step (the wall's silhouette just outside
        # the top where it leaves the top circle, a texture) is no rim;
        # and without a rim the box has nothing to hold its width or level
        # (a box at the outside's level slides the outer edge outward),
        # so it must earn its place.
        shifts = np.arange(-params.rim_max_shift_px, params.rim_max_shift_px + 1e-9,
                           params.rim_step_px)
        box = rim_box_fit(t, means, sigma0, fit_sigma, params.rim_width_starts_px,
                          params.rim_level_start_contrasts, shifts, params.rim_unresolved_max_px)
        if box is not None and (one is None or np.mean(box[4] < params.rim_two_step_gain * one[3])
                                >= params.min_coverage):
            outer, sigma, se = box[0], box[3], box[5]
        elif one is not None:
            outer, sigma, se = one[0], one[2], one[4]
        else:
            return None
        if not params.rim_sigma_range_px[0] <= sigma <= params.rim_sigma_range_px[1]:
            return None
        return outer, se

    sector_of = np.flatnonzero(used)
    located = locate(means)
    for _ in range(3):
        if located is None:
            return None
        outer, se = located
        ok = np.abs(outer) <= params.rim_max_shift_px
        if ok.sum() * per < params.min_coverage * n_angles:
            return None
        points = np.concatenate([q[idx[s]] + outer[j] * normal[idx[s]]
                                 for j, s in enumerate(sector_of) if ok[j]])
        which = np.concatenate([np.full(len(idx[s]), j) for j, s in enumerate(sector_of) if ok[j]])
        ellipse = fit_circle_weighted(points, 1.0 / np.maximum(se[which],
                                                                params.edge_se_floor_px) ** 2)
        # Sectors that disagree with the rest (a texture, a spot across the
        # edge) are left out, and the shared width fitted again without them.
        drop = ~ok
        drop[np.unique(which[_sector_outliers(points, which, ellipse, params)])] = True
        if not drop.any() or (~drop).sum() * per < params.min_coverage * n_angles:
            break
        means, sector_of = means[~drop], sector_of[~drop]
        located = locate(means)
    return ellipse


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


def check_plausible(m: dict) -> None:
    """Raise GaugeError where the measured figures are no cylinder's on the
    plane: a height outside (0, Z) by the a:b:c:d sum or by either side's
    own estimate (a side with A or D of the wrong sign puts the top inside
    the bottom), or a non-positive diameter."""
    z = m["distance_mm"]
    figures = {"height": m["height_mm"], "first-side height": m["height_first_mm"],
               "second-side height": m["height_second_mm"]}
    if not (np.isfinite(m["diameter_mm"]) and m["diameter_mm"] > 0):
        raise GaugeError(f"the contours give a diameter of {m['diameter_mm']:.3f} mm; no cylinder")
    for what, value in figures.items():
        if not (np.isfinite(value) and 0 < value < z):
            raise GaugeError(f"the chosen contours give a {what} of {value:.3f} mm, outside "
                             f"0..{z:.1f} mm (the camera's distance to the plane); no cylinder "
                             f"stands there (a:b:c:d = "
                             f"{', '.join(f'{v:.2f}' for v in m['abcd_px'])} px)")


def gauge(image: np.ndarray, camera: PlaneCamera, params: GaugeParams = GaugeParams()) -> GaugeResult:
    """Measure an open cylinder standing on the calibrated plane in one top view.

    Parameters
    ----------
    image:
        2D uint8 or uint16 array (rows, cols), the full sensor.
    camera:
        The camera and the measurement plane's pose (``stereolaser.camera/1``).
    params:
        Edge, contour, model and case parameters.

    Raises
    ------
    GaugeError
        No pair of contours fits a cylinder's top and bottom.
    """
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"expected a single-channel image, got shape {image.shape}")
    w, h = camera.image_size
    if image.shape != (h, w):
        raise ValueError(f"image is {image.shape[1]}x{image.shape[0]} px, the calibration's "
                         f"sensor {w}x{h} px")
    raw, raw_normals = edge_points_and_normals(image, params)
    if len(raw) < 2 * params.min_points:
        raise GaugeError(f"only {len(raw)} edge points; no cylinder contours in the image")
    pts = to_top_view(raw, camera, params)
    normals = normals_to_top_view(raw, raw_normals, pts, camera, params)
    principal = (float(camera.K[0, 2]), float(camera.K[1, 2]))
    found = find_contours(pts, normals, params)
    contours = [c for c, _ in found]
    try:
        i_top, i_bottom = choose_pair(contours, principal, params)
    except GaugeError:
        # A foot's centre vote can drown beside the top's (the rim's normal
        # lines pass near it): search the model's family of bottoms for
        # each top candidate, then choose again. Only then, since edges
        # inside the foot that happen to fit the family would otherwise
        # compete with a foot the vote found.
        found = find_contours(pts, normals, params, principal)
        contours = [c for c, _ in found]
        try:
            i_top, i_bottom = choose_pair(contours, principal, params)
        except GaugeError:
            # A texture raises the global edge threshold above a contour's
            # edge: the edges again at the weaker threshold, the search
            # again. Only then, since the texture's own edges come with it.
            weak = replace(params, edge_fraction=params.weak_edge_fraction,
                           edge_noise_factor=params.weak_edge_noise_factor)
            raw, raw_normals = edge_points_and_normals(image, weak)
            pts = to_top_view(raw, camera, params)
            normals = normals_to_top_view(raw, raw_normals, pts, camera, params)
            found = find_contours(pts, normals, params, principal)
            contours = [c for c, _ in found]
            i_top, i_bottom = choose_pair(contours, principal, params)
    top, mt = found[i_top][0].ellipse, found[i_top][1]
    bottom, mb = found[i_bottom][0].ellipse, found[i_bottom][1]
    # Where the two contours cross or touch their edges mix: fit each without
    # the points near the other.
    refits = []
    for ellipse, mask, other in ((bottom, mb, top), (top, mt, bottom)):
        keep = mask & (other.distances(pts) >= params.crossing_exclusion_px)
        if keep.sum() >= params.min_points and keep.sum() < mask.sum():
            ellipse, keep = _refine(pts, keep, params)
            keep &= other.distances(pts) >= params.crossing_exclusion_px
            ellipse = fit_ellipse(pts[keep])
        else:
            keep = mask
        refits.append((ellipse, keep))
    (bottom, mb), (top, mt) = refits
    # A rim's other edge beside the top displaces the top's edge points; a
    # rim narrower than the blur does too, unresolved.
    beside = [c.ellipse for c in contours if c.index not in (i_top, i_bottom)
              and np.hypot(c.ellipse.cx - top.cx, c.ellipse.cy - top.cy) <= params.concentric_px
              and 0 < abs(c.ellipse.radius - top.radius) <= params.rim_max_px]
    offset = None
    if beside:
        offset = min((e.radius - top.radius for e in beside), key=abs)
    # The top is the outer boundary: a rim's outer edge too weak to be found
    # as a contour may still lie outside the one taken as the top.
    # Profiles across either contour keep off the wall's silhouette (a
    # second edge beside each circle where a generator leaves it).
    segments = silhouette_lines(top, bottom)
    outer = outer_rim_edge(image, camera, top, bottom, params, segments)
    rim_outer = 0.0
    if outer is not None:
        top, offset, rim_outer = outer[0], -outer[1], outer[1]
        mt = top.distances(pts) < params.refine_inlier_px
    # The bottom on the grey levels across it (its gradient maxima lie off
    # the edge beside a shaded wall), and the blur with it: beside a rim
    # narrower than the blur the two steps cannot be told from a wider blur
    # otherwise.
    located = refine_edge(image, camera, bottom, top, params, segments)
    sigma = None
    bottom_pts = pts[mb]
    if located is not None:
        bottom, bottom_pts, sigma = located.ellipse, located.points, located.sigma_px
    moved = refine_beside_rim(image, camera, top, offset, bottom, params, sigma, segments)
    if moved is not None:
        top = moved
    m = measure_cylinder(bottom, top, bottom_pts, camera, params)
    check_plausible(m)
    rms = tuple(float(np.sqrt(np.mean(e.distances(p) ** 2))) if len(p) else float("nan")
                for e, p in ((bottom, bottom_pts), (top, pts[mt])))
    return GaugeResult(m["diameter_mm"], m["height_mm"], m["height_first_mm"],
                       m["height_second_mm"], m["case"], m["abcd_px"], m["scale_mm_per_px"],
                       m["distance_mm"], bottom, top, (len(bottom_pts), int(mt.sum())), rms,
                       m["circle_rms_mm"], tuple(contours), i_top, i_bottom, rim_outer)


# -- overlay ----------------------------------------------------------------------------------

#: Overlay colours (BGR): the top, the bottom, contours found but not used.
TOP_BGR, BOTTOM_BGR, UNUSED_BGR = (0, 0, 255), (0, 200, 0), (255, 160, 0)


def ellipse_in_image(ellipse: Ellipse, camera: PlaneCamera, samples: int = 720) -> np.ndarray:
    """A top-view ellipse drawn back into the camera's (distorted) image, (samples, 2) px."""
    t = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    c, s = np.cos(ellipse.angle), np.sin(ellipse.angle)
    x, y = ellipse.a * np.cos(t), ellipse.b * np.sin(t)
    pts = np.column_stack([ellipse.cx + x * c - y * s, ellipse.cy + x * s + y * c])
    return from_top_view(pts, camera)


def overlay(image: np.ndarray, camera: PlaneCamera, result: GaugeResult) -> np.ndarray:
    """The image in colour with the contours and the measured figures drawn on
    it: the top red, the bottom green, contours found but not used thin
    orange, the principal point a cross.

    Returns
    -------
    numpy.ndarray
        (rows, cols, 3) uint8, BGR.
    """
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    out = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    scale = max(1, int(round(max(out.shape[:2]) / 1000)))
    shift = 4                                  # cv2 draws with 1/16 px precision

    def draw(ellipse: Ellipse, colour, thick):
        pts = ellipse_in_image(ellipse, camera)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            cv2.polylines(out, [np.rint(pts * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)],
                          True, colour, thick, cv2.LINE_AA, shift)

    for c in result.contours:
        if c.index not in (result.top_index, result.bottom_index):
            draw(c.ellipse, UNUSED_BGR, 1)
    draw(result.top, TOP_BGR, scale)
    draw(result.bottom, BOTTOM_BGR, scale)
    px, py = (int(round(v)) for v in (camera.K[0, 2], camera.K[1, 2]))
    arm = 10 * scale
    cv2.line(out, (px - arm, py), (px + arm, py), (0, 255, 255), scale)
    cv2.line(out, (px, py - arm), (px, py + arm), (0, 255, 255), scale)
    a, b, c_, d = result.abcd_px
    lines = [(f"diameter {result.diameter_mm:.3f} mm (bottom, green)", BOTTOM_BGR),
             (f"height {result.height_mm:.3f} mm (top, red)", TOP_BGR),
             (f"case {result.case}  a:b:c:d {a:.1f}:{b:.1f}:{c_:.1f}:{d:.1f} px", (255, 255, 255))]
    for k, (text, colour) in enumerate(lines):
        org = (10 * scale, (30 + 30 * k) * scale)
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.8 * scale, (0, 0, 0), 4 * scale,
                    cv2.LINE_AA)
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.8 * scale, colour, scale,
                    cv2.LINE_AA)
    return out
