"""One stereo frame -> one profile (stages.frame.profile.frame_profile) on renders
of the simulated demo rig, scored against the drum's truth."""
from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest

from stages.frame.detect import flags as F
from stages.frame.detect.classical import ClassicalParams, detect_line
from stages.evaluate import radial_errors
from stages.geometry import rot_z, turntable_frame
from stages.frame.profile import ProfileParams, camera_gap_edges, frame_profile
from stages.frame.rectify import rectify_points, stereo_rectification
from stages.render.presets import default_ambient, default_drum, preset
from stages.render.rig import CASE_MERGED, Ambient, make_renderer

FRAMES = 4
PARAMS = ClassicalParams()


def detector(image):
    return detect_line(image, PARAMS)


@lru_cache(maxsize=None)
def scan(ambient: str, seed: int):
    amb = Ambient.clean() if ambient == "clean" else default_ambient()
    ren = make_renderer(preset("demo", frames=FRAMES), default_drum(), amb, seed)
    return ren, stereo_rectification(ren.calib, ren.windows), turntable_frame(ren.calib)


def radial(ren, prof, k: int) -> np.ndarray:
    """Radial errors (rows,) of frame k's profile against the drum (NaN off it)."""
    theta = np.array([2 * np.pi * k / ren.rig.pulses_per_rev])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # NaN points off the drum
        return radial_errors(prof.xyz[None], theta, ren.vibration[k:k + 1], ren.drum)[0]


def profile_with(images, rect, world, dets):
    """The frame's profile with the detections ``dets`` (by camera) in place
    of the detector's."""
    return frame_profile(images["left"], images["right"], rect, world,
                         lambda img: dets["left" if img is images["left"] else "right"])


@lru_cache(maxsize=None)
def frame(ambient: str, seed: int, k: int):
    """(profile, radial errors (rows,), truth) of frame k."""
    ren, rect, world = scan(ambient, seed)
    images, truth = ren.render(k)
    prof = frame_profile(images["left"], images["right"], rect, world, detector)
    err = radial(ren, prof, k)
    return prof, err, truth


def merged_rows(ambient: str, seed: int, k: int) -> np.ndarray:
    """Rectified rows whose right-camera stored rows the simulator marks
    CASE_MERGED (through the true line centre of those rows)."""
    ren, rect, _ = scan(ambient, seed)
    _, _, truth = frame(ambient, seed, k)
    stored = np.flatnonzero(truth["cases_right"] & CASE_MERGED)
    assert stored.size > 0
    centre = truth["centre_right"].astype(np.float64)
    _, v = rectify_points(rect, "right", centre[stored], stored.astype(np.float64))
    v = v[np.isfinite(v)]
    assert v.size > 0
    return np.arange(int(np.ceil(v.min())), int(np.floor(v.max())) + 1)


def summary(err: np.ndarray) -> tuple[int, float, float]:
    ok = np.isfinite(err)
    return int(ok.sum()), float(np.sqrt(np.mean(err[ok] ** 2))), float(np.abs(err[ok]).max())


def _inner_rows(v: np.ndarray, clean, cam: str) -> np.ndarray:
    """The rectified rows ``v`` of a stretch where the clean frame has points,
    but for those near its ends and near a hole (the other camera's line must
    run on either side, ``lone_run_rows``)."""
    v = v[np.isfinite(v)]
    other = clean.u_right if cam == "left" else clean.u_left
    runs = np.convolve(np.isfinite(other), np.ones(25), mode="same") == 25
    inner = np.arange(int(np.ceil(v.min())) + 12, int(np.floor(v.max())) - 12)
    return inner[np.isfinite(clean.xyz[inner, 0]) & runs[inner]]


# -- a clean render -------------------------------------------------------------------------------
@pytest.mark.parametrize("k", range(FRAMES))
def test_clean_profile_is_accurate(k):
    prof, err, _ = frame("clean", 0, k)
    n, rms, worst = summary(err)
    assert n > 550, n                      # of 752 rows; the rest off the drum, in holes, at steps
    assert rms < 0.05, rms
    assert worst < 0.3, (worst, np.flatnonzero(np.abs(err) >= 0.3))
    assert np.all(prof.flags[np.isfinite(err)] & F.BLINDED == 0)


@pytest.mark.parametrize("ambient", ["clean", "thesis"])
def test_the_frames_plane_is_the_laser_sheet(ambient):
    """The simulated sheet is the turntable frame's y = 0 plane: the fitted
    plane passes through it where the drum is (the points span only a few mm
    in x, 250 mm from the axis, so the plane's distance from the turntable
    origin is not the measure)."""
    _, rect, (r_cw, t_cw) = scan(ambient, 0)
    x, z = np.meshgrid([240.0, 255.0], [0.0, 250.0])
    sheet = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=-1)
    sheet_rect = (sheet @ r_cw.T + t_cw) @ rect.R1.T
    for k in range(FRAMES):
        prof, _, _ = frame(ambient, 0, k)
        assert np.all(np.isfinite(prof.plane))
        n, d = prof.plane[:3], prof.plane[3]
        assert abs(np.linalg.norm(n) - 1) < 1e-9
        assert np.abs(sheet_rect @ n - d).max() < 0.02, (k, sheet_rect @ n - d)


def test_clean_profile_is_accurate_for_other_seeds():
    bad = []
    for seed in range(1, 6):
        for k in range(FRAMES):
            n, rms, worst = summary(frame("clean", seed, k)[1])
            if not (n > 550 and rms < 0.05 and worst < 0.3):
                bad.append((seed, k, n, round(rms, 3), round(worst, 3)))
    assert not bad, bad


# -- the thesis's ambient light ----------------------------------------------------------------------
@pytest.mark.parametrize("k", range(FRAMES))
def test_merged_highlight_rows_are_repaired_from_the_left_camera(k):
    """Where a highlight merges with the line in the right camera, the rows
    come out REPAIRED: the left camera's ray against the frame's laser plane."""
    prof, err, _ = frame("thesis", 0, k)
    rows = merged_rows("thesis", 0, k)
    assert rows.size >= 15
    not_repaired = rows[(prof.flags[rows] & F.REPAIRED) == 0]
    assert not_repaired.size == 0, (not_repaired, prof.flags[not_repaired])
    assert np.all(prof.flags[rows] & (F.HELD | F.SATURATED | F.BLINDED) == 0)
    assert np.all(np.isfinite(prof.xyz[rows]))
    assert np.all(np.isfinite(err[rows]))
    # One camera through the plane: about 2.7 mm per px of the left centre,
    # so the detector's noise (0.017 px rms) gives some 0.035-0.045 mm rms.
    assert np.sqrt(np.mean(err[rows] ** 2)) < 0.06


def test_merged_highlight_rows_have_no_gross_errors():
    # A repaired row rests on one camera (about 2.7 mm per px of its centre
    # through the plane on this rig), so single rows reach 0.1 mm from noise
    # alone (2.3 sigma); a gross error is several times that.
    bad = []
    for k in range(FRAMES):
        _, err, _ = frame("thesis", 0, k)
        rows = merged_rows("thesis", 0, k)
        over = rows[~(np.abs(err[rows]) < 0.2)]
        bad += [(k, int(r), round(float(err[r]), 3)) for r in over]
    assert not bad, bad


def test_thesis_profile_has_no_gross_errors():
    bad = []
    for k in range(FRAMES):
        n, rms, worst = summary(frame("thesis", 0, k)[1])
        if not (n > 550 and rms < 0.05 and worst < 0.3):
            bad.append((k, n, round(rms, 3), round(worst, 3)))
    assert not bad, bad


@pytest.mark.parametrize("ambient", ["clean", "thesis"])
def test_detector_reports_no_wrong_trusted_rows_on_renders(ambient):
    """No row the detector trusts (neither HELD nor SATURATED) is more than
    0.5 px from the simulator's true centre."""
    ren, _, _ = scan(ambient, 0)
    bad = []
    for k in range(FRAMES):
        images, truth = ren.render(k)
        for camera in ("left", "right"):
            det = detector(images[camera])
            err = det.centre - truth[f"centre_{camera}"]
            wrong = np.isfinite(err) & (np.abs(err) > 0.5) & ((det.flags & (F.HELD | F.SATURATED)) == 0)
            bad += [(k, camera, int(r), round(float(err[r]), 2), int(det.flags[r]))
                    for r in np.flatnonzero(wrong)]
    assert not bad, bad


def test_camera_gap_edges_read_the_partly_lit_rows():
    """A hole's edge crosses a row part way: that row's line is as much
    weaker, and the edge is placed below the row step from it."""
    from stages.frame.detect.classical import LineDetection
    from stages.frame.profile import camera_gap_edges
    rows = 120
    centre = np.full(rows, 200.0)
    peak = np.full(rows, 100.0)
    centre[50:71] = np.nan               # no line in rows 50..70
    peak[50:71] = 0.0
    peak[49] = 40.0                      # lit over its upper 0.4: the edge at 48.9
    peak[71] = 70.0                      # lit over its lower 0.7: the edge at 70.8
    det = LineDetection(centre, peak, np.ones(rows), np.zeros(rows, np.uint16))
    edges = {d: e for _, d, e in camera_gap_edges(det, 12.0)}
    floor = 0.5 * 12.0 / 100.0           # half the share an undetected row can have
    assert edges[1] == pytest.approx(48.9 + floor, abs=1e-9)
    assert edges[-1] == pytest.approx(70.8 - floor, abs=1e-9)
    # a line lit in full up to the gap: the edge half a row on
    peak[49], peak[71] = 100.0, 100.0
    edges = {d: e for _, d, e in camera_gap_edges(det, 12.0)}
    assert edges[1] == pytest.approx(49.5 + floor) and edges[-1] == pytest.approx(70.5 - floor)


def random_stretch(seed, shortest: int, longest: int):
    """A random frame of the thesis scan, both cameras' detections, a random
    camera and a stretch of ``shortest`` to ``longest`` rows inside its line:
    (rng, ren, rect, world, k, images, dets, cam, start, length); the rng
    goes on for the test's own draws."""
    rng = np.random.default_rng(seed)
    ren, rect, world = thesis_scan()
    k = int(rng.integers(ren.rig.pulses_per_rev))
    images, _ = ren.render(k)
    dets = {cam: detector(images[cam]) for cam in ("left", "right")}
    cam = ("left", "right")[int(rng.integers(2))]
    found = np.flatnonzero(np.isfinite(dets[cam].centre))
    length = int(rng.integers(shortest, longest))
    start = int(rng.integers(found[0], found[-1] - length))
    return rng, ren, rect, world, k, images, dets, cam, start, length


def biased(det, rows: slice, bias_px: float):
    """A detection with its centres moved by ``bias_px`` over ``rows``: the
    pull of a highlight one camera sees beside its line."""
    out = type(det)(det.centre.copy(), det.peak, det.width, det.flags, det.line_width_px,
                    det.seed_row)
    out.doubt = getattr(det, "doubt", None)
    out.centre[rows] += bias_px
    return out


def held_over(det, rows: slice):
    """A detection blinded over ``rows``: HELD there (a highlight covers its
    line), the rest as it was."""
    out = biased(det, slice(0, 0), 0.0)
    out.flags = det.flags.copy()
    out.flags[rows] |= F.HELD
    return out


@pytest.mark.parametrize("seed", range(6))
def test_one_camera_off_by_a_fraction_of_a_px_gives_no_wrong_points(seed):
    """One camera's centre a few tenths of a px to several px off over a
    stretch of rows: its stereo points lie within some um of the laser plane
    (0.015 mm per 0.3 px on the thesis rig, inside the old 0.15 mm
    tolerance), yet 0.1 mm or more off the surface. The cameras' agreement
    with the plane is judged in px, and such rows are taken from the other
    camera's ray or dropped, never kept wrong. Stretch, bias, camera and
    frame are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 15], 10, 300)
    bias = float(rng.uniform(0.3, 3.0)) * (1 if rng.random() < 0.5 else -1)
    dets[cam] = biased(dets[cam], slice(start, start + length), bias)
    prof = profile_with(images, rect, world, dets)
    err = radial(ren, prof, k)
    ok = np.isfinite(err)
    where = f"{cam} rows {start}..{start + length} off by {bias:+.2f} px, frame {k}"
    assert np.max(np.abs(err[ok])) < 0.1, where
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    assert ok.sum() >= 0.95 * np.isfinite(clean.xyz[:, 0]).sum(), where


def lost(det, rows: slice):
    """A detection without its line over ``rows`` (HOLE): a line too faint
    for this camera there, which fades out before them and in after them
    (its peak below 0.9 of the line's over the 5 rows either side). A line
    cut off in full brightness, dark between, is a hole's signature
    (``_hole_gap``), where the other camera's ray must continue the
    surface."""
    out = type(det)(det.centre.copy(), det.peak.copy(), det.width.copy(), det.flags.copy(),
                    det.line_width_px, det.seed_row)
    out.doubt = None if det.doubt is None else det.doubt.copy()
    fade = np.array([0.8, 0.7, 0.6, 0.5, 0.4])
    a, b = rows.start, rows.stop
    out.peak[max(a - 5, 0):a] *= fade[::-1][5 - min(a, 5):]
    out.peak[b:b + 5] *= fade[:max(min(5, out.peak.size - b), 0)]
    out.centre[rows] = np.nan
    out.peak[rows] = 0.0
    out.flags[rows] = F.HOLE
    if out.doubt is not None:
        out.doubt[rows] = np.nan
    return out


@pytest.mark.parametrize("seed", range(4))
def test_rows_one_camera_does_not_see_are_taken_from_the_other(seed):
    """One camera has no line over a stretch of rows (too faint for it)
    while the other's runs on through it: those rows come from the other
    camera's ray on the laser plane, none 0.1 mm off (before, a camera
    without a line blocked the repair, and the rows were holes). Stretch,
    camera and frame are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 16], 40, 400)
    _, v = rectify_points(rect, cam, dets[cam].centre[start:start + length],
                          np.arange(start, start + length, dtype=np.float64))
    dets[cam] = lost(dets[cam], slice(start, start + length))
    prof = profile_with(images, rect, world, dets)
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    err = radial(ren, prof, k)
    ok = np.isfinite(err)
    where = f"{cam} rows {start}..{start + length} without a line, frame {k}"
    assert np.max(np.abs(err[ok])) < 0.1, where
    inner = _inner_rows(v, clean, cam)
    assert inner.size > 0, where
    assert np.isfinite(prof.xyz[inner, 0]).mean() >= 0.9, where
    assert np.all(prof.flags[inner][np.isfinite(prof.xyz[inner, 0])] & F.REPAIRED), where


@pytest.mark.parametrize("seed", range(4))
def test_a_noisy_line_is_not_taken_where_the_other_camera_is_blinded(seed):
    """One camera blinded (HELD) over a stretch, the other's line there
    faint and noisy (its centres scattered by 0.25 to 0.6 px from row to
    row): no other camera checks those centres, so taking its rays on the
    plane gives points 0.1 mm and more off (before: the rays within reach
    of the surface around were taken). Stretch, camera, noise and frame
    are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 18], 60, 400)
    other = "right" if cam == "left" else "left"
    rows = slice(start, start + length)
    noisy = biased(dets[cam], rows, 0.0)
    noisy.centre[rows] += rng.normal(0.0, rng.uniform(0.25, 0.6), length)
    blind = held_over(dets[other], rows)
    dets[cam], dets[other] = noisy, blind
    prof = profile_with(images, rect, world, dets)
    err = radial(ren, prof, k)
    ok = np.isfinite(err)
    where = f"{cam} rows {start}..{start + length} noisy, {other} blinded, frame {k}"
    assert np.max(np.abs(err[ok])) < 0.1, where
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    assert ok.sum() >= np.isfinite(clean.xyz[:, 0]).sum() - length - 30, where


@pytest.mark.parametrize("seed", range(4))
def test_a_line_brightened_by_a_merged_highlight_is_not_taken_where_the_other_is_blinded(seed):
    """One camera blinded (HELD) over a stretch; inside it, the other's
    line brightened by a highlight merged with it (a hump of 20 to 80 rows,
    up to 2.5 to 4 times the line's peak), whose light pulls the centre
    towards it by its share of the light: (g - 1) / g of its offset (0.5
    to 0.8 px) where the line is g times as bright. Smooth from row to row,
    the pulled rays pass every continuity check and no other camera checks
    them: taken, they were 0.1 mm and more off. Stretch, hump, offset and
    frame are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 23], 150, 400)
    other = "right" if cam == "left" else "left"
    rows = slice(start, start + length)
    hump = int(rng.integers(20, 80))
    at = start + int(rng.integers(20, length - hump - 20))
    gain = 1.0 + (float(rng.uniform(2.5, 4.0)) - 1.0) * np.sin(np.pi * np.arange(hump) / hump)
    offset = float(rng.uniform(0.5, 0.8)) * rng.choice([-1, 1])
    bright = biased(dets[cam], rows, 0.0)
    bright.peak = dets[cam].peak.copy()
    bright.peak[at:at + hump] *= gain
    bright.centre[at:at + hump] += offset * (gain - 1.0) / gain
    blind = held_over(dets[other], rows)
    dets[cam], dets[other] = bright, blind
    prof = profile_with(images, rect, world, dets)
    err = radial(ren, prof, k)
    ok = np.isfinite(err)
    where = (f"{cam} rows {at}..{at + hump} brightened, pulled {offset:+.2f} px, {other} "
             f"blinded over {start}..{start + length}, frame {k}")
    assert np.max(np.abs(err[ok])) < 0.1, where
    # The rest of the blinded stretch is still repaired from the line.
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    assert ok.sum() >= np.isfinite(clean.xyz[:, 0]).sum() - hump - 40, where


@pytest.mark.parametrize("seed", range(4))
def test_where_the_cameras_disagree_the_brightened_line_is_the_one_pulled(seed):
    """Both cameras see the line; one's is brightened by a highlight merged
    with it (30 to 90 rows at 2.5 to 4 times its peak, ramped in and out
    over 15 rows) and pulled towards it by 0.2 to 0.4 px where brightest,
    in proportion to the added light. Pulled about as far as the laser
    plane's tolerance, some of those rows pass as stereo points pulled by
    half, and the surface around them is pulled with them: both cameras'
    rays lie near it, and the rows were lost. The brightened camera is the
    one pulled; the other's ray is taken there, none 0.1 mm off. Stretch,
    brightness, pull, camera and frame are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 24], 30, 90)
    g_max = float(rng.uniform(2.5, 4.0))
    ramp = np.minimum(np.minimum(np.arange(length) + 1, length - np.arange(length)) / 15.0, 1.0)
    gain = 1.0 + (g_max - 1.0) * np.sin(0.5 * np.pi * ramp) ** 2
    pull = float(rng.uniform(0.2, 0.4)) * rng.choice([-1, 1])
    rows = slice(start, start + length)
    bright = biased(dets[cam], slice(0, 0), 0.0)
    bright.peak = dets[cam].peak.copy()
    bright.peak[rows] *= gain
    bright.centre[rows] += pull * (gain - 1.0) / (g_max - 1.0)
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    dets[cam] = bright
    prof = profile_with(images, rect, world, dets)
    err = radial(ren, prof, k)
    ok = np.isfinite(err)
    where = f"{cam} rows {start}..{start + length} brightened, pulled {pull:+.2f} px, frame {k}"
    assert np.max(np.abs(err[ok])) < 0.1, where
    _, v = rectify_points(rect, cam, dets[cam].centre[rows],
                          np.arange(start, start + length, dtype=np.float64))
    inner = np.arange(int(np.ceil(np.nanmin(v))), int(np.floor(np.nanmax(v))) + 1)
    inner = inner[np.isfinite(clean.xyz[inner, 0])]
    assert np.isfinite(prof.xyz[inner, 0]).mean() >= 0.9, where


@lru_cache(maxsize=None)
def thesis_scan():
    """The thesis rig (0.3 px of column is about 0.1 mm of depth), clean."""
    ren = make_renderer(preset("thesis", frames=2500), default_drum(), Ambient.clean(), 3)
    return ren, stereo_rectification(ren.calib, ren.windows), turntable_frame(ren.calib)


def _in_holes(ren, xyz: np.ndarray, k: int) -> np.ndarray:
    """Which points lie where the true drum has a hole (off the surface)."""
    theta = 2 * np.pi * k / ren.rig.pulses_per_rev
    p = (xyz.astype(np.float64) - ren.vibration[k]) @ rot_z(-theta).T
    q = ren.drum.placement.to_design(p)
    r = ren.drum.radius(np.arctan2(q[:, 1], q[:, 0]), q[:, 2])
    return np.isfinite(xyz[:, 0]) & ~np.isfinite(r)


@pytest.mark.parametrize("seed", range(4))
def test_stray_light_one_camera_sees_in_a_hole_is_not_taken_for_the_surface(seed):
    """The laser sheet passes through a hole: neither camera can see it on
    the surface there. One camera finds a line in the hole's rows anyway
    (stray light near the line's column, a highlight it had merged with)
    while the other sees the hole, its line cut by the hole's edges on both
    sides: no point of the profile lies in the hole (before, the stray
    light's ray on the plane was taken, as for a line too faint for the
    other camera, and filled the hole's place). Hole, frame across it,
    camera and the stray light's offset are drawn at random."""
    rng = np.random.default_rng([seed, 19])
    ren, rect, world = thesis_scan()
    pulses = ren.rig.pulses_per_rev
    holes = [h for h in ren.drum.holes() if 30.0 < h["z_mm"] < 220.0]
    hole = holes[int(rng.integers(len(holes)))]
    k = (int(round(-hole["angle_deg"] / 360.0 * pulses)) + int(rng.integers(-2, 3))) % pulses
    images, _ = ren.render(k)
    dets = {cam: detector(images[cam]) for cam in ("left", "right")}
    stray = ("left", "right")[int(rng.integers(2))]
    det = dets[stray]
    row = ren.project_world(stray, np.array([[ren.drum.radius_mm, 0.0, hole["z_mm"]]]))[0, 1]
    found = np.isfinite(det.centre)
    a = int(row)
    while a > 0 and not found[a - 1]:
        a -= 1
    b = int(row)
    while b < found.size and not found[b]:
        b += 1
    where = f"{stray} sees stray light in the hole at {hole}, frame {k}, rows {a}..{b}"
    offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 1.2)
    where += f", {offset:+.2f} px off the line"
    assert 5 < b - a < 200 and not found[a:b].any(), where
    rows = np.arange(a, b)
    filled = biased(det, slice(0, 0), 0.0)
    filled.peak, filled.width = det.peak.copy(), det.width.copy()
    filled.flags = det.flags.copy()
    filled.centre[rows] = (np.interp(rows, [a - 1, b], det.centre[[a - 1, b]]) + offset
                           + rng.normal(0.0, 0.02, rows.size))
    filled.peak[rows] = np.median(det.peak[a - 12:a - 2])
    filled.width[rows] = np.median(det.width[a - 12:a - 2])
    filled.flags[rows] = 0
    if det.doubt is not None:
        filled.doubt = det.doubt.copy()
        filled.doubt[rows] = np.median(det.doubt[a - 12:a - 2])
    dets[stray] = filled
    prof = profile_with(images, rect, world, dets)
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    assert _in_holes(ren, prof.xyz, k).sum() <= _in_holes(ren, clean.xyz, k).sum(), where
    err = radial(ren, prof, k)
    assert np.nanmax(np.abs(err)) < 0.1, where


@pytest.mark.parametrize("seed", range(6))
def test_blinded_chain_follows_a_slanted_face_and_stops_at_a_jump(seed):
    """``_blinded_chain`` (where one camera is blinded, the other's rays
    that continue the profile row by row): across a slanted face (a
    chamfer) the ray's column moves by tenths of a px a row and levels off
    below it, smoothly over a few rows; where the camera's track steps onto
    a highlight it jumps by px at once. Continued at constant depth (within
    0.2 px a row), the chain stopped at the face and the rest of a long
    blinded stretch was lost (20 % of a random layout's profile). DOUBLE
    centres (``keep``) carry the chain on but are not taken. Slope, lengths
    and jump are drawn at random; depths in px of column (1 px a px)."""
    from stages.frame.profile import CHAIN_BEND_PX, CHAIN_GAP_ROWS, _blinded_chain
    rng = np.random.default_rng([seed, 22])
    n = 260
    slope = rng.uniform(0.3, 0.9) * rng.choice([-1, 1])
    face = int(rng.integers(8, 30))               # rows across the slanted face
    jump_at = int(rng.integers(170, 230))
    jump = rng.uniform(2.0, 6.0) * rng.choice([-1, 1])
    # The column's slope: 0, ramping up over 3 rows to ``slope`` from row 70,
    # back to 0 over 3 rows after the face.
    rate = np.zeros(n)
    rate[70:73] = slope * np.arange(1, 4) / 3
    rate[73:70 + face] = slope
    rate[70 + face:73 + face] = slope * np.arange(2, -1, -1) / 3
    z = 300.0 + np.cumsum(rate) + rng.normal(0.0, 0.02, n)
    z[jump_at:] += jump
    good = np.zeros(n, bool)
    good[:50] = True
    depth = np.where(good, z, np.nan)
    pts = np.stack([np.zeros(n), np.zeros(n), z], axis=1)
    px = pts.copy()
    px[:, 2] += 1.0
    ok = np.ones(n, bool)
    none = np.zeros(n, bool)
    blind = ~good
    keep = np.ones(n, bool)
    keep[120:124] = False                         # four DOUBLE rows
    take_l = np.zeros(n, bool)
    take_r = np.zeros(n, bool)
    _blinded_chain(good, depth, ok & ~good, none, keep, keep, none, blind, pts, pts, px, px,
                   z, np.full(n, np.nan), 0.2, CHAIN_GAP_ROWS, CHAIN_BEND_PX, take_l, take_r)
    expect = np.zeros(n, bool)
    expect[50:jump_at] = True
    expect[120:124] = False
    assert not take_r.any()
    wrong = np.flatnonzero(take_l != expect)
    assert wrong.size == 0, (wrong.tolist(), slope, face, jump_at, jump)


@pytest.mark.parametrize("seed", range(8))
def test_blinded_chain_crosses_a_stretch_both_cameras_lost_at_the_same_depth(seed):
    """One camera blinded over a long stretch, the other's line lost too
    over part of it (a highlight covers both there, or the line leaves its
    view): beyond that gap the chain goes on where the ray lies at the
    depth the profile had before it (within 0.2 px), and from there row by
    row (before, a gap of more than ``CHAIN_GAP_ROWS`` rows ended the chain,
    and the rest of the stretch, whose surface around is far, was lost). It
    does not go on where the ray beyond the gap steps off that depth (a
    highlight, a step of the surface it cannot tell), nor where the camera
    had a column in the gap that was not kept (seen and refused, not lost).
    Gap, step, noise and direction are drawn at random; depths in px of
    column (1 px a px)."""
    from stages.frame.profile import CHAIN_BEND_PX, CHAIN_GAP_ROWS, _blinded_chain
    rng = np.random.default_rng([seed, 24])
    n = 300
    z = 300.0 + rng.normal(0.0, float(rng.uniform(0.005, 0.03)), n)
    gap_a = int(rng.integers(60, 120))
    gap_b = gap_a + int(rng.integers(CHAIN_GAP_ROWS + 2, 80))
    step = float(rng.uniform(0.3, 3.0)) * rng.choice([-1, 1])
    good = np.zeros(n, bool)
    good[:40] = True
    if rng.random() < 0.5:        # the good points after the stretch instead
        good = good[::-1].copy()
        z = z[::-1].copy()
        gap_a, gap_b = n - gap_b, n - gap_a
    col = z.copy()
    col[gap_a:gap_b] = np.nan     # the ray's camera lost its line there
    pts = np.stack([np.zeros(n), np.zeros(n), col], axis=1)
    px = pts.copy()
    px[:, 2] += 1.0
    ok = np.isfinite(col) & ~good
    none = np.zeros(n, bool)
    blind = ~good
    keep = np.ones(n, bool)
    depth = np.where(good, z, np.nan)

    def chain(pts, u, ok):
        take_l = np.zeros(n, bool)
        take_r = np.zeros(n, bool)
        _blinded_chain(good, depth, ok, none, keep, keep, none, blind, pts, pts, px, px,
                       u, np.full(n, np.nan), 0.2, CHAIN_GAP_ROWS, CHAIN_BEND_PX, take_l,
                       take_r)
        assert not take_r.any()
        return take_l

    take = chain(pts, col, ok)
    where = (gap_a, gap_b, step)
    assert np.array_equal(take, ok), where
    # A step beyond the gap: nothing after it.
    stepped = pts.copy()
    far = np.arange(n) >= gap_b if good[0] else np.arange(n) < gap_a
    stepped[far, 2] += step
    take = chain(stepped, col, ok)
    assert not take[far].any() and np.array_equal(take[~far], ok[~far]), where
    # A column in the gap that was refused: nothing after it either.
    seen = col.copy()
    seen[(gap_a + gap_b) // 2] = 300.0
    take = chain(pts, seen, ok)
    assert not take[far].any() and np.array_equal(take[~far], ok[~far]), where


def _pixel_gauss(x: np.ndarray, c: float, s: float) -> np.ndarray:
    """A unit-height Gaussian of sigma ``s`` integrated over each pixel."""
    from scipy.special import erf
    k = np.sqrt(2) * s
    return 0.5 * (erf((x + 0.5 - c) / k) - erf((x - 0.5 - c) / k)) * np.sqrt(2 * np.pi) * s


@pytest.mark.parametrize("seed", range(4))
def test_a_line_beside_a_narrow_highlight_is_told_from_a_diffused_line(seed):
    """One camera sees a narrow highlight as bright as its line and as wide,
    2.6 to 4 px beside it, over a stretch of rows: the row reads as the two
    halves of a diffused line (DOUBLE), whose centre is their average, half
    the distance off the line. The detector gives both components
    (``LineDetection.split``) and the route takes the one the other camera
    agrees with on the laser plane: the chosen track is on the line (within
    1 px) on most of the stretch, and no point of the frame is 0.1 mm off.
    (Before, the track kept the average, 1.3 px and more off.) Stretch,
    side, distance, brightness and frame are drawn at random."""
    from stages.frame.profile import frame_tracks
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 21], 80, 300)
    det = dets[cam]
    img = images[cam].astype(np.float64)
    scale = 257.0 if images[cam].dtype == np.uint16 else 1.0
    x = np.arange(img.shape[1], dtype=np.float64)
    side = 1 if rng.random() < 0.5 else -1
    dist = float(rng.uniform(2.6, 4.0))
    ratio = float(rng.uniform(0.8, 1.2))
    rows = [r for r in range(start, start + length)
            if np.isfinite(det.centre[r]) and det.flags[r] == 0]
    for r in rows:
        img[r] += scale * ratio * det.peak[r] * _pixel_gauss(x, det.centre[r] + side * dist,
                                                             det.width[r])
    top = np.iinfo(images[cam].dtype).max
    images = dict(images)
    images[cam] = np.clip(np.rint(img), 0, top).astype(images[cam].dtype)
    truth = det.centre.copy()
    prof, *tracks = frame_tracks(images["left"], images["right"], rect, world, detector)
    track = tracks[0 if cam == "left" else 1]
    where = f"{cam} rows {start}..{start + length}, highlight {side * dist:+.2f} px " \
            f"x{ratio:.2f}, frame {k}"
    on = np.abs(track.centre[rows] - truth[rows]) <= 1.0
    assert on.mean() >= 0.8, where
    err = radial(ren, prof, k)
    assert np.nanmax(np.abs(err)) < 0.1, where


@pytest.mark.parametrize("seed", range(4))
def test_a_double_ray_is_not_taken_where_the_other_camera_is_held(seed):
    """One camera fits two close peaks as one (DOUBLE) over a stretch where
    the other is HELD (a highlight covers its line there): a DOUBLE centre is
    a diffused line's average or a line and a highlight beside it averaged,
    and with stray light about in the other camera nothing tells which; no
    row there is taken from the DOUBLE camera's ray (before, they were, a
    tenth of a mm off where the average was not the line). Stretch, camera
    and frame are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 22], 40, 300)
    other = "right" if cam == "left" else "left"
    rows = slice(start, start + length)
    dets[other] = held_over(dets[other], rows)
    dbl = held_over(dets[cam], slice(0, 0))
    dbl.flags[rows] |= F.DOUBLE
    dets[cam] = dbl
    prof = profile_with(images, rect, world, dets)
    _, v = rectify_points(rect, cam, dets[cam].centre[rows],
                          np.arange(start, start + length, dtype=np.float64))
    v = v[np.isfinite(v)]
    inner = np.arange(int(np.ceil(v.min())) + 2, int(np.floor(v.max())) - 2)
    assert inner.size > 0
    where = f"{cam} DOUBLE, {other} HELD over rows {start}..{start + length}, frame {k}"
    assert not np.any(prof.flags[inner] & F.REPAIRED), where


def faint_cut(det, rows: slice, rng, floor: float):
    """A detection whose line is faint about ``rows`` and lost over them
    (HOLE): over the 40 rows either side its peak flickers about 1.2 to 1.6
    times the detection floor ``floor``, row to row by 20 to 30 % of it (a
    dim line in noise), and the rows just outside the gap read as fully lit
    (as a faint line's last rows do by chance), so that the gap has a hole's
    edges at both ends (``camera_gap_edges``)."""
    out = type(det)(det.centre.copy(), det.peak.copy(), det.width.copy(), det.flags.copy(),
                    det.line_width_px, det.seed_row)
    out.doubt = None if det.doubt is None else det.doubt.copy()
    a, b = rows.start, rows.stop
    amp = floor * float(rng.uniform(1.2, 1.6))
    sigma = amp * float(rng.uniform(0.2, 0.3))
    for lo, hi in ((max(a - 40, 0), a), (b, min(b + 40, out.peak.size))):
        out.peak[lo:hi] = np.maximum(amp + rng.normal(0.0, sigma, hi - lo), floor)
    out.peak[a - 1] = out.peak[b] = 1.2 * amp
    out.centre[rows] = np.nan
    out.peak[rows] = 0.0
    out.flags[rows] = F.HOLE
    if out.doubt is not None:
        out.doubt[rows] = np.nan
    return out


@pytest.mark.parametrize("seed", range(4))
def test_a_faint_line_that_drops_out_is_not_taken_for_a_hole(seed):
    """One camera's line is faint (a peak 1.2 to 1.6 times the detection
    floor, flickering by a fifth or more) and drops out of detection over a
    stretch while the other's runs on: a line that close to the floor stops
    where it merely dims, and its last rows read as fully lit by chance, so
    the stop has a hole's edges without being a hole's. Those rows come from
    the other camera's ray on the laser plane, none 0.1 mm off (before, the
    gap was taken for a hole and the other camera's line there for stray
    light, and the rows were holes). Stretch, camera, brightness, flicker
    and frame are drawn at random."""
    rng, ren, rect, world, k, images, dets, cam, start, length = random_stretch(
        [seed, 23], 40, 300)
    _, v = rectify_points(rect, cam, dets[cam].centre[start:start + length],
                          np.arange(start, start + length, dtype=np.float64))
    floor = ProfileParams().edge_floor_grey
    faint = faint_cut(dets[cam], slice(start, start + length), rng, floor)
    assert len(camera_gap_edges(faint, floor)) >= 2
    dets[cam] = faint
    prof = profile_with(images, rect, world, dets)
    clean = frame_profile(images["left"], images["right"], rect, world, detector)
    err = radial(ren, prof, k)
    ok = np.isfinite(err)
    where = f"{cam} rows {start}..{start + length} faint and lost, frame {k}"
    assert np.max(np.abs(err[ok])) < 0.1, where
    inner = _inner_rows(v, clean, cam)
    assert inner.size > 0, where
    assert np.isfinite(prof.xyz[inner, 0]).mean() >= 0.9, where
