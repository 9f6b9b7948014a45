"""Random laser-line photographs: a line laser across a lit room scene.

The rig simulator (``stages.render.rig``) renders the thesis's drum in its
cell; the photographs users bring (a turntable scanner's camera, a line laser
on a bench) look otherwise: one roughly vertical line, often wide and clipped
with a glow around it, crossing a chessboard whose white squares are as
bright as the laser in its channel, bright coloured objects, gradients of
room light, compressed to JPEG. :func:`random_photo` draws such a scene in
the laser's channel from a seed, every range in ``PHOTO_RANGES`` (fixed
before any detector was run on one), with a per-row reference made the way
``../shared/data/laser-lines``'s are judged: ``LINE`` rows with the line's
centre, ``NOLINE`` rows without a line, and rows left out (a line too dim to
see, one washed out by a saturated background, one over a background edge
that would pull any centre, one at the end of a stretch or at a step).

A pure function of the seed: no files, the same image on every machine that
has the same OpenCV JPEG coder.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: The ranges of a random photograph (px, grey levels in 8-bit units).
PHOTO_RANGES = {
    "rows": (600, 1600),
    "cols": (300, 900),
    "ambient_grey": (20.0, 200.0),     # room light on a white surface
    "base_reflectance": (0.1, 0.6),
    "gradient": (-0.3, 0.3),           # across the image, of reflectance
    "board_share": 0.6,                # photographs with a chessboard
    "board_square_px": (16.0, 120.0),
    "board_angle_deg": (-35.0, 35.0),
    "board_black": (0.03, 0.2),
    "board_white": (0.6, 1.0),
    "board_cover": (0.3, 1.0),         # of each side of the image
    "patches": (0, 5),                 # bright objects, as bright as the laser or more
    "patch_reflectance": (0.5, 1.3),
    "patch_px": (20.0, 400.0),
    "patch_soft_px": (0.0, 5.0),
    "texture": (0.0, 0.1),
    "line_rows": (0.6, 1.0),           # share of the height the line spans
    "line_slope": (-0.4, 0.4),         # px per row
    "wave_px": (0.0, 40.0),
    "wave_period_rows": (300.0, 3000.0),
    "steps": (0, 3),
    "step_px": (5.0, 80.0),
    "gaps": (0, 3),
    "gap_rows": (3.0, 150.0),
    "line_sigma_px": (0.7, 5.0),       # log-uniform
    "line_peak_grey": (40.0, 600.0),   # before clipping, on a white surface; log-uniform
    "glow_share": 0.5,
    "glow_sigma_px": (3.0, 25.0),
    "glow_ratio": (0.05, 0.4),
    "speckle": (0.0, 0.2),
    "blur_px": (0.0, 1.0),
    "noise_grey": (0.5, 4.0),
    "jpeg_share": 0.7,
    "jpeg_quality": (60, 98),
}

#: A row's line is seen when its peak stands this far above the background
#: (grey), and at least ``SEEN_SNR`` times the noise.
SEEN_GREY = 10.0
SEEN_SNR = 6.0
#: A background brighter than this at the centre washes the line out (grey).
WASHED_GREY = 245.0
#: Rows this near a stretch's end or a step are left out (the line's end
#: is blurred over them).
END_ROWS = 3


@dataclass
class Photo:
    """One random photograph in the laser's channel, and its reference."""

    image: np.ndarray       # (rows, cols) uint8
    centre: np.ndarray      # (rows,) the line's centre (px) on LINE rows, NaN elsewhere
    status: np.ndarray      # (rows,) str: LINE, NOLINE, WEAK, WASHED, ASYM or EDGE
    saturated: np.ndarray   # (rows,) bool: the line's top is clipped
    params: dict            # what was drawn


def _loguni(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _reflectance(rng: np.random.Generator, rows: int, cols: int, R: dict,
                 drawn: dict) -> np.ndarray:
    """The scene's reflectance (1: a white wall) and, in ``drawn``, what it holds."""
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float32)
    rho = np.full((rows, cols), rng.uniform(*R["base_reflectance"]), np.float32)
    rho += np.float32(rng.uniform(*R["gradient"])) * (xx / cols - 0.5) \
        + np.float32(rng.uniform(*R["gradient"])) * (yy / rows - 0.5)
    drawn["board_square_px"] = 0.0
    if rng.random() < R["board_share"]:
        sq = rng.uniform(*R["board_square_px"])
        drawn["board_square_px"] = float(sq)
        ang = np.deg2rad(rng.uniform(*R["board_angle_deg"]))
        u = (xx * np.cos(ang) + yy * np.sin(ang)) / sq
        v = (-xx * np.sin(ang) + yy * np.cos(ang)) / sq
        board = np.where((np.floor(u) + np.floor(v)) % 2 == 0, rng.uniform(*R["board_white"]),
                         rng.uniform(*R["board_black"])).astype(np.float32)
        cw, ch = rng.uniform(*R["board_cover"], 2)
        x0 = rng.uniform(0, 1 - cw) * cols
        y0 = rng.uniform(0, 1 - ch) * rows
        inside = (xx >= x0) & (xx < x0 + cw * cols) & (yy >= y0) & (yy < y0 + ch * rows)
        rho = np.where(inside, board, rho)
    drawn["patches"] = int(rng.integers(R["patches"][0], R["patches"][1] + 1))
    for _ in range(drawn["patches"]):
        w, h = rng.uniform(*R["patch_px"], 2)
        cx, cy = rng.uniform(0, cols), rng.uniform(0, rows)
        level = rng.uniform(*R["patch_reflectance"])
        if rng.random() < 0.5:
            mask = (np.abs(xx - cx) < w / 2) & (np.abs(yy - cy) < h / 2)
        else:
            mask = ((xx - cx) / (w / 2)) ** 2 + ((yy - cy) / (h / 2)) ** 2 < 1
        m = mask.astype(np.float32)
        soft = rng.uniform(*R["patch_soft_px"])
        if soft > 0.3:
            m = cv2.GaussianBlur(m, (0, 0), soft)
        rho = rho * (1 - m) + np.float32(level) * m
    tex = rng.uniform(*R["texture"])
    drawn["texture"] = float(tex)
    if tex > 0:
        n = rng.standard_normal((rows // 8 + 2, cols // 8 + 2)).astype(np.float32)
        n = cv2.resize(n, (cols, rows), interpolation=cv2.INTER_CUBIC)
        rho += np.float32(tex) * n
    return np.clip(rho, 0.0, 1.5)


def random_photo(seed: int) -> Photo:
    """A random photograph of a laser line (see the module's docstring)."""
    R = PHOTO_RANGES
    rng = np.random.default_rng([seed, 2718])
    rows = int(rng.integers(R["rows"][0], R["rows"][1] + 1))
    cols = int(rng.integers(R["cols"][0], R["cols"][1] + 1))
    ambient = float(rng.uniform(*R["ambient_grey"]))
    drawn: dict = {}
    rho = _reflectance(rng, rows, cols, R, drawn)
    background = ambient * rho

    # The line's path: slant, a slow wave, steps; its stretch and gaps.
    r = np.arange(rows, dtype=np.float64)
    span = rng.uniform(*R["line_rows"])
    r0 = rng.uniform(0, 1 - span) * rows
    r1 = r0 + span * rows
    slope = rng.uniform(*R["line_slope"])
    wave = rng.uniform(*R["wave_px"])
    period = rng.uniform(*R["wave_period_rows"])
    phase = rng.uniform(0, 2 * np.pi)
    x = slope * (r - rows / 2) + wave * np.sin(2 * np.pi * r / period + phase)
    step_rows = np.sort(rng.uniform(r0, r1, int(rng.integers(R["steps"][0], R["steps"][1] + 1))))
    for sr in step_rows:
        x += np.where(r >= sr, rng.choice([-1, 1]) * rng.uniform(*R["step_px"]), 0.0)
    margin = 30.0
    lo, hi = x[int(r0):int(np.ceil(r1))].min(), x[int(r0):int(np.ceil(r1))].max()
    room = cols - 2 * margin - (hi - lo)
    if room < 0:   # too wide a path for the image: squeezed into it
        x = (x - lo) * (cols - 2 * margin) / max(hi - lo, 1e-9) + margin
    else:
        x = x - lo + margin + rng.uniform(0, room)
    present = (r >= r0) & (r < r1)
    gaps = []
    for _ in range(int(rng.integers(R["gaps"][0], R["gaps"][1] + 1))):
        g0 = rng.uniform(r0, r1)
        g1 = g0 + rng.uniform(*R["gap_rows"])
        gaps.append((g0, g1))
        present &= ~((r >= g0) & (r < g1))

    sigma = _loguni(rng, *R["line_sigma_px"])
    power = _loguni(rng, *R["line_peak_grey"])
    glow = rng.random() < R["glow_share"]
    glow_sigma = rng.uniform(*R["glow_sigma_px"])
    glow_ratio = rng.uniform(*R["glow_ratio"]) if glow else 0.0
    speckle = rng.uniform(*R["speckle"])
    gain = 1 + speckle * cv2.GaussianBlur(rng.standard_normal((rows, 1)).astype(np.float32),
                                          (0, 0), 3.0).ravel() * 2.0
    gain = np.clip(gain, 0.3, 2.0)

    # The line's light: the laser's power times the surface's reflectance
    # where it falls (dim on a black square), across each row at its slant.
    cc = np.arange(cols, dtype=np.float32)[None, :]
    xs = x.astype(np.float32)[:, None]
    s_row = np.float32(sigma * np.sqrt(1 + slope ** 2))
    ix = np.clip(np.rint(x).astype(int), 0, cols - 1)
    rho_line = np.clip(rho[np.arange(rows), ix], 0.0, 1.5)
    amp = (power * gain * rho_line * present).astype(np.float32)[:, None]
    line = amp * np.exp(-0.5 * ((cc - xs) / s_row) ** 2)
    if glow:
        line += amp * np.float32(glow_ratio) \
            * np.exp(-0.5 * ((cc - xs) / np.float32(glow_sigma)) ** 2)
    img = background + line
    blur = rng.uniform(*R["blur_px"])
    if blur > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    noise = rng.uniform(*R["noise_grey"])
    img = img + rng.standard_normal(img.shape).astype(np.float32) \
        * np.sqrt(np.float32(noise ** 2) + 0.02 * np.maximum(img, 0))
    img8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    quality = int(rng.integers(R["jpeg_quality"][0], R["jpeg_quality"][1] + 1))
    jpeg = rng.random() < R["jpeg_share"]
    if jpeg:
        ok, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, quality])
        img8 = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)

    # The reference.
    status = np.where(present, "LINE", "NOLINE").astype("<U6")
    peak = amp[:, 0]
    bg_at = background[np.arange(rows), ix]
    status[present & ((peak < SEEN_GREY) | (peak < SEEN_SNR * noise))] = "WEAK"
    status[present & (bg_at >= WASHED_GREY)] = "WASHED"
    # A background edge under the line pulls any centre: left out where the
    # background changes across +-2 line widths by half the line's peak.
    w = int(np.ceil(2 * s_row)) + 1
    left = background[np.arange(rows), np.clip(ix - w, 0, cols - 1)]
    right = background[np.arange(rows), np.clip(ix + w, 0, cols - 1)]
    status[(status == "LINE") & (np.abs(left - right) > 0.5 * np.maximum(peak, 1e-6))] = "ASYM"
    ends = np.zeros(rows, bool)
    change = np.flatnonzero(np.diff(present.astype(np.int8)) != 0)
    for e in list(change) + [int(s) for s in step_rows]:
        ends[max(e - END_ROWS, 0):e + END_ROWS + 2] = True
    status[(status == "LINE") & ends] = "EDGE"
    near_edge = (x < 3 * s_row) | (x > cols - 1 - 3 * s_row)
    status[(status == "LINE") & near_edge] = "EDGE"
    centre = np.where(status == "LINE", x, np.nan)
    saturated = (status == "LINE") & (bg_at + peak * (1 + glow_ratio) >= 255.0)
    params = {"seed": seed, "rows": rows, "cols": cols, "ambient": ambient, "sigma": sigma,
              "power": power, "glow_ratio": glow_ratio, "glow_sigma": glow_sigma,
              "noise": noise, "jpeg": jpeg, "quality": quality, "steps": len(step_rows),
              "gaps": len(gaps), "slope": slope, "wave": wave, **drawn}
    return Photo(img8, centre, status, saturated, params)
