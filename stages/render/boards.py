"""Calibration boards seen by a camera of the simulated rig.

Each pixel's line of sight (lens distortion undone exactly) is cut with the
board plane; the pattern is evaluated there, anti-aliased over the pixel's
footprint on the board (a box filter of the footprint's size in mm, found
from the pixel-to-board Jacobian), then blurred by the optics and exposed
with shot and read noise. Corners and circle centres therefore sit where the
pinhole-plus-distortion model puts them, which is what calibration is
tested against.

Also: board poses for stereo calibration (random views both cameras see)
and for the turntable (a board lying on the table, turned to encoder angles).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from schemas.calibration import StereoCalibration, Turntable
from stages.rig.boards import BoardSpec, board_extent, board_points, charuco_board
from stages.camera import project
from stages.geometry import rot_z, turntable_frame

Pose = tuple[np.ndarray, np.ndarray]  # (R board->camera, t mm): X_cam = R @ X_board + t


@dataclass(frozen=True)
class BoardLook:
    """How a printed board and its surroundings look.

    Attributes
    ----------
    white, black, background:
        Grey levels (8-bit scale) of the paper, the ink and what lies around
        the board.
    margin_mm:
        White border around the pattern (mm); None: one pitch.
    circle_radius_fraction:
        Circle radius as a fraction of the circle grid's unit ``s``.
    blur_px:
        Optics blur, 1 sigma (px).
    read_noise, shot_gain:
        Noise: sigma^2 = read_noise^2 + shot_gain * signal (grey levels).
    bit_depth:
        8 or 16.
    charuco_supersample:
        Samples per pixel side for ChArUco (textured) boards.
    """

    white: float = 215.0
    black: float = 30.0
    background: float = 80.0
    margin_mm: float | None = None
    circle_radius_fraction: float = 0.3
    blur_px: float = 0.6
    read_noise: float = 1.0
    shot_gain: float = 0.03
    bit_depth: int = 8
    charuco_supersample: int = 3


def pixel_rays(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int],
               iterations: int = 50, epsilon_px: float = 1e-10) -> np.ndarray:
    """The ideal normalised coordinates (x/z, y/z) of every pixel centre.

    Parameters
    ----------
    K, dist:
        The camera (px; OpenCV distortion).
    image_size:
        (width, height) px.
    iterations, epsilon_px:
        Stopping rule of the undistortion.

    Returns
    -------
    numpy.ndarray
        (height, width, 2) float64.
    """
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return undistort_normalised(np.stack([u, v], axis=-1), K, dist, iterations, epsilon_px)


def undistort_normalised(uv: np.ndarray, K: np.ndarray, dist: np.ndarray,
                         iterations: int = 50, epsilon_px: float = 1e-10) -> np.ndarray:
    """Distorted pixels (..., 2) -> ideal normalised coordinates (..., 2)."""
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, iterations, epsilon_px)
    pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, np.asarray(K, np.float64), np.asarray(dist, np.float64),
                              criteria=crit)
    return out.reshape(np.shape(uv))


def _board_coords(rays: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Board-plane coordinates (mm) of each pixel's line of sight, and whether
    it meets the plane in front of the camera."""
    d = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=-1)
    n = R[:, 2]
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = float(n @ t) / denom
    ok = np.isfinite(lam) & (lam > 0)
    lam = np.where(ok, lam, 0.0)
    rd = d @ R                          # R^T d per pixel
    rt = R.T @ t
    bx = lam * rd[..., 0] - rt[0]
    by = lam * rd[..., 1] - rt[1]
    return bx, by, ok


def _footprint(values: np.ndarray) -> np.ndarray:
    """How far (mm) a board coordinate moves across one pixel."""
    gv, gu = np.gradient(values)
    return np.maximum(np.hypot(gu, gv), 1e-9)


def _box_square_wave(x: np.ndarray, half_period: float, width: np.ndarray, lo: float,
                     hi: float) -> np.ndarray:
    """A +/-1 square wave (+1 on [0, s)), zero outside [lo, hi], averaged
    over a box of ``width`` around x."""
    def tri(z):  # the wave's antiderivative
        return half_period - np.abs(np.mod(z, 2 * half_period) - half_period)
    return (tri(np.clip(x + width / 2, lo, hi)) - tri(np.clip(x - width / 2, lo, hi))) / width


def _box_interval(x: np.ndarray, lo: float, hi: float, width: np.ndarray) -> np.ndarray:
    """Fraction of a box of ``width`` around x that lies in [lo, hi]."""
    return np.clip((np.minimum(x + width / 2, hi) - np.maximum(x - width / 2, lo)) / width, 0, 1)


def _chessboard_ink(board: BoardSpec, bx, by, wx, wy) -> np.ndarray:
    s = board.pitch_mm
    x0, y0, x1, y1 = board_extent(board)
    # Inside the pattern ink = (1 + wave_x wave_y) / 2, outside 0: a sum of two
    # separable terms, so its box average is exact for an axis-aligned box.
    rect = _box_interval(bx, x0, x1, wx) * _box_interval(by, y0, y1, wy)
    waves = _box_square_wave(bx, s, wx, x0, x1) * _box_square_wave(by, s, wy, y0, y1)
    return 0.5 * (rect + waves)


def _circles_ink(board: BoardSpec, bx, by, wx, wy, radius_fraction: float) -> np.ndarray:
    s = board.pitch_mm
    best = np.full(bx.shape, np.inf)
    ic = np.rint(by / s)
    for di in (-1, 0, 1):
        i = np.clip(ic + di, 0, board.rows - 1)
        j = np.clip(np.rint((bx / s - i % 2) / 2), 0, board.cols - 1)
        d = np.hypot(bx - (2 * j + i % 2) * s, by - i * s)
        best = np.minimum(best, d)
    width = np.hypot(wx, wy) / np.sqrt(2)
    return np.clip(0.5 - (best - radius_fraction * s) / width, 0, 1)


def _charuco_ink(board: BoardSpec, bx, by, wx, wy, supersample: int, texels_per_px: float = 2.0,
                 max_texels_per_mm: float = 40.0) -> np.ndarray:
    x0, y0, x1, y1 = board_extent(board)
    on = (bx > x0) & (bx < x1) & (by > y0) & (by < y1)
    footprint = float(np.median(np.hypot(wx, wy)[on])) if on.any() else 1.0
    ppm = float(np.clip(texels_per_px / max(footprint, 1e-6), 2.0, max_texels_per_mm))
    size = (int(round((x1 - x0) * ppm)), int(round((y1 - y0) * ppm)))
    texture = charuco_board(board).generateImage(size, marginSize=0, borderBits=1)
    ink = 1.0 - texture.astype(np.float32) / 255.0
    # Sub-pixel samples follow the local pixel-to-board map (its Jacobian).
    gxv, gxu = np.gradient(bx)
    gyv, gyu = np.gradient(by)
    acc = np.zeros(bx.shape, np.float32)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    for du in offs:
        for dv in offs:
            sx = ((bx + gxu * du + gxv * dv - x0) * ppm - 0.5).astype(np.float32)
            sy = ((by + gyu * du + gyv * dv - y0) * ppm - 0.5).astype(np.float32)
            acc += cv2.remap(ink, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=0)
    return acc / supersample ** 2


def expose(signal: np.ndarray, blur_px: float, read_noise: float, shot_gain: float,
           bit_depth: int, rng: np.random.Generator) -> np.ndarray:
    """Optics blur, shot and read noise, quantisation.

    Parameters
    ----------
    signal:
        (rows, cols) grey levels on the 8-bit scale.
    blur_px:
        Gaussian blur, 1 sigma (px); 0 for none.
    read_noise, shot_gain:
        sigma^2 = read_noise^2 + shot_gain * signal (grey levels).
    bit_depth:
        8 (uint8) or 16 (uint16, the 8-bit scale times 256).
    rng:
        Noise source.
    """
    img = signal.astype(np.float32)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    noise = rng.standard_normal(img.shape, dtype=np.float32)
    img = img + noise * np.sqrt(np.float32(read_noise ** 2)
                                + np.float32(shot_gain) * np.maximum(img, 0))
    if bit_depth == 16:
        return np.clip(np.rint(img * 256.0), 0, 65535).astype(np.uint16)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_board(board: BoardSpec, K: np.ndarray, dist: np.ndarray,
                 image_size: tuple[int, int], pose: Pose, look: BoardLook = BoardLook(),
                 seed: int = 0, rays: np.ndarray | None = None) -> np.ndarray:
    """Render one camera's image of a board.

    Parameters
    ----------
    board:
        The board (``board_points`` gives its frame).
    K, dist:
        The camera (px; OpenCV distortion).
    image_size:
        (width, height) px.
    pose:
        ``(R, t)``: ``X_cam = R @ X_board + t`` (mm).
    look:
        Grey levels, blur, noise.
    seed:
        Noise seed.
    rays:
        ``pixel_rays(K, dist, image_size)``, when already at hand (it is the
        slow part and the same for every view of a camera).

    Returns
    -------
    numpy.ndarray
        (height, width) uint8 (or uint16 for ``look.bit_depth == 16``).
    """
    R, t = (np.asarray(p, np.float64) for p in pose)
    if rays is None:
        rays = pixel_rays(K, dist, image_size)
    w, h = image_size
    signal = np.full((h, w), look.background, np.float64)
    margin = board.pitch_mm if look.margin_mm is None else look.margin_mm
    x0, y0, x1, y1 = board_extent(board)
    # Only the board's bounding box (plus a pixel) needs the pattern.
    outline = board_corners_mm(board, margin)
    edges = np.concatenate([outline + f * (np.roll(outline, -1, axis=0) - outline)
                            for f in np.linspace(0, 1, 33)])
    cam = edges @ R.T + t
    if np.all(cam[:, 2] > 0):
        uv = project(cam, K, dist)
        c0, r0 = np.floor(np.nanmin(uv, axis=0)).astype(int) - 3
        c1, r1 = np.ceil(np.nanmax(uv, axis=0)).astype(int) + 4
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, w), min(r1, h)
    else:
        c0, r0, c1, r1 = 0, 0, w, h
    if c1 - c0 >= 2 and r1 - r0 >= 2:
        bx, by, ok = _board_coords(rays[r0:r1, c0:c1], R, t)
        wx, wy = _footprint(bx), _footprint(by)
        if board.kind == "chessboard":
            ink = _chessboard_ink(board, bx, by, wx, wy)
        elif board.kind == "circles":
            ink = _circles_ink(board, bx, by, wx, wy, look.circle_radius_fraction)
        else:
            ink = _charuco_ink(board, bx, by, wx, wy, look.charuco_supersample)
        paper = (_box_interval(bx, x0 - margin, x1 + margin, wx)
                 * _box_interval(by, y0 - margin, y1 + margin, wy) * ok)
        signal[r0:r1, c0:c1] = (look.background * (1 - paper)
                                + paper * (look.white - (look.white - look.black) * ink))
    return expose(signal, look.blur_px, look.read_noise, look.shot_gain, look.bit_depth,
                  np.random.default_rng([seed, 17]))


def board_corners_mm(board: BoardSpec, margin_mm: float) -> np.ndarray:
    """The physical board's four corners (4, 3) in its frame (mm)."""
    x0, y0, x1, y1 = board_extent(board)
    x0, y0, x1, y1 = x0 - margin_mm, y0 - margin_mm, x1 + margin_mm, y1 + margin_mm
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], np.float64)


def _inside(board: BoardSpec, pose: Pose, cameras: list[tuple], image_size: tuple[int, int],
            margin_px: float, margin_mm: float, max_obliquity_deg: float) -> bool:
    R, t = pose
    outline = board_corners_mm(board, margin_mm)
    edges = np.concatenate([outline + f * (np.roll(outline, -1, axis=0) - outline)
                            for f in np.linspace(0, 1, 9)])
    w, h = image_size
    for K, dist, rc, tc in cameras:
        pc = (edges @ R.T + t) @ rc.T + tc
        if np.any(pc[:, 2] <= 0):
            return False
        uv = project(pc, K, dist)
        if (not np.all(np.isfinite(uv)) or uv[:, 0].min() < margin_px or uv[:, 1].min() < margin_px
                or uv[:, 0].max() > w - 1 - margin_px or uv[:, 1].max() > h - 1 - margin_px):
            return False
        # Views so oblique that squares collapse are of no use.
        normal = rc @ R[:, 2]
        centre = (board_points(board).mean(axis=0) @ R.T + t) @ rc.T + tc
        if abs(normal @ centre) / np.linalg.norm(centre) < np.cos(np.radians(max_obliquity_deg)):
            return False
    return True


def _random_rotation(rng: np.random.Generator, max_tilt_deg: float, max_roll_deg: float) -> np.ndarray:
    axis_angle = rng.uniform(0, 2 * np.pi)
    tilt = np.radians(max_tilt_deg) * np.sqrt(rng.uniform(0.1, 1.0))
    tilt_axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
    r_tilt = cv2.Rodrigues(tilt_axis * tilt)[0]
    roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
    return r_tilt @ rot_z(roll)


def stereo_board_poses(calib: StereoCalibration, board: BoardSpec, n: int,
                       distance_mm: tuple[float, float], max_tilt_deg: float = 40.0,
                       max_roll_deg: float = 30.0, margin_px: float = 8.0,
                       max_obliquity_deg: float = 70.0, look: BoardLook = BoardLook(), seed: int = 0,
                       max_tries: int = 20000) -> list[Pose]:
    """Random board poses (in the left camera's frame) that both cameras see
    whole, with tilts up to ``max_tilt_deg`` and in-plane turns up to
    ``max_roll_deg`` (deg), the board's centre at ``distance_mm`` (lo, hi).

    Raises
    ------
    ValueError
        Fewer than ``n`` poses found in ``max_tries``: the board does not fit.
    """
    rng = np.random.default_rng([seed, 23])
    cams = [(calib.left.K, calib.left.dist, np.eye(3), np.zeros(3)),
            (calib.right.K, calib.right.dist, calib.R, calib.T)]
    w, h = calib.image_size
    margin = board.pitch_mm if look.margin_mm is None else look.margin_mm
    centre_b = board_points(board).mean(axis=0)
    centre_b[2] = 0.0
    mid = -0.5 * (calib.R.T @ calib.T)  # midpoint of the two camera centres
    poses: list[Pose] = []
    for _ in range(max_tries):
        if len(poses) == n:
            return poses
        z = rng.uniform(*distance_mm)
        fx, fy = calib.left.K[0, 0], calib.left.K[1, 1]
        x = rng.uniform(-0.45, 0.45) * w / fx * z + mid[0]
        y = rng.uniform(-0.45, 0.45) * h / fy * z
        R = _random_rotation(rng, max_tilt_deg, max_roll_deg)
        t = np.array([x, y, z]) - R @ centre_b
        if _inside(board, (R, t), cams, (w, h), margin_px, margin, max_obliquity_deg):
            poses.append((R, t))
    raise ValueError(f"found only {len(poses)} of {n} board poses both cameras see whole; "
                     "use a smaller board or a larger distance")


def pitched(calib: StereoCalibration, pitch_deg: float) -> StereoCalibration:
    """The rig tilted down by ``pitch_deg`` (deg) about the left camera's x
    axis: the turntable expressed in the tilted left camera's frame (the
    stereo pose R, T does not change)."""
    a = np.radians(pitch_deg)
    rp = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    table = Turntable(rp @ calib.turntable.origin, rp @ calib.turntable.axis)
    return replace(calib, turntable=table)


def aim_pitch_deg(calib: StereoCalibration) -> float:
    """The pitch (deg) that puts the turntable origin on the left optical axis."""
    o = calib.turntable.origin
    return float(np.degrees(np.arctan2(o[1], o[2])))


def turntable_board_poses(calib: StereoCalibration, board: BoardSpec, angles_rad: np.ndarray,
                          offset_mm: tuple[float, float] = (30.0, 0.0), heading_deg: float = 0.0,
                          thickness_mm: float = 0.0) -> list[Pose]:
    """Poses (left camera frame) of a board lying face up on the turntable,
    turned with the table to each angle.

    Parameters
    ----------
    calib:
        The rig with its turntable.
    board:
        The board.
    angles_rad:
        Table angles (rad, counter-clockwise seen from above).
    offset_mm:
        Where the board's centre lies at angle 0, in the turntable frame's
        (x, y) (mm).
    heading_deg:
        The board's x axis at angle 0, from the turntable frame's +X (deg).
    thickness_mm:
        Height of the printed face above the table top (mm).
    """
    r_cw, t_cw = turntable_frame(calib)
    psi = np.radians(heading_deg)
    c, s = np.cos(psi), np.sin(psi)
    # Face up: the board's z (into the print) points down into the table.
    r_bw = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    centre_b = board_points(board).mean(axis=0)
    centre_b[2] = 0.0
    centre_w = np.array([offset_mm[0], offset_mm[1], thickness_mm])
    poses = []
    for theta in np.asarray(angles_rad, np.float64):
        rz = rot_z(theta)
        R = r_cw @ rz @ r_bw
        t = r_cw @ (rz @ (centre_w - r_bw @ centre_b)) + t_cw
        poses.append((R, t))
    return poses


def visible(board: BoardSpec, pose: Pose, K: np.ndarray, dist: np.ndarray,
            image_size: tuple[int, int], margin_px: float = 4.0,
            max_obliquity_deg: float = 85.0, look: BoardLook = BoardLook()) -> bool:
    """Whether one camera (at the reference frame) sees the whole board."""
    margin = board.pitch_mm if look.margin_mm is None else look.margin_mm
    return _inside(board, pose, [(K, dist, np.eye(3), np.zeros(3))], image_size, margin_px, margin,
                   max_obliquity_deg)
