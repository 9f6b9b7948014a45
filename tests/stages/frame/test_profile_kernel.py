"""The compiled per-frame kernel (``stages.frame.profile.frame_profile``)
against the numpy route it replaced (``profile_reference``), frame by frame
with the same detections: thesis and demo renders with highlights and
holes, seeds and frames drawn over fixed ranges."""
from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from stages.frame.detect.classical import ClassicalParams, detect_line
from stages.frame.profile import camera_gap_edges, frame_geometry, frame_profile
from stages.frame.rectify import (rectification_map, rectify_points, rectify_points_mapped,
                                  stereo_rectification)
from stages.evaluate import laser_sheet
from stages.geometry import turntable_frame
from stages.render.presets import default_ambient, default_drum, preset
from stages.render.rig import make_renderer

sys.path.insert(0, str(Path(__file__).parent))
import profile_reference as ref  # noqa: E402

#: Frames drawn at random per (preset, seed): over a turn, holes and
#: highlights come and go.
CASES = [("thesis", s) for s in (1, 2)] + [("demo", s) for s in (3, 4, 5)]
FRAMES_PER_CASE = 3
PARAMS = ClassicalParams()


def detector(image):
    return detect_line(image, PARAMS)


@lru_cache(maxsize=None)
def rig(name: str, seed: int):
    pulses = 2500 if name == "thesis" else 400
    ren = make_renderer(preset(name, frames=pulses), default_drum(), default_ambient(), seed)
    rect = stereo_rectification(ren.calib, ren.windows)
    world = turntable_frame(ren.calib)
    return ren, rect, world, frame_geometry(rect, world), pulses


@pytest.mark.parametrize("name,seed", CASES)
def test_kernel_equals_the_numpy_route(name, seed):
    ren, rect, world, geo, pulses = rig(name, seed)
    frames = np.random.default_rng(seed).choice(pulses, FRAMES_PER_CASE, replace=False)
    for k in frames:
        images, _ = ren.render(int(k))
        new = frame_profile(images["left"], images["right"], rect, world, detector,
                            geometry=geo)
        old = ref.frame_profile(images["left"], images["right"], rect, world, detector)
        where = f"{name} seed {seed} frame {k}"
        np.testing.assert_array_equal(np.isnan(new.xyz), np.isnan(old.xyz), err_msg=where)
        np.testing.assert_allclose(new.xyz, old.xyz, atol=1e-6, rtol=0, err_msg=where)
        np.testing.assert_array_equal(new.flags, old.flags, err_msg=where)
        np.testing.assert_allclose(new.u_left, old.u_left, atol=1e-4, rtol=0, err_msg=where)
        np.testing.assert_allclose(new.u_right, old.u_right, atol=1e-4, rtol=0, err_msg=where)
        np.testing.assert_allclose(new.plane, old.plane, atol=1e-9, rtol=0, err_msg=where)
        np.testing.assert_allclose(new.reference, old.reference, atol=1e-6, rtol=0,
                                   err_msg=where)
        np.testing.assert_allclose(new.edge, old.edge, atol=1e-6, rtol=0, err_msg=where)
        assert np.isfinite(new.xyz[:, 0]).sum() > 100, where


def test_camera_gap_edges_equal_the_numpy_route():
    rng = np.random.default_rng(17)
    for _ in range(200):
        rows = int(rng.integers(30, 300))
        centre = rng.uniform(0, 400, rows)
        peak = rng.uniform(0, 120, rows)
        for _ in range(int(rng.integers(0, 6))):      # gaps of random place and length
            a = int(rng.integers(0, rows))
            centre[a:a + int(rng.integers(1, 30))] = np.nan
        peak[rng.random(rows) < 0.3] = 100.0           # rows lit in full
        det = ref.LineDetection(centre, peak, np.ones(rows), np.zeros(rows, np.uint16))
        assert camera_gap_edges(det, 12.0) == ref.camera_gap_edges(det, 12.0)


def test_mapped_rectification_equals_rectify_points():
    _, rect, _, _, _ = rig("thesis", 1)
    rmap = rectification_map(rect)
    rng = np.random.default_rng(3)
    for camera in ("left", "right"):
        cols, rows = rng.uniform(-3, 483, 5000), rng.uniform(-3, 3011, 5000)
        cols[::50] = np.nan
        u0, v0 = rectify_points(rect, camera, cols, rows)
        u1, v1 = rectify_points_mapped(rmap, camera, cols, rows)
        np.testing.assert_allclose(u1, u0, atol=1e-9, rtol=0)
        np.testing.assert_allclose(v1, v0, atol=1e-9, rtol=0)


@pytest.mark.parametrize("name,seed", CASES)
def test_edge_row_equals_the_numpy_route(name, seed):
    from stages.frame.vibration import edge_row
    ren, _, _, _, pulses = rig(name, seed)
    frames = np.random.default_rng(100 + seed).choice(pulses, 2 * FRAMES_PER_CASE, replace=False)
    for k in frames:
        images, _ = ren.render(int(k))
        line = detector(images["left"]).centre
        new, old = edge_row(images["left"], line), ref.edge_row(images["left"], line)
        assert np.isfinite(old)
        assert new == pytest.approx(old, abs=1e-9), (name, seed, k)


def _turned(plane: np.ndarray, deg: float, shift_mm: float = 0.0) -> np.ndarray:
    """``plane`` turned by ``deg`` about the rectified y axis (the drum's
    profile runs along it) about the point of the sheet 450 mm ahead."""
    a = np.radians(deg)
    rot = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    n = rot @ plane[:3]
    at = plane[3] * plane[:3] + np.array([0.0, 0.0, 450.0])
    at -= (plane[:3] @ at - plane[3]) * plane[:3]
    return np.array([*n, float(n @ at) + shift_mm])


@pytest.mark.parametrize("name,seed", CASES[:3])
def test_kernel_equals_the_numpy_route_with_a_prior(name, seed):
    """With the scan's plane as a prior, near the frame's own plane (kept),
    turned by a degree or two (weighed at the loose tolerance: the flange
    tells, and the own plane is kept; with no margin asked of the prior, its
    normal with a refitted offset) and far off (not held)."""
    from stages.frame.profile import ProfileParams
    ren, rect, world, geo, pulses = rig(name, seed)
    sheet = laser_sheet(rect.R1, world)
    frames = np.random.default_rng(200 + seed).choice(pulses, 2, replace=False)
    took = 0
    for k in frames:
        images, _ = ren.render(int(k))
        priors = (sheet, _turned(sheet, 1.0, 0.03), _turned(sheet, -2.0), _turned(sheet, 6.0, 3.0))
        for prior, margin in [(p, m) for p in priors for m in (0.05, 1.0)]:
            new = frame_profile(images["left"], images["right"], rect, world, detector,
                                ProfileParams(prior_margin=margin), geometry=geo, prior=prior)
            old = ref.frame_profile(images["left"], images["right"], rect, world, detector,
                                    ref.ProfileParams(prior_margin=margin), prior=prior)
            where = f"{name} seed {seed} frame {k} prior {prior} margin {margin}"
            np.testing.assert_array_equal(np.isnan(new.xyz), np.isnan(old.xyz), err_msg=where)
            np.testing.assert_allclose(new.xyz, old.xyz, atol=1e-6, rtol=0, err_msg=where)
            np.testing.assert_array_equal(new.flags, old.flags, err_msg=where)
            np.testing.assert_allclose(new.plane, old.plane, atol=1e-9, rtol=0, err_msg=where)
            took += bool(np.all(new.plane[:3] == prior[:3]))
    assert took > 0   # the prior's normal was taken somewhere


def _same_profiles(p, q, where):
    for f in ("xyz", "flags", "u_left", "u_right", "plane", "reference", "edge"):
        np.testing.assert_array_equal(getattr(p, f), getattr(q, f), err_msg=f"{where}: {f}")


@pytest.mark.parametrize("name,seed", [("thesis", 1), ("demo", 3)])
def test_routes_of_tries_with_the_rectified_points_kept_equal_fresh_routes(name, seed):
    # ``choose_tracks`` tries pairs that differ from the first pair on a
    # stretch of rows; the route keeps each camera's rectified points and
    # rectifies only the rows that changed. Every try must route as if
    # rectified afresh, to the bit, as must the pair ``frame_tracks`` keeps.
    from stages.frame.profile import (ProfileParams, _route, frame_tracks, splice,
                                      take_split)
    from stages.frame.vibration import edge_row

    ren, rect, world, geo, pulses = rig(name, seed)
    params = ProfileParams()
    rng = np.random.default_rng(seed)
    for k in rng.choice(pulses, 2, replace=False):
        images, _ = ren.render(int(k))
        best = [detector(images["left"]), detector(images["right"])]
        edge = float(edge_row(images["left"], best[0].centre) + rect.windows["left"][1])
        known: dict = {}
        _same_profiles(_route(*best, geo, params, edge, None, known),
                       _route(*best, geo, params, edge), f"{name} {k} first")
        rows = best[0].centre.size
        for trial in range(4):
            cam = trial % 2
            a = int(rng.integers(0, rows - 50))
            b = a + int(rng.integers(8, 400))
            tried = list(best)
            if trial < 2 and best[cam].alternative is not None:
                tried[cam] = splice(best[cam], best[cam].alternative, a, b)
            else:
                # Centres moved by a px on a stretch (as a split component would).
                tried[cam] = take_split(best[cam], np.arange(0), 0)
                tried[cam].centre[a:b] += 1.0
            where = f"{name} frame {k} try {trial}"
            _same_profiles(_route(*tried, geo, params, edge, None, known),
                           _route(*tried, geo, params, edge), where)
        kept, det_l, det_r = frame_tracks(images["left"], images["right"], rect, world,
                                          detector, params, geo)
        edge = float(edge_row(images["left"], det_l.centre) + rect.windows["left"][1])
        _same_profiles(kept, _route(det_l, det_r, geo, params, edge), f"{name} {k} kept")


def test_kernel_plane_fit_equals_fit_plane_where_one_camera_is_pulled():
    """``_fit_plane`` against ``laserplane.fit_plane`` without a prior on
    test_laserplane's frames with a stretch pulled along the right camera's
    rays: the same plane where the refit keeps both cameras' slant, none
    where it turns onto the plane through the right camera."""
    from stages.frame.laserplane import fit_plane
    from stages.frame.profile import _fit_plane
    import test_laserplane as tl
    none = 0
    for seed in range(6):
        rng = np.random.default_rng([seed, 59])
        for flange in (True, False):
            p = tl._pulled(rng, flange, rng.uniform(0.01, 0.03), rng.uniform(0.25, 0.4),
                           rng.uniform(430.0, 470.0))
            plane = np.full(4, np.nan)
            ok = _fit_plane(np.ascontiguousarray(p), p.shape[0], 3, 3.0, 50, plane,
                            tl.BASELINE, 0.25, np.full(4, np.nan), 0.1, 0.05, 0.75)
            want = fit_plane(p, cameras=tl.CAMERAS)
            assert ok == (want is not None), (seed, flange)
            none += want is None
            if ok:
                np.testing.assert_allclose(plane, [*want[0], want[1]], atol=1e-9, rtol=0)
    assert none > 0
