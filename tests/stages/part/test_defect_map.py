"""The defect map: axes, whole labels, a diverging scale centred on zero with
the tolerance band, tick labels apart, and a partial scan's sector only."""
from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np

from stages.part.defect_map import (MapStyle, _nice_step, diverging_bgr, render_defect_map,
                                    scanned_sector)

N_A, N_Z, ARC, DZ = 400, 338, 3.89, 0.74


def _scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    dev = rng.normal(0, 0.01, (N_A, N_Z))
    labels = np.zeros((N_A, N_Z), np.int32)
    dev[385:399, 150:180] -= 0.2   # at the right end of the turn
    labels[385:399, 150:180] = 1
    return dev, labels, [SimpleNamespace(label=1, kind="scratch", depth_mm=-0.2)]


def test_the_scale_is_diverging_and_centred_on_zero():
    c = diverging_bgr(np.array([-1.0, -0.5, 0.0, 0.5, 1.0]))
    assert tuple(c[2]) == (255, 255, 255)                 # nominal is white
    assert c[0, 0] > c[0, 2] and c[4, 2] > c[4, 0]          # blue in, red out
    assert abs(int(c[1].sum()) - int(c[3].sum())) < 60     # symmetric lightness
    assert (np.diff(c[:3, 1].astype(int)) > 0).all()       # no rainbow: one hue a side


def test_the_label_is_whole_and_inside_the_image():
    """'1 scratch -0.200 mm' on a defect at the turn's right end: the label's
    white box lies inside the plot (it was cut off: '1 scrat')."""
    dev, labels, defects = _scene()
    style = MapStyle()
    img = render_defect_map(dev, labels, defects, ARC, DZ, style, tolerance_mm=0.02)
    width = int(np.clip(round(N_A * ARC), style.min_plot_px, style.max_width_px))
    assert img.shape[1] == style.margin_left_px + width + style.bar_px
    plot = img[style.margin_top_px:-style.margin_bottom_px,
               style.margin_left_px:style.margin_left_px + width]
    # the whole label, as cv2 draws it, is found in the plot
    text = "1 scratch -0.200 mm"
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, style.font_scale, 1)
    stamp = np.full((th + base + 4, tw + 4, 3), 255, np.uint8)
    cv2.putText(stamp, text, (2, th + 2), cv2.FONT_HERSHEY_SIMPLEX, style.font_scale, (0, 0, 0),
                1, cv2.LINE_AA)
    score = cv2.matchTemplate(plot, stamp, cv2.TM_CCOEFF_NORMED).max()
    assert score > 0.9, score


def test_tick_steps_keep_labels_apart():
    for span, room in ((360.0, 1555), (54.0, 210), (0.4, 250), (250.0, 250), (0.2, 64)):
        step = _nice_step(span, room, 16)
        assert room / (span / step) >= 16, (span, room, step)


def test_a_partial_scan_shows_its_sector_only():
    dev, labels, defects = _scene()
    sector = np.zeros(N_A, bool)
    sector[340:] = True
    sector[:20] = True    # 54 deg across the turn's start
    dev[~sector] = np.nan
    assert scanned_sector(sector) == (340, 80)
    full = render_defect_map(*_scene(), ARC, DZ)
    part = render_defect_map(dev, labels, defects, ARC, DZ)
    style = MapStyle()
    assert part.shape[1] - style.margin_left_px - style.bar_px == round(80 * ARC)
    assert part.shape[1] < full.shape[1] / 3
    plot = part[style.margin_top_px:-style.margin_bottom_px,
                style.margin_left_px:part.shape[1] - style.bar_px]
    grey = (plot == np.array(style.no_data_bgr, np.uint8)).all(axis=2)
    assert grey.mean() < 0.01  # not 360 degrees mostly grey
