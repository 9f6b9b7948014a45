"""The line extractor on a handful of random scene layouts
(``stages.render.rig.random_layout``) through the whole per-frame route, and
on images that once crashed it. The full run over 50 layouts is
``benchmarks/robust.py``."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.robust import evaluate_layout, longest_run
from stages.frame.detect import flags as F
from stages.frame.detect.classical import detect_line
from stages.render.rig import RANDOM_RANGES, Ambient, random_layout

#: Layouts of the benchmark's list where the old greedy tracker lost the
#: line for hundreds of crisp rows (1001, 1004, 1041) and one it handled.
LAYOUTS = (1001, 1004, 1041, 1010)


def test_random_layouts_span_the_ranges():
    """Over many seeds the layouts reach across the ranges chosen for them:
    highlights merged and beside, narrow and broad, saturating, short and
    long; the line dim and bright, narrow and wide."""
    hs = [h for s in range(40) for h in random_layout(s)["highlights"] if h.rows[1] - h.rows[0]
          > 10 / 3008]
    offs = np.array([h.offset_px for h in hs])
    fwhm = np.array([h.sigma_px * 2.3548 for h in hs])
    peak = np.array([h.peak for h in hs])
    ext = np.array([(h.rows[1] - h.rows[0]) * 3008 for h in hs])
    assert (np.abs(offs) < 4).any() and (np.abs(offs) > 30).any()
    assert fwhm.min() < 3 and fwhm.max() > 40 and peak.max() > 255 and peak.min() < 60
    assert ext.min() < 40 and ext.max() > 900
    gains = np.concatenate([sh.gain for s in range(40) for sh in random_layout(s)["shapes"]])
    assert gains.min() >= RANDOM_RANGES["line_gain"][0] and gains.max() <= 1.0
    assert random_layout(7) == random_layout(7) and random_layout(7) != random_layout(8)


@pytest.mark.parametrize("seed", LAYOUTS)
def test_line_is_kept_on_random_layouts(seed):
    r = evaluate_layout(seed, detect_line, frames=1)
    # The greedy tracker's figures on these layouts (2 frames): coverage
    # 64.6, 80.7, 63.5, 100.6 %; crisp runs missed 874, 933, 898, 0 rows.
    # Layout 1001's right camera has a faint, noisy stretch that the left
    # camera's blinded rows were repaired from: since repairs need a steady
    # line (``ProfileParams.repair_noise_px``) its first frame has 96.1 %
    # (above 97 % before), with fewer points 0.1 mm off (2 frames: 0.236 ->
    # 0.108 %).
    assert r["coverage"] > (0.96 if seed == 1001 else 0.97), r


def test_a_long_blinded_stretch_across_the_top_chamfer_is_repaired():
    """Layout 1048 of the benchmark's list: the right camera's line is under
    a saturated highlight for some 800 rows from the drum's top chamfer
    down, the left camera's line runs clean through it. The repair from the
    left camera's rays, continued row by row at constant depth, stopped at
    the chamfer (its column moves 0.6 px a row there): 89.7 % of the first
    frame's rows. Along the column's slope it goes on. (Above 97 % with 17
    rows of a merged highlight's hump on the left camera's line, each 0.1
    mm or more off, which are not repaired since
    ``ProfileParams.repair_bright_ratio``: 96.9 %.)"""
    r = evaluate_layout(1048, detect_line, frames=1)
    assert r["coverage"] > 0.965, r


@pytest.mark.parametrize("seed", [
    1001, 1041, 1010,
    pytest.param(1004, marks=pytest.mark.xfail(strict=True, reason=(
        "detector gap: in the left camera the line (60-120 grey) sits 10 px beside a "
        "clipped broad highlight (FWHM 13 px, peak 272) for about 470 rows, on its steep "
        "flank, where the smoothed row has a shoulder but no local maximum: no candidate, "
        "the rows are HELD (the right camera repairs them on the laser plane)"))),
])
def test_no_long_crisp_stretch_is_missed(seed):
    r = evaluate_layout(seed, detect_line, frames=1)
    assert r["crisp_run"] < 60, r


def test_longest_run():
    assert longest_run(np.array([0, 1, 1, 0, 1, 1, 1, 0], bool)) == 3
    assert longest_run(np.zeros(4, bool)) == 0


@pytest.mark.parametrize("image", [
    np.zeros((40, 30), np.uint8),                       # black
    np.full((40, 30), 255, np.uint8),                   # all clipped
    np.full((40, 3), 90, np.uint8),                     # too narrow to search
    np.where(np.arange(30) == 15, 200.0, np.nan)[None, :].repeat(40, 0),  # float with NaN
], ids=["black", "clipped", "narrow", "float-nan"])
def test_degenerate_images_do_not_crash(image):
    det = detect_line(image)
    assert det.centre.shape == (40,)
    found = np.isfinite(det.centre)
    assert np.all(det.flags[~found] & (F.HOLE | F.HELD))


PHOTOS = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "laser-lines"


@pytest.mark.skipif(not PHOTOS.is_dir(), reason="no shared/data/laser-lines")
def test_every_channel_of_the_real_photographs_runs():
    """The greedy tracker raised ``ValueError: cannot convert float NaN to
    integer`` on the blue channel of two of these photographs."""
    import cv2
    for png in sorted(PHOTOS.glob("*.png")):
        photo = cv2.imread(str(png))
        for plane in (*cv2.split(photo), cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY)):
            det = detect_line(np.ascontiguousarray(plane))
            assert det.centre.shape == (photo.shape[0],)


HORUS = PHOTOS.parent / "horus-laser"


@pytest.mark.skipif(not HORUS.is_dir(), reason="no shared/data/horus-laser")
def test_saturated_line_of_the_horus_photograph_is_kept():
    """The Horus scanner's line on a plaster bust is saturated with a wide
    glow over long stretches. A per-row cost on clipped candidates made a
    gap cheaper than the line there (84.5 % of reference rows within 1 px,
    ``benchmarks/horus.py``): a clipped peak pays only against an unclipped
    rival near it, and a plateau wider than the scan's probe is a
    candidate. Two height steps lit together on a few rows were skipped
    (92.3 %) until a step with both places lit on up to a line width of
    rows counted as one."""
    import cv2
    from benchmarks.horus import reference_centres
    photo = cv2.imread(str(HORUS / "laser.png"))
    background = cv2.imread(str(HORUS / "laser_background.png"))
    red = np.ascontiguousarray(photo[:, :, 2])
    clean = np.clip(red.astype(np.int16) - background[:, :, 2].astype(np.int16), 0, 255)
    det = detect_line(red)
    ref = reference_centres(clean, 60.0, int(np.ceil(3 * det.line_width_px)))
    has = np.isfinite(ref)
    assert np.mean(np.abs(det.centre[has] - ref[has]) <= 1.0) >= 0.97


def test_the_second_track_is_taken_where_the_other_camera_repairs_the_best():
    """Layout 1042: the left camera's best track follows a straight
    highlight beside the line for 382 crisp rows; its second track is on the
    line. The right camera's ray on the laser plane repaired those rows, so
    the frame route saw nothing lost and never tried the second track
    (coverage 96.98 % over 2 frames once the cameras' disagreement was judged
    in px); rows repaired where the cameras disagree count as lost to
    stereo, and the swap turns them into stereo points."""
    r = evaluate_layout(1042, detect_line, frames=1)
    assert r["route_run"] < 8 and r["crisp_run"] > 300, r
    assert r["coverage"] > 0.99 and r["gross"] < 0.002, r


def test_a_long_blinded_stretch_is_repaired_from_the_other_camera():
    """Layout 1048: a clipped highlight blinds the right camera for about
    800 rows over which the surface's depth changes by millimetres. The
    depth interpolated between the good points at the stretch's ends
    rejected the left camera's (correct) rays on the laser plane: coverage
    70.3 % on this frame without the row-by-row continuation. The rays that
    continue the profile row by row from the kept points are taken."""
    r = evaluate_layout(1048, detect_line, frames=1)
    assert r["coverage"] > 0.85 and r["gross"] < 0.015, r


def test_no_repair_where_the_laser_plane_is_loosely_known():
    """Layout 1026: the left camera follows a highlight over the flange's
    rows, 8 mm nearer than the drum, where the right camera's ray is taken
    on the laser plane. The good stereo points lie nearly all at the
    drum's depth, so the plane's tilt is known loosely: with a perfect
    column (0.03 px) those points were 0.08 to 0.1 mm off (1.8 % of this
    frame's points 0.1 mm or more off, before). The repair is made only where the plane's
    block-jackknife standard error moves the point by at most 0.1 px."""
    r = evaluate_layout(1026, detect_line, frames=1)
    assert r["gross"] < 0.005, r
