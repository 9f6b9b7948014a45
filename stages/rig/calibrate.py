"""Board calibration of the stereo rig and of its turntable axis.

Pure functions of image arrays and point lists: board specs, corner
detection with subpixel refinement, mono then stereo calibration with
rejection of outlier views, epipolar error, and the fit of the turntable's
rotation axis and table plane from board poses at several encoder angles.

Conventions are OpenCV's (pinhole ``K``, distortion ``k1 k2 p1 p2 [k3 [k4 k5
k6]]``, ``X_right = R @ X_left + T``); lengths in mm, image coordinates in
px with (0, 0) the centre of the top-left pixel, angles in rad.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np

from schemas.calibration import Camera, StereoCalibration, Turntable

BOARD_KINDS = ("chessboard", "circles", "charuco")
#: The thesis's limit on the calibration's reprojection error (L1029), px.
THESIS_MAX_RMS_PX = 0.5
DEFAULT_CHARUCO_DICT = "DICT_5X5_100"


# -- boards -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    Attributes
    ----------
    kind:
        ``"chessboard"``, ``"circles"`` (OpenCV's asymmetric circle grid) or
        ``"charuco"``.
    cols, rows:
        Chessboard: inner corners per row and per column (OpenCV's
        ``patternSize``). Circles: circles per row and number of rows.
        ChArUco: squares per row and per column.
    pitch_mm:
        Chessboard and ChArUco: the side of a square (mm). Circles: the grid
        unit ``s`` (mm): rows are ``s`` apart, circles in a row ``2 s``
        apart, odd rows shifted by ``s`` (OpenCV's ``acircles`` layout).
    marker_mm:
        ChArUco only: the side of an ArUco marker (mm).
    dictionary:
        ChArUco only: the name of an OpenCV predefined dictionary.
    """

    kind: str
    cols: int
    rows: int
    pitch_mm: float
    marker_mm: float | None = None
    dictionary: str = DEFAULT_CHARUCO_DICT

    @property
    def text(self) -> str:
        """The spec as ``parse_board`` reads it (``chessboard:9x6:25``)."""
        base = f"{self.kind}:{self.cols}x{self.rows}:{self.pitch_mm:g}"
        if self.kind == "charuco":
            return f"{base}:{self.marker_mm:g}:{self.dictionary}"
        return base

    @property
    def n_points(self) -> int:
        """Points of a complete view."""
        if self.kind == "charuco":
            return (self.cols - 1) * (self.rows - 1)
        return self.cols * self.rows


_BOARD_RE = re.compile(r"^(?P<kind>[a-z]+):(?P<cols>\d+)x(?P<rows>\d+):(?P<rest>.+)$")


def parse_board(text: str) -> BoardSpec:
    """Parse ``chessboard:COLSxROWS:SQUARE_MM``, ``circles:COLSxROWS:SPACING_MM``
    or ``charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT]``.

    Raises
    ------
    ValueError
        The text does not name a usable board; the message says why.
    """
    m = _BOARD_RE.match(text.strip().lower())
    if not m:
        raise ValueError(f"board {text!r}: expected KIND:COLSxROWS:SIZE_MM, e.g. chessboard:9x6:25")
    kind, cols, rows = m["kind"], int(m["cols"]), int(m["rows"])
    if kind not in BOARD_KINDS:
        raise ValueError(f"board {text!r}: unknown kind {kind!r}; choose one of {', '.join(BOARD_KINDS)}")
    parts = m["rest"].split(":")
    try:
        pitch = float(parts[0])
    except ValueError:
        raise ValueError(f"board {text!r}: size {parts[0]!r} is not a number (mm)") from None
    if not np.isfinite(pitch) or pitch <= 0:
        raise ValueError(f"board {text!r}: size must be a positive number of mm")
    minimum = 3 if kind == "charuco" else 2
    if cols < minimum or rows < minimum:
        raise ValueError(f"board {text!r}: needs at least {minimum}x{minimum}")
    if kind != "charuco":
        if len(parts) != 1:
            raise ValueError(f"board {text!r}: {kind} takes KIND:COLSxROWS:SIZE_MM only")
        return BoardSpec(kind, cols, rows, pitch)
    if len(parts) not in (2, 3):
        raise ValueError(f"board {text!r}: expected charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT]")
    try:
        marker = float(parts[1])
    except ValueError:
        raise ValueError(f"board {text!r}: marker size {parts[1]!r} is not a number (mm)") from None
    if not 0 < marker < pitch:
        raise ValueError(f"board {text!r}: the marker must be smaller than the square")
    dictionary = parts[2].upper() if len(parts) == 3 else DEFAULT_CHARUCO_DICT
    if not dictionary.startswith("DICT_"):
        dictionary = "DICT_" + dictionary
    if not hasattr(cv2, "aruco") or not hasattr(cv2.aruco, dictionary):
        raise ValueError(f"board {text!r}: OpenCV offers no ArUco dictionary {dictionary!r}")
    return BoardSpec(kind, cols, rows, pitch, marker, dictionary)


def board_points(board: BoardSpec) -> np.ndarray:
    """The board's points in its own frame (board plane Z = 0), mm.

    Returns
    -------
    numpy.ndarray
        (n_points, 3) float64, in the order detections report them (their
        ``ids`` index this array). Chessboard: row by row from the first inner
        corner at (0, 0); circles: ``((2 j + i % 2) s, i s)``; ChArUco:
        OpenCV's ``getChessboardCorners`` (the board's outer corner at 0).
    """
    if board.kind == "charuco":
        return np.asarray(charuco_board(board).getChessboardCorners(), np.float64).reshape(-1, 3)
    j, i = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    if board.kind == "chessboard":
        x, y = j * board.pitch_mm, i * board.pitch_mm
    else:
        x, y = (2 * j + i % 2) * board.pitch_mm, i * board.pitch_mm
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1).astype(np.float64)


def board_extent(board: BoardSpec) -> tuple[float, float, float, float]:
    """The printed pattern's rectangle (x0, y0, x1, y1) in the board frame, mm
    (without the white margin around it)."""
    s = board.pitch_mm
    if board.kind == "chessboard":
        return -s, -s, board.cols * s, board.rows * s
    if board.kind == "circles":
        return -s, -s, (2 * board.cols - 1) * s + s, board.rows * s
    return 0.0, 0.0, board.cols * s, board.rows * s


def charuco_board(board: BoardSpec):
    """The OpenCV ``CharucoBoard`` of a ChArUco spec (lengths in mm)."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    return cv2.aruco.CharucoBoard((board.cols, board.rows), float(board.pitch_mm),
                                  float(board.marker_mm), dictionary)


# -- detection --------------------------------------------------------------------------------

@dataclass(frozen=True)
class DetectParams:
    """How boards are found and refined.

    Attributes
    ----------
    max_detect_px:
        Images whose longer side exceeds this (px) are searched at reduced
        size, then refined at full size.
    min_detect_px:
        When the search fails, it is repeated at half the size while the
        longer side stays above this (px).
    subpix_fraction:
        Half-width of the ``cornerSubPix`` window as a fraction of the
        smallest distance between neighbouring corners.
    subpix_max_half_px, subpix_min_half_px:
        Bounds of that half-width (px).
    subpix_iterations, subpix_epsilon_px:
        Stopping rule of the refinement (iterations, px).
    blob_min_area_px:
        Smallest circle (px^2) the circle-grid blob detector accepts.
    blob_max_area_fraction:
        Largest circle as a fraction of the image area.
    circle_refine_iterations:
        Re-centrings of the weighted-centroid refinement of circle centres.
    circle_window_fraction:
        Radius of that centroid's window as a fraction of the distance
        between neighbouring circles.
    circle_level_percentile:
        Percentile of the window's grey levels taken as ink (and 100 minus
        it as paper).
    min_charuco_corners:
        Fewest ChArUco corners a view must show to be used.
    """

    max_detect_px: int = 4200
    min_detect_px: int = 600
    subpix_fraction: float = 0.4
    subpix_max_half_px: int = 11
    subpix_min_half_px: int = 2
    subpix_iterations: int = 50
    subpix_epsilon_px: float = 1e-3
    blob_min_area_px: float = 8.0
    blob_max_area_fraction: float = 0.02
    circle_refine_iterations: int = 2
    circle_window_fraction: float = 0.5
    circle_level_percentile: float = 5.0
    min_charuco_corners: int = 8


@dataclass(frozen=True, eq=False)
class Detection:
    """A board found in one image.

    Attributes
    ----------
    image_points:
        (n, 2) float64, px.
    object_points:
        (n, 3) float64, mm, the same points in the board frame.
    ids:
        (n,) int, indices into ``board_points(board)``.
    """

    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


def _to_uint8(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype == np.uint8:
        return image
    img = image.astype(np.float64)
    lo, hi = float(img.min()), float(img.max())
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    return np.clip((img - lo) * scale, 0, 255).astype(np.uint8)


def _half_window(points: np.ndarray, grid_shape: tuple[int, int] | None,
                 params: DetectParams) -> int:
    if grid_shape is not None:
        g = points.reshape(grid_shape[0], grid_shape[1], 2)
        steps = np.concatenate([np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel(),
                                np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel()])
        spacing = float(steps.min())
    else:
        d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
        d[np.diag_indices_from(d)] = np.inf
        spacing = float(d.min())
    half = int(params.subpix_fraction * spacing)
    return int(np.clip(half, params.subpix_min_half_px, params.subpix_max_half_px))


def _subpix(gray: np.ndarray, points: np.ndarray, half: int, params: DetectParams) -> np.ndarray:
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, params.subpix_iterations,
            params.subpix_epsilon_px)
    pts = points.reshape(-1, 1, 2).astype(np.float32)
    return cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), crit).reshape(-1, 2).astype(np.float64)


def _search_scales(shape: tuple[int, ...], params: DetectParams) -> list[float]:
    """Scales to search at, largest first: OpenCV's chessboard search may
    fail (slowly) at one size and succeed at the next."""
    longest = max(shape)
    scale = min(1.0, params.max_detect_px / longest)
    scales = [scale]
    while longest * scales[-1] / 2 >= params.min_detect_px:
        scales.append(scales[-1] / 2)
    return scales


def _resized(gray: np.ndarray, scale: float) -> np.ndarray:
    if scale >= 1.0:
        return gray
    return cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


#: Where a square's grey level is probed: its centre and 8 points around it
#: (units of the probe radius).
_PROBES = np.array([(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (0.7, 0.7), (-0.7, 0.7),
                    (0.7, -0.7), (-0.7, -0.7)])
#: The probe radius as a fraction of a square's side.
_PROBE_FRACTION = 0.25


def _mean_grey(gray: np.ndarray, centres: np.ndarray, radius: float) -> np.ndarray:
    """Mean grey value (0-255) of small discs around (n, 2) px positions."""
    offs = _PROBES * radius
    pts = (centres[:, None, :] + offs[None]).reshape(-1, 2)
    h, w = gray.shape
    x = np.clip(np.rint(pts[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(pts[:, 1]).astype(int), 0, h - 1)
    return gray[y, x].reshape(len(centres), -1).mean(axis=1)


def _orient_chessboard(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Label corners so that the board frame is right-handed in the image and
    the square outside the first corner is black (``board_points``'s frame).

    A board whose corner squares are all alike (both square counts odd)
    keeps OpenCV's order after the handedness fix.
    """
    g = corners.reshape(rows, cols, 2)
    dx = g[:, -1].mean(axis=0) - g[:, 0].mean(axis=0)
    dy = g[-1].mean(axis=0) - g[0].mean(axis=0)
    if dx[0] * dy[1] - dx[1] * dy[0] < 0:
        g = g[::-1]
    # The two ends tell apart only on boards whose 180-degree turn swaps colours.
    if (cols + rows) % 2 == 1:
        def contrast(corner, along, across):
            # The corner square outside ``corner`` against its neighbour in the row.
            outside = corner - 0.5 * (along + across)
            neighbour = corner + 0.5 * (along - across)
            radius = _PROBE_FRACTION * min(np.linalg.norm(along), np.linalg.norm(across))
            grey = _mean_grey(gray, np.array([outside, neighbour]), radius)
            return grey[0] - grey[1]
        first = contrast(g[0, 0], g[0, 1] - g[0, 0], g[1, 0] - g[0, 0])
        last = contrast(g[-1, -1], g[-1, -2] - g[-1, -1], g[-2, -1] - g[-1, -1])
        if first > last:
            g = g[::-1, ::-1]
    return g.reshape(-1, 2)


def _detect_chessboard(gray: np.ndarray, board: BoardSpec, params: DetectParams):
    size = (board.cols, board.rows)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    scales = _search_scales(gray.shape, params)
    found, corners, scale = False, None, 1.0
    for scale in scales:
        found, corners = cv2.findChessboardCorners(_resized(gray, scale), size, flags)
        if found:
            break
    if not found:
        scale = scales[-1]
        found, corners = cv2.findChessboardCornersSB(_resized(gray, scale), size,
                                                     cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found or corners is None:
        return None
    pts = (corners.reshape(-1, 2).astype(np.float64) + 0.5) / scale - 0.5
    half = _half_window(pts, (board.rows, board.cols), params)
    if scale < 1.0:
        # Bring the search-size estimate within reach of a full-size window first.
        pts = _subpix(gray, pts, max(half, int(np.ceil(2 / scale))), params)
    pts = _subpix(gray, pts, half, params)
    pts = _orient_chessboard(gray, pts, board.cols, board.rows)
    ids = np.arange(board.n_points)
    return pts, ids


def _blob_detector(gray: np.ndarray, params: DetectParams):
    p = cv2.SimpleBlobDetector_Params()
    p.minArea = params.blob_min_area_px
    p.maxArea = params.blob_max_area_fraction * gray.size
    p.filterByConvexity = False
    p.filterByInertia = False
    return cv2.SimpleBlobDetector_create(p)


def _refine_circles(gray: np.ndarray, centres: np.ndarray, params: DetectParams) -> np.ndarray:
    """Darkness-weighted centroids in a disc of ``circle_window_fraction`` of
    the neighbour distance."""
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    radius = params.circle_window_fraction * float(d.min())
    r = int(np.ceil(radius))
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64)
    img = gray.astype(np.float64)
    h, w = gray.shape
    out = centres.copy()
    for _ in range(params.circle_refine_iterations):
        for n, (cx, cy) in enumerate(out):
            x0, y0 = int(round(cx)), int(round(cy))
            if x0 - r < 0 or y0 - r < 0 or x0 + r >= w or y0 + r >= h:
                continue
            patch = img[y0 - r:y0 + r + 1, x0 - r:x0 + r + 1]
            inside = (ox + x0 - cx) ** 2 + (oy + y0 - cy) ** 2 <= radius ** 2
            vals = patch[inside]
            lo, hi = np.percentile(vals, params.circle_level_percentile), \
                np.percentile(vals, 100 - params.circle_level_percentile)
            if hi - lo <= 0:
                continue
            darkness = np.clip((hi - vals) / (hi - lo), 0, 1)
            # Weights rise from a quarter to three quarters of the contrast, so
            # that background noise does not pull the centroid.
            wgt = np.clip(2 * darkness - 0.5, 0, 1)
            if wgt.sum() <= 0:
                continue
            out[n] = (float((wgt * (ox[inside] + x0)).sum() / wgt.sum()),
                      float((wgt * (oy[inside] + y0)).sum() / wgt.sum()))
    return out


def _detect_circles(gray: np.ndarray, board: BoardSpec, params: DetectParams):
    size = (board.cols, board.rows)
    found, centres, scale = False, None, 1.0
    for scale in _search_scales(gray.shape, params):
        small = _resized(gray, scale)
        found, centres = cv2.findCirclesGrid(small, size, flags=cv2.CALIB_CB_ASYMMETRIC_GRID,
                                             blobDetector=_blob_detector(small, params))
        if found:
            break
    if not found or centres is None:
        return None
    pts = (centres.reshape(-1, 2).astype(np.float64) + 0.5) / scale - 0.5
    pts = _refine_circles(gray, pts, params)
    g = pts.reshape(board.rows, board.cols, 2)
    dx = g[:, -1].mean(axis=0) - g[:, 0].mean(axis=0)
    dy = g[-1].mean(axis=0) - g[0].mean(axis=0)
    if dx[0] * dy[1] - dx[1] * dy[0] < 0:
        return None  # a mirrored labelling: OpenCV did not resolve the grid
    return pts, np.arange(board.n_points)


def _detect_charuco(gray: np.ndarray, board: BoardSpec, params: DetectParams):
    detector = cv2.aruco.CharucoDetector(charuco_board(board))
    corners, ids, _, _ = detector.detectBoard(gray)
    if corners is None or ids is None or len(ids) < params.min_charuco_corners:
        return None
    # The detector refines its corners itself; a second cornerSubPix here would
    # reach the markers' corners, which sit close to the chessboard's.
    return corners.reshape(-1, 2).astype(np.float64), ids.ravel().astype(int)


def detect_board(image: np.ndarray, board: BoardSpec,
                 params: DetectParams = DetectParams()) -> Detection | None:
    """Find a board in one image and refine its points to subpixel accuracy.

    Parameters
    ----------
    image:
        2D uint8 or uint16 array (rows, cols), or a BGR colour image.
    board:
        The board to look for.
    params:
        Detection parameters.

    Returns
    -------
    Detection or None
        The points (px) with their board coordinates (mm); None when the
        board is not (completely, for chessboards and circle grids) seen.
    """
    gray = _to_uint8(np.asarray(image))
    found = {"chessboard": _detect_chessboard, "circles": _detect_circles,
             "charuco": _detect_charuco}[board.kind](gray, board, params)
    if found is None:
        return None
    pts, ids = found
    return Detection(pts, board_points(board)[ids], ids)


def common_points(left: Detection, right: Detection) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points two detections share (by id).

    Returns
    -------
    object_points, left_points, right_points:
        (n, 3) mm, (n, 2) px, (n, 2) px.
    """
    shared, il, ir = np.intersect1d(left.ids, right.ids, return_indices=True)
    return left.object_points[il], left.image_points[il], right.image_points[ir]


# -- calibration ------------------------------------------------------------------------------

@dataclass(frozen=True)
class CalibrationParams:
    """How the cameras are calibrated and which views are dropped.

    Attributes
    ----------
    dist_coeffs:
        Distortion model: 4 (``k1 k2 p1 p2``), 5 (``... k3``) or 8 (rational).
    max_rms_px:
        The verdict's limit on the final reprojection error (px); the
        thesis's 0.5 px by default.
    reject_factor:
        A view whose RMS exceeds this many times the median view RMS ...
    reject_floor_px:
        ... and this floor (px) is an outlier and dropped, worst first.
    min_views:
        Views never dropped below this number.
    min_points:
        Fewest points a view must have to be used.
    refine_jointly:
        After the stereo extrinsics are found with fixed intrinsics, refine
        intrinsics and extrinsics together.
    iterations, epsilon:
        Levenberg-Marquardt stopping rule of OpenCV's solvers.
    undistort_iterations, undistort_epsilon_px:
        Stopping rule of point undistortion (epipolar error).
    """

    dist_coeffs: int = 5
    max_rms_px: float = THESIS_MAX_RMS_PX
    reject_factor: float = 2.0
    reject_floor_px: float = 0.25
    min_views: int = 5
    min_points: int = 6
    refine_jointly: bool = True
    iterations: int = 100
    epsilon: float = 1e-9
    undistort_iterations: int = 50
    undistort_epsilon_px: float = 1e-9


def _flags(params: CalibrationParams) -> int:
    if params.dist_coeffs == 4:
        return cv2.CALIB_FIX_K3
    if params.dist_coeffs == 5:
        return 0
    if params.dist_coeffs == 8:
        return cv2.CALIB_RATIONAL_MODEL
    raise ValueError(f"dist_coeffs must be 4, 5 or 8, got {params.dist_coeffs}")


def _criteria(params: CalibrationParams) -> tuple:
    return (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon)


def _dist_out(dist: np.ndarray, params: CalibrationParams) -> np.ndarray:
    d = np.asarray(dist, np.float64).ravel()
    n = 4 if params.dist_coeffs == 4 else params.dist_coeffs
    return d[:n] if d.size >= n else np.pad(d, (0, n - d.size))


def worst_outlier(errors: np.ndarray, n_used: int, params: CalibrationParams) -> int | None:
    """The position of the view to drop next, or None.

    Parameters
    ----------
    errors:
        (n,) RMS reprojection error of each used view (px).
    n_used:
        Views in use.
    params:
        ``reject_factor``, ``reject_floor_px`` and ``min_views``.
    """
    if n_used <= params.min_views or len(errors) == 0:
        return None
    worst = int(np.argmax(errors))
    limit = max(params.reject_factor * float(np.median(errors)), params.reject_floor_px)
    return worst if errors[worst] > limit else None


@dataclass(eq=False)
class MonoCalibration:
    """One camera's calibration from board views.

    Attributes
    ----------
    K, dist:
        Intrinsics (px) and distortion (OpenCV order).
    rms_px:
        RMS reprojection error over all points of the used views (px).
    used:
        Indices (into the views given) of the views kept.
    per_view_px:
        (len(used),) RMS of each kept view (px).
    rejected:
        (index, RMS px at the time it was dropped) of each dropped view.
    rvecs, tvecs:
        Board poses of the used views (Rodrigues, mm).
    """

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    used: list[int]
    per_view_px: np.ndarray
    rejected: list[tuple[int, float]]
    rvecs: list[np.ndarray] = field(default_factory=list)
    tvecs: list[np.ndarray] = field(default_factory=list)


def calibrate_mono(object_points: list[np.ndarray], image_points: list[np.ndarray],
                   image_size: tuple[int, int],
                   params: CalibrationParams = CalibrationParams()) -> MonoCalibration:
    """Calibrate one camera, dropping outlier views one at a time.

    Parameters
    ----------
    object_points:
        Per view, (n_i, 3) board points (mm).
    image_points:
        Per view, (n_i, 2) detected points (px).
    image_size:
        (width, height) px.
    params:
        Distortion model and rejection rule.

    Raises
    ------
    ValueError
        Fewer than ``min_views`` views with ``min_points`` points each.
    """
    usable = [i for i, p in enumerate(image_points) if len(p) >= params.min_points]
    if len(usable) < params.min_views:
        raise ValueError(f"{len(usable)} usable board views; at least {params.min_views} are needed")
    used, rejected = list(usable), []
    while True:
        obj = [np.asarray(object_points[i], np.float32).reshape(-1, 1, 3) for i in used]
        img = [np.asarray(image_points[i], np.float32).reshape(-1, 1, 2) for i in used]
        rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
            obj, img, tuple(image_size), None, None, flags=_flags(params),
            criteria=_criteria(params))
        per_view = np.asarray(per_view, np.float64).ravel()
        drop = worst_outlier(per_view, len(used), params)
        if drop is None:
            return MonoCalibration(np.asarray(K, np.float64), _dist_out(dist, params), float(rms),
                                   used, per_view, rejected, list(rvecs), list(tvecs))
        rejected.append((used[drop], float(per_view[drop])))
        del used[drop]


@dataclass(eq=False)
class StereoResult:
    """A stereo calibration from board views of both cameras.

    Attributes
    ----------
    left, right:
        The cameras' intrinsics after the stereo fit.
    R, T:
        ``X_right = R @ X_left + T`` (T in mm).
    rms_px:
        RMS reprojection error over both cameras and all used views (px).
    used:
        Indices (into the pairs given) of the pairs kept.
    per_view_px:
        (len(used), 2) RMS of each kept pair, left and right (px).
    rejected:
        (index, RMS px) of each dropped pair, with the reason in ``reasons``.
    reasons:
        Pair index -> why it was not used.
    epipolar_rms_px, epipolar_mean_px:
        Distance of undistorted points to their conjugate epipolar lines,
        both ways, over the kept pairs (px).
    mono_left, mono_right:
        The mono calibrations the stereo fit started from.
    """

    left: Camera
    right: Camera
    R: np.ndarray
    T: np.ndarray
    rms_px: float
    used: list[int]
    per_view_px: np.ndarray
    rejected: list[tuple[int, float]]
    reasons: dict[int, str]
    epipolar_rms_px: float
    epipolar_mean_px: float
    mono_left: MonoCalibration
    mono_right: MonoCalibration

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))

    def passed(self, max_rms_px: float = THESIS_MAX_RMS_PX) -> bool:
        """The verdict: the final RMS within the limit (px)."""
        return self.rms_px <= max_rms_px


def undistort(points: np.ndarray, camera: Camera,
              params: CalibrationParams = CalibrationParams()) -> np.ndarray:
    """Distorted pixels (n, 2) -> ideal pinhole pixels (n, 2) of the same ``K``."""
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, params.undistort_iterations,
            params.undistort_epsilon_px)
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, camera.K, camera.dist, None, camera.K, criteria=crit)
    return out.reshape(-1, 2)


def epipolar_distances(left_points: np.ndarray, right_points: np.ndarray, left: Camera,
                       right: Camera, R: np.ndarray, T: np.ndarray,
                       params: CalibrationParams = CalibrationParams()) -> np.ndarray:
    """Symmetric epipolar distances of conjugate points (px).

    Returns
    -------
    numpy.ndarray
        (2 n,): each right point's distance to the epipolar line of its left
        point, then each left point's to that of its right point, measured
        in the undistorted images.
    """
    xl = undistort(left_points, left, params)
    xr = undistort(right_points, right, params)
    tx = np.array([[0, -T[2], T[1]], [T[2], 0, -T[0]], [-T[1], T[0], 0]])
    F = np.linalg.inv(right.K).T @ tx @ R @ np.linalg.inv(left.K)
    hl = np.column_stack([xl, np.ones(len(xl))])
    hr = np.column_stack([xr, np.ones(len(xr))])
    lines_r = hl @ F.T
    lines_l = hr @ F
    alg = np.abs(np.sum(hr * lines_r, axis=1))
    return np.concatenate([alg / np.hypot(lines_r[:, 0], lines_r[:, 1]),
                           alg / np.hypot(lines_l[:, 0], lines_l[:, 1])])


def calibrate_stereo(pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                     image_size: tuple[int, int],
                     params: CalibrationParams = CalibrationParams(),
                     left_views: list[tuple[np.ndarray, np.ndarray]] | None = None,
                     right_views: list[tuple[np.ndarray, np.ndarray]] | None = None) -> StereoResult:
    """Mono calibration of each camera, then the stereo pose, then (optionally)
    a joint refinement; outlier pairs are dropped at each step.

    Parameters
    ----------
    pairs:
        Per pair, ``(object_points (n, 3) mm, left (n, 2) px, right (n, 2) px)``
        of the points both cameras saw (``common_points``). An empty entry
        (n = 0) stands for a pair the board was not found in.
    image_size:
        (width, height) px, the same for both cameras.
    params:
        Model and rejection rule.
    left_views, right_views:
        Extra single-camera views ``(object_points, image_points)`` for the
        mono calibrations (boards seen by one camera only); by default the
        pairs' own views.

    Raises
    ------
    ValueError
        Too few usable pairs.
    """
    reasons: dict[int, str] = {}
    good = []
    for i, (obj, _, _) in enumerate(pairs):
        if len(obj) < params.min_points:
            reasons[i] = "board not found in both images" if len(obj) == 0 else \
                f"only {len(obj)} points seen by both cameras"
        else:
            good.append(i)
    if len(good) < params.min_views:
        raise ValueError(f"{len(good)} usable board pairs; at least {params.min_views} are needed")
    lv = [(pairs[i][0], pairs[i][1]) for i in good] + list(left_views or [])
    rv = [(pairs[i][0], pairs[i][2]) for i in good] + list(right_views or [])
    mono_l = calibrate_mono([v[0] for v in lv], [v[1] for v in lv], image_size, params)
    mono_r = calibrate_mono([v[0] for v in rv], [v[1] for v in rv], image_size, params)
    for m, side in ((mono_l, "left"), (mono_r, "right")):
        for pos, rms in m.rejected:
            if pos < len(good):
                reasons.setdefault(good[pos], f"outlier in the {side} mono calibration "
                                              f"({rms:.3f} px)")
    used = [i for i in good if i not in reasons]
    if len(used) < params.min_views:
        raise ValueError(f"{len(used)} board pairs left after rejecting outliers; "
                         f"at least {params.min_views} are needed")
    rejected: list[tuple[int, float]] = []
    crit = _criteria(params)
    flags_base = _flags(params)

    def solve(ids: list[int], k1, d1, k2, d2, joint: bool):
        obj = [np.asarray(pairs[i][0], np.float32).reshape(-1, 1, 3) for i in ids]
        il = [np.asarray(pairs[i][1], np.float32).reshape(-1, 1, 2) for i in ids]
        ir = [np.asarray(pairs[i][2], np.float32).reshape(-1, 1, 2) for i in ids]
        flags = flags_base | (cv2.CALIB_USE_INTRINSIC_GUESS if joint else cv2.CALIB_FIX_INTRINSIC)
        out = cv2.stereoCalibrateExtended(obj, il, ir, k1.copy(), d1.copy(), k2.copy(), d2.copy(),
                                          tuple(image_size), None, None, flags=flags,
                                          criteria=crit)
        rms, k1, d1, k2, d2, R, T = out[:7]
        per_view = np.asarray(out[-1], np.float64).reshape(len(ids), 2)
        return float(rms), k1, d1, k2, d2, R, np.asarray(T, np.float64).ravel(), per_view

    k1, d1, k2, d2 = mono_l.K, mono_l.dist, mono_r.K, mono_r.dist
    for joint in ((False, True) if params.refine_jointly else (False,)):
        while True:
            rms, nk1, nd1, nk2, nd2, R, T, per_view = solve(used, k1, d1, k2, d2, joint)
            pair_rms = np.sqrt((per_view ** 2).mean(axis=1))
            drop = worst_outlier(pair_rms, len(used), params)
            if drop is None:
                break
            rejected.append((used[drop], float(pair_rms[drop])))
            reasons[used[drop]] = f"outlier in the stereo calibration ({pair_rms[drop]:.3f} px)"
            del used[drop]
        k1, d1, k2, d2 = nk1, nd1, nk2, nd2
    left = Camera(np.asarray(k1, np.float64), _dist_out(d1, params))
    right = Camera(np.asarray(k2, np.float64), _dist_out(d2, params))
    R = np.asarray(R, np.float64)
    d = epipolar_distances(np.concatenate([pairs[i][1] for i in used]),
                           np.concatenate([pairs[i][2] for i in used]), left, right, R, T, params)
    return StereoResult(left, right, R, T, rms, list(used), per_view, rejected, reasons,
                        float(np.sqrt(np.mean(d ** 2))), float(np.mean(d)), mono_l, mono_r)


def stereo_calibration(result: StereoResult, image_size: tuple[int, int],
                       turntable: Turntable, extra: dict | None = None) -> StereoCalibration:
    """The ``stereolaser.calibration/1`` object of a stereo result and a turntable."""
    return StereoCalibration(tuple(int(v) for v in image_size), result.left, result.right,
                             result.R, result.T, turntable, float(result.rms_px), dict(extra or {}))


# -- turntable --------------------------------------------------------------------------------

@dataclass(frozen=True)
class TurntableParams:
    """How the turntable axis is fitted from board views.

    Attributes
    ----------
    board_thickness_mm:
        Height of the board's printed face above the table top (mm).
    min_views:
        Fewest views (encoder angles) used.
    min_span_deg:
        Least range of table angles the views must cover (deg).
    angle_tolerance_deg:
        Largest disagreement between an encoder angle and the angle the board
        poses show (deg) before the encoder angles are refused.
    min_points:
        Fewest board points a view must have.
    """

    board_thickness_mm: float = 0.0
    min_views: int = 3
    min_span_deg: float = 20.0
    angle_tolerance_deg: float = 2.0
    min_points: int = 6


@dataclass(eq=False)
class TurntableFit:
    """The turntable found from board views.

    Attributes
    ----------
    turntable:
        ``origin`` (mm, on the axis in the table-top plane) and unit ``axis``
        (up), in the camera's frame.
    residual_px:
        RMS image residual of the rigid-rotation model over all views (px).
    residual_mm:
        RMS distance between each view's own board points (from its pose)
        and the model's (mm).
    per_view_px:
        (n,) RMS image residual of each view (px).
    angles_rad:
        (n,) table angle of each view relative to the first, as fitted (rad,
        counter-clockwise seen from above).
    encoder_angles:
        Whether the angles were fixed to the encoder's.
    board_tilt_deg:
        Angle between the board's normal and the axis (deg): 0 for a board
        lying flat.
    radius_mm:
        Distance of the board's centre from the axis (mm).
    """

    turntable: Turntable
    residual_px: float
    residual_mm: float
    per_view_px: np.ndarray
    angles_rad: np.ndarray
    encoder_angles: bool
    board_tilt_deg: float
    radius_mm: float


def _rodrigues(v: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(v, np.float64).reshape(3, 1))[0]


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return _rodrigues(np.asarray(axis, np.float64) * angle)


def _perpendicular_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    seed = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, seed)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def _initial_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis direction and a point on it from board points (views, n, 3) in the
    camera frame: each board point runs on a circle about the axis."""
    centred = points - points.mean(axis=0, keepdims=True)
    scatter = np.einsum("vni,vnj->ij", centred, centred)
    a = np.linalg.eigh(scatter)[1][:, 0]
    if a @ -points.mean(axis=(0, 1)) < 0:
        a = -a  # up is toward the cameras, which look down on the table
    e1, e2 = _perpendicular_basis(a)
    q = np.stack([points @ e1, points @ e2], axis=-1)           # (views, n, 2)
    views, n = q.shape[:2]
    # |q - c|^2 = r_j^2, linear in (c, r_j^2 - |c|^2) with c shared.
    A = np.zeros((views * n, 2 + n))
    A[:, :2] = 2 * q.reshape(-1, 2)
    A[np.arange(views * n), 2 + np.tile(np.arange(n), views)] = 1.0
    b = (q ** 2).sum(axis=-1).reshape(-1)
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    height = float((points @ a).mean())
    return a, sol[0] * e1 + sol[1] * e2 + height * a


def _signed_angle(r_rel: np.ndarray, a: np.ndarray) -> float:
    v = cv2.Rodrigues(r_rel)[0].ravel()
    return float(np.linalg.norm(v) * np.sign(v @ a)) if np.linalg.norm(v) > 0 else 0.0


def fit_turntable(detections: list[Detection], K: np.ndarray, dist: np.ndarray,
                  angles_rad: np.ndarray | None = None,
                  params: TurntableParams = TurntableParams()) -> TurntableFit:
    """Fit the rotation axis and table plane from views of a board lying on
    the turntable at several table angles, seen by one calibrated camera.

    The model: the board is rigid on the table, so its pose at view k is the
    pose at the first view turned by ``phi_k`` about the axis. Board pose,
    axis direction, a point on the axis (and the angles, when no encoder
    angles are given) are fitted to all image points at once.

    Parameters
    ----------
    detections:
        The board found in each view.
    K, dist:
        The camera's intrinsics (px) and distortion.
    angles_rad:
        (n,) encoder angle of each view (rad, counter-clockwise seen from
        above), or None to fit them.
    params:
        Board thickness and acceptance rules.

    Raises
    ------
    ValueError
        Too few views, too small a range of angles, or encoder angles that
        the board poses contradict (wrong direction or pulses per turn).
    """
    views = [d for d in detections if d is not None and len(d) >= params.min_points]
    if len(views) != len(detections):
        raise ValueError("every turntable view needs a detected board")
    if len(views) < params.min_views:
        raise ValueError(f"{len(views)} turntable views; at least {params.min_views} are needed")
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64)
    # Only the points every view shows enter the circle fit of the start values.
    shared = views[0].ids
    for d in views[1:]:
        shared = np.intersect1d(shared, d.ids)
    poses = []
    for d in views:
        ok, rv, tv = cv2.solvePnP(d.object_points, d.image_points, K, dist,
                                  flags=cv2.SOLVEPNP_IPPE)
        ok, rv, tv = cv2.solvePnP(d.object_points, d.image_points, K, dist, rv, tv,
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        poses.append((_rodrigues(rv), tv.ravel()))
    if len(shared) < 3:
        raise ValueError("the turntable views share fewer than 3 board points")
    table = _point_table(views)
    pts = np.stack([(table[shared] @ r.T) + t for r, t in poses])
    a0, c0 = _initial_axis(pts)
    free = [_signed_angle(r @ poses[0][0].T, a0) for r, _ in poses]
    free = np.unwrap(np.asarray(free))
    encoder = angles_rad is not None
    if encoder:
        enc = np.asarray(angles_rad, np.float64) - float(angles_rad[0])
        wrapped = np.angle(np.exp(1j * (free - enc)))
        if np.degrees(np.abs(wrapped).max()) > params.angle_tolerance_deg:
            raise ValueError(
                f"encoder angles disagree with the board poses by up to "
                f"{np.degrees(np.abs(wrapped).max()):.1f} deg; check the turning direction and "
                "pulses per revolution")
        phi0 = enc
    else:
        phi0 = free
    span = np.degrees(np.ptp(phi0))
    if span < params.min_span_deg:
        raise ValueError(f"the turntable views span {span:.1f} deg of rotation; at least "
                         f"{params.min_span_deg:g} deg are needed")
    e1, e2 = _perpendicular_basis(a0)
    r0, t0 = poses[0]
    x0 = np.concatenate([[0.0, 0.0], [0.0, 0.0], cv2.Rodrigues(r0)[0].ravel(), t0,
                         [] if encoder else phi0[1:]])

    def unpack(x):
        a = a0 + x[0] * e1 + x[1] * e2
        a = a / np.linalg.norm(a)
        c = c0 + x[2] * e1 + x[3] * e2
        phis = phi0 if encoder else np.concatenate([[0.0], x[10:]])
        return a, c, _rodrigues(x[4:7]), x[7:10], phis

    def model_points(x):
        a, c, rb, tb, phis = unpack(x)
        out = []
        for d, phi in zip(views, phis):
            rot = _axis_rotation(a, phi)
            out.append((d.object_points @ rb.T + tb - c) @ rot.T + c)
        return out

    def residuals(x):
        res = []
        for d, p in zip(views, model_points(x)):
            uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)
            res.append((uv.reshape(-1, 2) - d.image_points).ravel())
        return np.concatenate(res)

    from scipy.optimize import least_squares  # here: importing scipy costs a second at start-up

    sol = least_squares(residuals, x0, method="lm", x_scale="jac")
    a, c, rb, tb, phis = unpack(sol.x)
    res = residuals(sol.x).reshape(-1, 2)
    counts = np.cumsum([0] + [len(d) for d in views])
    per_view = np.array([np.sqrt(np.mean(np.sum(res[counts[i]:counts[i + 1]] ** 2, axis=1)))
                         for i in range(len(views))])
    model = model_points(sol.x)
    own = [d.object_points @ r.T + t for d, (r, t) in zip(views, poses)]
    residual_mm = float(np.sqrt(np.mean(np.concatenate(
        [np.sum((m - o) ** 2, axis=1) for m, o in zip(model, own)]))))
    all_model = np.concatenate(model)
    normal = rb[:, 2]
    tilt = float(np.degrees(np.arccos(min(1.0, abs(float(normal @ a))))))
    face = float(((all_model - c) @ a).mean())
    origin = c + a * (face - params.board_thickness_mm)
    centres = np.stack([m.mean(axis=0) - c for m in model])
    radius = float(np.linalg.norm(centres - np.outer(centres @ a, a), axis=1).mean())
    return TurntableFit(Turntable(origin, a), float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))),
                        residual_mm, per_view, np.asarray(phis, np.float64), encoder, tilt, radius)


def _point_table(views: list[Detection]) -> np.ndarray:
    """Board point (mm) by id, for every id the views hold."""
    n = max(int(d.ids.max()) for d in views) + 1
    out = np.zeros((n, 3))
    for d in views:
        out[d.ids] = d.object_points
    return out
