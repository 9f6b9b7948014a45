"""The defect map a quality engineer reads: deviation in colour, defects
outlined and numbered, a colour bar in mm (nominal-actual comparison style)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class MapStyle:
    """Scale and layout (mm, px)."""

    range_mm: float = 0.1          # colour bar spans -range..+range
    px_per_mm: float = 1.0         # output pixels per mm of surface (both axes)
    max_width_px: int = 2400
    bar_px: int = 60


def render_defect_map(dev: np.ndarray, labels: np.ndarray, defects: list, arc_mm_per_frame: float,
                      z_step_mm: float, style: MapStyle = MapStyle()) -> np.ndarray:
    """A BGR uint8 image of the deviation map.

    Parameters
    ----------
    dev:
        (frames, n_z) signed deviation (mm), NaN where no data (grey).
    labels:
        (frames, n_z) defect labels (0 none), as from ``stages.part.defects``.
    defects:
        Objects with ``label``, ``kind`` and ``depth_mm``.
    arc_mm_per_frame, z_step_mm:
        The grid (mm per frame, mm per height bin).

    The circumference runs left to right (frame 0 at the left), height bottom
    to top, as the part is seen unrolled.
    """
    frames, n_z = dev.shape
    width = int(np.clip(round(frames * arc_mm_per_frame * style.px_per_mm), 64, style.max_width_px))
    height = int(max(round(n_z * z_step_mm * style.px_per_mm * width /
                           max(frames * arc_mm_per_frame * style.px_per_mm, 1)), 64))
    norm = np.clip((dev.T[::-1] + style.range_mm) / (2 * style.range_mm), 0, 1)
    grey = np.nan_to_num(norm, nan=0.5)
    img = cv2.applyColorMap((grey * 255).astype(np.uint8), cv2.COLORMAP_JET)
    img[np.isnan(dev.T[::-1])] = (96, 96, 96)
    img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    lab = cv2.resize(labels.T[::-1].astype(np.int32), (width, height),
                     interpolation=cv2.INTER_NEAREST)
    for d in defects:
        mask = (lab == d.label).astype(np.uint8)
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, (255, 255, 255), 2)
        x, y, w, h = cv2.boundingRect(np.vstack(contours))
        cv2.rectangle(img, (x - 3, y - 3), (x + w + 3, y + h + 3), (0, 0, 0), 1)
        cv2.putText(img, f"{d.label} {d.kind} {d.depth_mm:+.3f}", (x, max(y - 6, 12)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return np.hstack([img, _colour_bar(height, style)])


def _colour_bar(height: int, style: MapStyle) -> np.ndarray:
    ramp = np.linspace(255, 0, height).astype(np.uint8)[:, None].repeat(16, axis=1)
    bar = np.full((height, style.bar_px, 3), 255, np.uint8)
    bar[:, 4:20] = cv2.applyColorMap(ramp, cv2.COLORMAP_JET)
    for frac, value in ((0.0, style.range_mm), (0.5, 0.0), (1.0, -style.range_mm)):
        y = int(np.clip(frac * (height - 1), 10, height - 4))
        cv2.putText(bar, f"{value:+.2f}", (21, y), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1,
                    cv2.LINE_AA)
    cv2.putText(bar, "mm", (24, height // 2 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1,
                cv2.LINE_AA)
    return bar
