"""The scan's laser plane as every frame's prior (``stages.frame.laserplane``):
synthetic scans of a drum's profile -- one straight line on the sheet, a
flange's 8 mm step over a few per cent of its rows -- with disparity noise
along the left camera's ray, on random seeds over ranges fixed here."""
from __future__ import annotations

import numpy as np

from stages.frame.laserplane import (PRIOR_ANGLE_DEG, fit_plane, plane_angle_deg,
                                     prior_offset, sample_frames, scan_plane)

#: The rectified thesis rig: the left camera at the origin, the right one
#: ``BASELINE`` mm along x, the sheet half way between them, along the axes.
BASELINE = 130.0
CAMERAS = np.array([[0.0, 0.0, 0.0], [BASELINE, 0.0, 0.0]])
SHEET = np.array([1.0, 0.0, 0.0, BASELINE / 2])
SEEDS = range(24)
FRAMES = 12


def _profile(rng: np.random.Generator, flange: bool, sigma: float, rows: int = 2400,
             depth: float | None = None) -> np.ndarray:
    """One frame's stereo points: a straight line on the sheet at a random
    depth (or ``depth``), the flange's step at its top (seen or not: its
    rows untrusted), each point moved along the left camera's ray by
    N(0, sigma) (mm)."""
    y = np.linspace(-115.0, 135.0, rows)
    z = np.full(rows, rng.uniform(430.0, 470.0) if depth is None else depth)
    top = int(rng.uniform(0.03, 0.08) * rows)
    z[:top] -= 8.0
    p = np.stack([np.full(rows, SHEET[3]), y, z], axis=-1)
    if not flange:
        p = p[top:]
    ray = p / np.linalg.norm(p, axis=1, keepdims=True)
    return p + ray * rng.normal(0.0, sigma, p.shape[0])[:, None]


def _scan(seed: int) -> list[np.ndarray]:
    """A scan's frames: the flange seen in some, lost in others (at least
    three of each)."""
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(0.05, 0.2)
    seen = rng.random(FRAMES) < rng.uniform(0.3, 0.7)
    seen[:3], seen[3:6] = True, False
    rng.shuffle(seen)
    return [_profile(rng, bool(s), sigma) for s in seen]


def _planes(fits) -> np.ndarray:
    return np.array([[*f[0], f[1]] if f is not None else [np.nan] * 4 for f in fits])


def test_frames_turn_about_their_line_without_the_prior_and_keep_the_sheet_with_it():
    turned_own = 0
    worst = 0.0
    for seed in SEEDS:
        frames = _scan(seed)
        own = _planes([fit_plane(p, cameras=CAMERAS) for p in frames])
        # turned, or turned so far towards the left camera that both do not see
        # it at a slant (then the frame has no plane of its own)
        turned_own += int(max(plane_angle_deg(p, SHEET) if np.isfinite(p[0]) else 90.0
                              for p in own) > 2.0)
        scan = scan_plane(own, frames)
        assert scan is not None and scan.frames == int(np.isfinite(own[:, 0]).sum()) >= 3
        assert plane_angle_deg(scan.plane, SHEET) <= 0.2, seed
        with_prior = _planes([fit_plane(p, cameras=CAMERAS, prior=(scan.plane[:3], scan.plane[3]))
                              for p in frames])
        worst = max(worst, max(plane_angle_deg(p, SHEET) for p in with_prior))
    # The frames that lost the flange turn by degrees on their own ...
    assert turned_own == len(SEEDS)
    # ... and none does with the scan's plane.
    assert worst <= 0.2


def test_a_frame_keeps_its_own_plane_near_the_prior_or_where_it_holds_clearly_more():
    rng = np.random.default_rng(7)
    for _ in range(20):
        pts = _profile(rng, True, rng.uniform(0.05, 0.2))
        own = fit_plane(pts, cameras=CAMERAS)
        # a prior turned a little from it about the line: the own plane stays
        turn = np.radians(rng.uniform(-0.8, 0.8) * PRIOR_ANGLE_DEG)
        c, s = np.cos(turn), np.sin(turn)
        near = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ own[0]
        got = fit_plane(pts, cameras=CAMERAS, prior=(near, float(near @ [SHEET[3], 0, 450])))
        np.testing.assert_array_equal(got[0], own[0])
        assert got[1] == own[1]
        # a prior of another rig (tilted by degrees, offset by millimetres)
        # holds few of the points: the own plane stays
        far = np.array([np.cos(0.1), np.sin(0.1), 0.0])
        got = fit_plane(pts, cameras=CAMERAS, prior=(far, float(far @ [SHEET[3] + 3, 0, 450])))
        np.testing.assert_array_equal(got[0], own[0])


def test_the_prior_offset_is_found_at_the_lines_mode_not_between_two():
    """A stretch one camera follows off the line puts a second mode of
    offsets beside the line's, here 0.05 to 0.1 mm off (more than twice the
    consensus tolerance, 0.02 mm: closer ones are not told apart): the
    offset is the line's."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        n = 2000
        off = rng.normal(0.0, 0.004, n)
        side = slice(0, int(rng.uniform(0.1, 0.35) * n))
        off[side] += rng.uniform(0.05, 0.1)
        d0 = rng.uniform(-0.05, 0.05)      # the prior's own offset, a little off
        pts = np.stack([65.0 + off, rng.uniform(-100, 100, n), np.full(n, 450.0)], axis=-1)
        d = prior_offset(pts, np.array([1.0, 0.0, 0.0]), 65.0 + d0, 0.1)
        assert abs(d - 65.0) <= 0.002


def test_scan_plane_needs_frames_with_planes():
    rng = np.random.default_rng(3)
    frames = [_profile(rng, True, 0.1) for _ in range(4)]
    planes = _planes([fit_plane(p, cameras=CAMERAS) for p in frames])
    planes[1:] = np.nan
    assert scan_plane(planes, frames) is None
    assert scan_plane(planes[:1], frames[:1], min_frames=1) is not None


def test_sample_frames_spread_over_the_scan():
    assert sample_frames(2500, 24) == sorted(set(sample_frames(2500, 24)))
    picks = sample_frames(2500, 24)
    assert len(picks) == 24 and picks[0] == 0 and picks[-1] == 2499
    assert np.ptp(np.diff(picks)) <= 1
    assert sample_frames(6, 24) == list(range(6))
    assert sample_frames(100, 0) == [] and sample_frames(0, 24) == []


def _turned(rng: np.random.Generator, z0: float, deg: float) -> np.ndarray:
    """The sheet turned by ``deg`` about the profile's line (along y, at
    depth ``z0``, without the flange's step), as (n, d)."""
    a = np.radians(deg)
    n = np.array([np.cos(a), 0.0, np.sin(a)])
    return np.array([*n, n @ np.array([SHEET[3], 0.0, z0])])


def test_frames_that_turn_alike_do_not_outvote_the_sheet():
    """Every frame sees the same highlight merged with its line in one
    camera (a drum of revolution before a fixed light), so the frames whose
    own fit follows it turn alike, by tenths of a degree about the profile,
    and cluster as tightly as the frames that keep the sheet, and
    outnumber them. Within the tolerance the turned planes hold the
    flange's step as well as the sheet (8 mm off the line, it moves by
    less than 0.1 mm); at half of it they lose it. The scan's plane is the
    sheet's (before, the turned cluster won by its count). Turn, counts,
    depth, flange and noise are drawn at random."""
    for seed in SEEDS:
        rng = np.random.default_rng([seed, 31])
        sigma = rng.uniform(0.02, 0.1)
        kept = int(rng.integers(3, 6))
        turned = kept + int(rng.integers(1, 4))
        deg = rng.uniform(0.4, 0.6) * rng.choice([-1.0, 1.0])
        depth = rng.uniform(430.0, 470.0)    # one drum: every frame's line at one depth
        frames, planes = [], []
        for i in range(kept + turned):
            p = _profile(rng, True, sigma, depth=depth)
            z0 = float(np.median(p[:, 2]))
            jitter = rng.normal(0.0, 0.01)
            planes.append(_turned(rng, z0, jitter if i < kept else deg + jitter))
            frames.append(p)
        scan = scan_plane(np.array(planes), frames)
        assert scan is not None
        where = f"seed {seed}: {kept} frames on the sheet, {turned} turned {deg:+.2f} deg"
        assert plane_angle_deg(scan.plane, SHEET) <= 0.1, where


def _pulled(rng: np.random.Generator, flange: bool, sigma: float, share: float,
            depth: float) -> np.ndarray:
    """``_profile`` where the left camera follows a highlight merged with
    its line over the last ``share`` of the rows: its centre pulled by a
    growing amount, so that those stereo points move along the right
    camera's rays (its column is the line's), 0.3 to 2 mm. They lie on the
    plane through the line and the right camera's centre."""
    p = _profile(rng, flange, sigma, depth=depth)
    start = int((1.0 - share) * p.shape[0])
    ray = p[start:] - CAMERAS[1]
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    p[start:] += ray * np.linspace(0.3, 2.0, p.shape[0] - start)[:, None]
    return p


def test_a_plane_through_one_camera_does_not_outvote_the_sheet():
    """Every frame of a drum of revolution before a fixed light has the
    left camera's line pulled by a merged highlight over a third of the
    rows: those stereo points lie on the plane through the line and the
    right camera's centre (turned from the sheet by the triangulation's
    half angle), which holds more of every frame's points than the sheet
    (without the pulled stretch; with the flange's step where seen), and
    the frames that lost the flange turn onto it on their own. The scan's
    plane is the sheet's (without the cameras' slant test the turned
    planes won by their points), and a frame with it as prior takes it in
    place of its own turned plane (which held more of its points). Noise,
    depth and the pulled share are drawn at random."""
    for seed in range(12):
        rng = np.random.default_rng([seed, 47])
        sigma = rng.uniform(0.01, 0.03)
        depth = rng.uniform(430.0, 470.0)
        share = rng.uniform(0.25, 0.4)
        seen = np.zeros(FRAMES, bool)
        seen[:int(rng.integers(3, 5))] = True
        frames = [_pulled(rng, bool(s), sigma, share, depth) for s in seen]
        # the frames' planes, the turned ones as fitted without the cameras'
        # slant test (with it such a frame has none of its own)
        own = _planes([fit_plane(p, cameras=CAMERAS) or fit_plane(p, cameras=None)
                       for p in frames])
        turned = [plane_angle_deg(p, SHEET) > 5.0 for p in own]
        where = f"seed {seed}: {sum(turned)} of {FRAMES} own planes turned"
        assert sum(turned) > FRAMES // 2, where
        scan = scan_plane(own, frames, cameras=CAMERAS)
        assert scan is not None and plane_angle_deg(scan.plane, SHEET) <= 0.1, where
        assert plane_angle_deg(scan_plane(own, frames).plane, SHEET) > 5.0, where
        prior = (scan.plane[:3], scan.plane[3])
        for p, t in zip(frames, turned):
            got = fit_plane(p, cameras=CAMERAS, prior=prior)
            assert plane_angle_deg(np.array([*got[0], got[1]]), SHEET) <= 0.1, where
            if t:
                # ... which without the test the frame kept
                kept = fit_plane(p, cameras=None, prior=prior)
                assert plane_angle_deg(np.array([*kept[0], kept[1]]), SHEET) > 5.0, where


def test_a_frame_without_a_prior_has_no_plane_rather_than_one_through_a_camera():
    """``_pulled`` frames on their own (no prior): those that keep the
    flange's step fit the sheet; those that lost it fit the plane through
    the line and the right camera's centre (it holds more of their points
    than any plane both cameras see at a slant), which the cameras' slant
    test now turns down: such a frame has no plane of its own (before, it
    kept the turned plane, 7-9 deg off the sheet). Without the cameras the
    turned planes are still fitted. Noise, depth and the pulled share are
    drawn at random."""
    for seed in range(12):
        rng = np.random.default_rng([seed, 53])
        sigma = rng.uniform(0.01, 0.03)
        depth = rng.uniform(430.0, 470.0)
        share = rng.uniform(0.25, 0.4)
        for flange in (True, False):
            p = _pulled(rng, flange, sigma, share, depth)
            where = f"seed {seed}, flange {flange}"
            got = fit_plane(p, cameras=CAMERAS)
            if flange:
                assert got is not None, where
            if got is not None:
                assert plane_angle_deg(np.array([*got[0], got[1]]), SHEET) <= 0.1, where
            if not flange:
                assert got is None, where
                free = fit_plane(p, cameras=None)
                assert plane_angle_deg(np.array([*free[0], free[1]]), SHEET) > 5.0, where
