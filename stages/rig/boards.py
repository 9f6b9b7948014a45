"""Calibration boards: specs, their model points and their detection in an image.

Pure functions of image arrays: chessboard, circle-grid and ChArUco specs
(``kind:COLSxROWS:SQUARE_MM``), the board's points in its own frame (mm), and
corner or centre detection with subpixel refinement (px, (0, 0) the centre of
the top-left pixel).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np


BOARD_KINDS = ("chessboard", "circles", "charuco")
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
