"""The defect map a quality engineer reads: the part unrolled, its deviation
from the golden in colour, defects outlined and named, axes in deg and mm.

The colour scale is diverging and centred on zero, as the deviation maps of
CloudCompare and ZEISS INSPECT: blue into the surface, red out of it, white
at nominal; the tolerance band (the product's defect depth limit) is marked
on the colour bar. A partial scan shows only the sector it covered.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np


@dataclass(frozen=True)
class MapStyle:
    """Scale and layout.

    Attributes
    ----------
    range_mm:
        The colour bar spans -range..+range (mm), at least twice the
        tolerance; beyond it the end colours.
    px_per_mm:
        Output pixels per mm of surface (both axes).
    max_width_px:
        Widest plot (px); a longer circumference is scaled down.
    min_plot_px:
        Least plot width and height (px).
    margin_left_px, margin_bottom_px, margin_top_px:
        Room for the height axis, the angle axis and the labels above (px).
    bar_px:
        Width of the colour bar and its labels (px).
    font_scale:
        cv2 Hershey font scale of all text.
    min_tick_gap_px:
        Least distance between two tick labels on an axis or the colour bar,
        so that they never overprint.
    no_data_bgr:
        Colour of bins without data (holes, blinded stretches).
    """

    range_mm: float = 0.1
    px_per_mm: float = 1.0
    max_width_px: int = 2400
    min_plot_px: int = 64
    margin_left_px: int = 56
    margin_bottom_px: int = 40
    margin_top_px: int = 22
    bar_px: int = 120
    font_scale: float = 0.4
    min_tick_gap_px: int = 16
    no_data_bgr: tuple[int, int, int] = (150, 150, 150)


_FONT = cv2.FONT_HERSHEY_SIMPLEX
_INK = (0, 0, 0)


def diverging_bgr(x: np.ndarray) -> np.ndarray:
    """Blue (-1) -> white (0) -> red (+1) for ``x`` in [-1, 1] (clipped):
    uint8 BGR of shape ``x.shape + (3,)``."""
    x = np.clip(np.asarray(x, np.float64), -1.0, 1.0)
    blue = np.array([170.0, 60.0, 20.0])   # BGR of the deepest dent
    red = np.array([30.0, 30.0, 190.0])    # BGR of the highest bump
    white = np.array([255.0, 255.0, 255.0])
    t = np.abs(x)[..., None]
    end = np.where(x[..., None] < 0, blue, red)
    return np.rint(white + (end - white) * t).astype(np.uint8)


def scanned_sector(covered: np.ndarray) -> tuple[int, int]:
    """(first bin, number of bins) of the shortest run of angle bins, going
    round the turn, that holds every covered bin (the whole turn if all or
    none are covered)."""
    covered = np.asarray(covered, bool)
    n = covered.size
    if covered.all() or not covered.any():
        return 0, n
    # the longest circular run of uncovered bins is what lies outside
    gaps = ~covered
    best_len, best_end, run = 0, 0, 0
    for i in range(2 * n):
        run = run + 1 if gaps[i % n] else 0
        if run > best_len:
            best_len, best_end = min(run, n), i
    start = (best_end + 1) % n
    return start, n - best_len


def _nice_step(span: float, room_px: float, gap_px: float) -> float:
    """A 1-2-5 tick step over ``span`` with ticks at least ``gap_px`` apart."""
    most = max(int(room_px // gap_px), 1)
    raw = span / most
    mag = 10.0 ** np.floor(np.log10(raw)) if raw > 0 else 1.0
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * mag >= raw:
            return m * mag
    return 10.0 * mag


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float,
          colour=_INK, anchor: str = "left") -> None:
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, 1)
    if anchor == "centre":
        x -= w // 2
    elif anchor == "right":
        x -= w
    x = int(np.clip(x, 0, img.shape[1] - w - 1))
    y = int(np.clip(y, h + 1, img.shape[0] - 2))
    cv2.putText(img, text, (x, y), _FONT, scale, colour, 1, cv2.LINE_AA)


def render_defect_map(dev: np.ndarray, labels: np.ndarray, defects: list, arc_mm_per_frame: float,
                      z_step_mm: float, style: MapStyle = MapStyle(),
                      angle_deg: np.ndarray | None = None, z_mm: np.ndarray | None = None,
                      tolerance_mm: float | None = None) -> np.ndarray:
    """A BGR uint8 image of the deviation map.

    Parameters
    ----------
    dev:
        (n_angle, n_z) signed deviation (mm, + outward), NaN where no data.
    labels:
        (n_angle, n_z) defect labels (0 none), as from ``stages.part.defects``.
    defects:
        Objects with ``label``, ``kind`` and ``depth_mm``.
    arc_mm_per_frame, z_step_mm:
        The grid (mm per angle bin, mm per height bin).
    style:
        Scale and layout.
    angle_deg, z_mm:
        (n_angle,) and (n_z,) the bins' part-frame angles (deg) and heights
        (mm) for the axes; default bin i at ``i * 360 / n_angle`` deg and
        bin j at ``(j + 0.5) * z_step_mm``.
    tolerance_mm:
        The depth limit marked on the colour bar as the band ±tolerance;
        None for no band.

    The angle runs left to right, height bottom to top, as the part is seen
    unrolled; only the angle bins of the scanned sector are drawn.
    """
    n_a, n_z = dev.shape
    angle_deg = (np.arange(n_a) * 360.0 / n_a if angle_deg is None
                 else np.asarray(angle_deg, np.float64))
    z_mm = ((np.arange(n_z) + 0.5) * z_step_mm if z_mm is None
            else np.asarray(z_mm, np.float64))
    start, count = scanned_sector(np.isfinite(dev).any(axis=1))
    idx = (start + np.arange(count)) % n_a
    dev, labels = dev[idx], labels[idx]
    step_deg = 360.0 / n_a
    a0 = float(angle_deg[start])
    span_deg = count * step_deg

    width = int(np.clip(round(count * arc_mm_per_frame * style.px_per_mm), style.min_plot_px,
                        style.max_width_px))
    scale = width / max(count * arc_mm_per_frame, 1e-9)  # px per mm, both axes
    height = int(max(round(n_z * z_step_mm * scale), style.min_plot_px))
    # The scale reaches at least twice the tolerance, so the band shows.
    if tolerance_mm is not None and tolerance_mm > 0:
        style = replace(style, range_mm=max(style.range_mm, 2.0 * tolerance_mm))
    grid = dev.T[::-1]  # rows top (high z) to bottom
    plot = diverging_bgr(np.nan_to_num(grid, nan=0.0) / style.range_mm)
    plot[np.isnan(grid)] = style.no_data_bgr
    plot = cv2.resize(plot, (width, height), interpolation=cv2.INTER_AREA)
    lab = cv2.resize(labels.T[::-1].astype(np.int32), (width, height),
                     interpolation=cv2.INTER_NEAREST)

    L, B, T = style.margin_left_px, style.margin_bottom_px, style.margin_top_px
    img = np.full((T + height + B, L + width + style.bar_px, 3), 255, np.uint8)
    img[T:T + height, L:L + width] = plot
    cv2.rectangle(img, (L - 1, T - 1), (L + width, T + height), _INK, 1)
    fs = style.font_scale

    # angle axis (deg), ticks at whole steps of the sector
    tick = _nice_step(span_deg, width, 4 * style.min_tick_gap_px)
    first = np.ceil(a0 / tick) * tick
    for v in np.arange(first, a0 + span_deg + 1e-9, tick):
        x = L + int(round((v - a0) / span_deg * width))
        cv2.line(img, (x, T + height), (x, T + height + 4), _INK, 1)
        _text(img, f"{v % 360:g}", x, T + height + 16, fs, anchor="centre")
    _text(img, "angle (deg)", L + width // 2, T + height + 34, fs, anchor="centre")
    # height axis (mm)
    z_lo, z_hi = float(z_mm[0] - z_step_mm / 2), float(z_mm[-1] + z_step_mm / 2)
    ztick = _nice_step(z_hi - z_lo, height, 2 * style.min_tick_gap_px)
    for v in np.arange(np.ceil(z_lo / ztick) * ztick, z_hi + 1e-9, ztick):
        y = T + height - int(round((v - z_lo) / (z_hi - z_lo) * height))
        cv2.line(img, (L - 5, y), (L - 1, y), _INK, 1)
        _text(img, f"{v:g}", L - 7, y + 4, fs, anchor="right")
    _text(img, "z (mm)", 2, T - 8, fs)

    # defects: outline, box and a whole label inside the image
    for d in defects:
        mask = (lab == d.label).astype(np.uint8)
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contours = [c + np.array([L, T]) for c in contours]
        cv2.drawContours(img, contours, -1, _INK, 2)
        x, y, w, h = cv2.boundingRect(np.vstack(contours))
        cv2.rectangle(img, (x - 3, y - 3), (x + w + 3, y + h + 3), _INK, 1)
        text = f"{d.label} {d.kind} {d.depth_mm:+.3f} mm"
        (tw, th), _ = cv2.getTextSize(text, _FONT, fs, 1)
        tx = int(np.clip(x, L, L + width - tw - 2))
        ty = y - 6 if y - 6 - th >= T else y + h + th + 6
        cv2.rectangle(img, (tx - 1, ty - th - 2), (tx + tw + 1, ty + 3), (255, 255, 255), -1)
        _text(img, text, tx, ty, fs)

    _colour_bar(img, L + width + 12, T, height, style, tolerance_mm)
    return img


def _colour_bar(img: np.ndarray, x0: int, top: int, height: int, style: MapStyle,
                tolerance_mm: float | None) -> None:
    """The colour bar at ``x0``: ramp, ticks in mm far enough apart not to
    overprint, and the tolerance band bracketed."""
    r = style.range_mm
    values = np.linspace(r, -r, height)
    img[top:top + height, x0:x0 + 16] = diverging_bgr(values / r)[:, None, :]
    cv2.rectangle(img, (x0 - 1, top - 1), (x0 + 16, top + height), _INK, 1)

    def y_of(v: float) -> int:
        return top + int(round((r - v) / (2 * r) * (height - 1)))

    fs = style.font_scale
    step = _nice_step(2 * r, height, style.min_tick_gap_px)
    for v in np.arange(-np.floor(r / step) * step, r + 1e-12, step):
        y = y_of(v)
        cv2.line(img, (x0 + 16, y), (x0 + 20, y), _INK, 1)
        _text(img, f"{v:+.2f}" if abs(v) > 1e-12 else "0", x0 + 23, y + 4, fs)
    _text(img, "dev (mm)", x0 - 4, top - 8, fs)
    if tolerance_mm is not None and 0 < tolerance_mm < r:
        ya, yb = y_of(tolerance_mm), y_of(-tolerance_mm)
        xb = x0 + 72
        cv2.line(img, (x0 - 4, ya), (x0 + 20, ya), _INK, 1)
        cv2.line(img, (x0 - 4, yb), (x0 + 20, yb), _INK, 1)
        cv2.line(img, (xb, ya), (xb, yb), _INK, 1)
        cv2.line(img, (xb - 4, ya), (xb, ya), _INK, 1)
        cv2.line(img, (xb - 4, yb), (xb, yb), _INK, 1)
        _text(img, "tol", xb + 3, (ya + yb) // 2 - 2, fs)
        _text(img, f"{tolerance_mm:g}", xb + 3, (ya + yb) // 2 + 12, fs)
