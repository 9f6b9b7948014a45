"""The simulated rig: its images, and its ground truth checked against the
images and the geometry it claims to render.

Most checks use the ``demo`` preset (752 x 128 px windows, ~0.02 s a frame);
the flange checks render one ``thesis`` frame (~0.2 s).
"""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from stages.camera import project
from stages.geometry import rot_z, turntable_frame, world_to_camera
from stages.render.drum import Defect, DrumSpec, Placement, surface_radius_part
from stages.render.presets import default_ambient, default_drum, preset
from stages.render.rig import (CASE_BESIDE, CASE_BROAD, CASE_DIM, CASE_DOUBLE, CASE_HOLE,
                               CASE_JUMP, CASE_MERGED, CASE_NAMES, CASE_PSEUDO, THESIS_FOCAL_PX,
                               Ambient, Renderer, make_renderer)

FRAMES = 4
RIG = preset("demo", frames=FRAMES)
SEED = 11
#: No noise: what a frame would look like with a perfect sensor (only the
#: quantisation to grey levels is left).
QUIET = {"read_noise": 0.0, "shot_gain": 0.0}
HIGHLIGHT_CASES = CASE_BESIDE | CASE_MERGED | CASE_BROAD
EFFECT_CASES = {"double": CASE_DOUBLE, "pseudo": CASE_PSEUDO, "dim": CASE_DIM}


def renderer(drum: DrumSpec | None = None, ambient: Ambient | None = None, seed: int = SEED,
             **rig) -> Renderer:
    return make_renderer(preset("demo", frames=FRAMES, **rig) if rig else RIG,
                         drum or default_drum(), ambient or Ambient.clean(), seed)


def theta(ren: Renderer, k: int) -> float:
    return 2 * np.pi * k / ren.rig.pulses_per_rev


def to_part(ren: Renderer, k: int, points: np.ndarray) -> np.ndarray:
    """Turntable-frame points of frame k back into the part frame: undo the
    frame's vibration, then its rotation Rz(theta_k)."""
    return (points - ren.vibration[k]) @ rot_z(theta(ren, k))


def band_mask(rows: int, band: tuple[float, float]) -> np.ndarray:
    frac = np.arange(rows) / rows
    return (frac >= band[0]) & (frac < band[1])


@pytest.fixture(scope="module")
def clean_frames():
    ren = renderer()
    return ren, [ren.render(k) for k in range(FRAMES)]


@pytest.fixture(scope="module")
def thesis_frame():
    drum = default_drum()
    ren = make_renderer(preset("thesis", frames=1), drum, Ambient.clean(), SEED)
    return ren, ren.render(0)


# -- images -----------------------------------------------------------------------

def test_same_seed_same_bytes_other_seed_differs():
    a = renderer(ambient=default_ambient(), seed=5)
    b = renderer(ambient=default_ambient(), seed=5)
    c = renderer(ambient=default_ambient(), seed=6)
    b.render(0)                                # what was rendered before does not matter
    (ia, ta), (ib, tb), (ic, _) = a.render(2), b.render(2), c.render(2)
    for cam in ("left", "right"):
        assert ia[cam].tobytes() == ib[cam].tobytes()
        assert ia[cam].tobytes() != ic[cam].tobytes()
    for name in ta:
        assert ta[name].tobytes() == tb[name].tobytes()
    assert a.render(1)[0]["left"].tobytes() != ia["left"].tobytes()   # frames differ too


@pytest.mark.parametrize("bit_depth, dtype", [(8, np.uint8), (16, np.uint16)])
def test_images_have_the_stored_window_shape_and_dtype(bit_depth, dtype):
    ren = renderer(ambient=default_ambient(), bit_depth=bit_depth)
    width, height = ren.rig.image_size
    assert ren.shape == (height, ren.rig.window_width_px)
    images, truth = ren.render(0)
    assert set(images) == {"left", "right"}
    for cam, image in images.items():
        assert image.shape == ren.shape
        assert image.dtype == dtype
        x0, y0 = ren.windows[cam]
        assert 0 <= x0 and x0 + ren.shape[1] <= width and 0 <= y0 and y0 + ren.shape[0] <= height
        # The line is in the window (the window was placed around it).
        assert np.nanmin(truth[f"centre_{cam}"]) > 0
        assert np.nanmax(truth[f"centre_{cam}"]) < ren.shape[1] - 1
    if bit_depth == 16:
        assert images["left"].max() > 255       # the full 16-bit range is used


def test_windows_are_where_calibration_applies():
    ren = renderer()
    points = np.array([[247.5, 0.0, 20.0], [247.5, 0.0, 200.0]])
    r_cw, t_cw = turntable_frame(ren.calib)
    full = project(world_to_camera(points, r_cw, t_cw), ren.calib.left.K, ren.calib.left.dist)
    np.testing.assert_allclose(ren.project_world("left", points) + ren.windows["left"], full)


def test_truth_arrays():
    ren = renderer()
    _, truth = ren.render(0)
    rows = ren.shape[0]
    assert truth["centre_left"].shape == truth["centre_right"].shape == (rows,)
    assert truth["cases_left"].dtype == np.uint8 and truth["cases_right"].shape == (rows,)
    assert truth["points_left"].shape == (rows, 3)
    # Points exist exactly where the left centre does.
    np.testing.assert_array_equal(np.isfinite(truth["points_left"]).all(axis=1),
                                  np.isfinite(truth["centre_left"]))
    assert np.isfinite(truth["centre_left"]).mean() > 0.7


# -- truth against the images --------------------------------------------------------

def grey_centroids(image: np.ndarray, background: np.ndarray, centre: np.ndarray,
                   half: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Background-subtracted grey centroid (px) of each row with a true
    centre, over +-``half`` px around it; and those rows."""
    rows = np.flatnonzero(np.isfinite(centre))
    cols = np.rint(centre[rows]).astype(int)[:, None] + np.arange(-half, half + 1)[None, :]
    grey = image[rows[:, None], cols].astype(float) - background[rows[:, None], cols]
    return (grey * cols).sum(axis=1) / grey.sum(axis=1), rows


@pytest.mark.parametrize("bit_depth", [8, 16])
def test_grey_centroid_agrees_with_truth_centre(bit_depth):
    lit = renderer(ambient=Ambient.clean(**QUIET), bit_depth=bit_depth)
    dark = renderer(ambient=Ambient.clean(laser_peak=0.0, **QUIET), bit_depth=bit_depth)
    for k in (0, 1, 3):
        images, truth = lit.render(k)
        backgrounds, _ = dark.render(k)
        for cam in ("left", "right"):
            centroid, rows = grey_centroids(images[cam], backgrounds[cam], truth[f"centre_{cam}"])
            err = np.abs(centroid - truth[f"centre_{cam}"][rows])
            assert rows.size > 500
            assert np.mean(err < 0.05) >= 0.99, (k, cam, np.quantile(err, 0.99))


def test_grey_centroid_unbiased_under_noise():
    # 16 bit, so that the quantisation of the noise-free background (static
    # per column, like the steel's texture) does not bias the mean.
    lit = renderer(bit_depth=16)
    dark = renderer(ambient=Ambient.clean(laser_peak=0.0, **QUIET), bit_depth=16)
    errors = []
    for k in range(FRAMES):
        images, truth = lit.render(k)
        backgrounds, _ = dark.render(k)
        centroid, rows = grey_centroids(images["left"], backgrounds["left"], truth["centre_left"])
        errors.append(centroid - truth["centre_left"][rows])
    err = np.concatenate(errors)
    assert abs(np.mean(err)) < 0.005
    assert 0.02 < np.std(err) < 0.1            # the noise is there, and modest
    assert np.quantile(np.abs(err), 0.99) < 0.25


# -- truth against the geometry -------------------------------------------------------

#: The flange step is left out here: its rows are tested on their own below.
STILL = dict(drum=default_drum(flange_step_mm=0.0))
SHAKEN = dict(drum=default_drum(flange_step_mm=0.0,
                                placement=Placement((0.15, -0.1, 0.05), np.radians(0.02),
                                                    np.radians(-0.015))),
              ambient=Ambient.clean(vibration_mm=(0.05, 0.05, 0.05)))


@pytest.mark.parametrize("setup", [STILL, SHAKEN], ids=["still", "placed-and-shaken"])
def test_truth_points_project_onto_truth_centres(setup):
    ren = renderer(**setup)
    for k in range(FRAMES):
        _, truth = ren.render(k)
        check_projection(ren, truth, np.flatnonzero(np.isfinite(truth["centre_left"])))


def check_projection(ren: Renderer, truth: dict, rows: np.ndarray) -> None:
    """The left truth points of ``rows`` project onto the truth centres of
    both cameras (0.05 px)."""
    points = truth["points_left"].astype(float)[rows]
    uv = ren.project_world("left", points)
    np.testing.assert_allclose(uv[:, 0], truth["centre_left"][rows], atol=0.05)
    np.testing.assert_allclose(uv[:, 1], rows, atol=0.05)
    # The same points seen by the right camera fall on its truth centres
    # (interpolated between the two rows around each point).
    uv_r = ren.project_world("right", points)
    centre_r = truth["centre_right"]
    below = np.floor(uv_r[:, 1]).astype(int)
    near = np.isfinite(centre_r[below]) & np.isfinite(centre_r[below + 1])
    assert near.mean() > 0.9
    good = np.flatnonzero(np.isfinite(centre_r))
    at = np.interp(uv_r[near, 1], good, centre_r[good])
    np.testing.assert_allclose(uv_r[near, 0], at, atol=0.05)


def drum_residual(ren: Renderer, k: int, points: np.ndarray) -> np.ndarray:
    """rho - r (mm) of turntable-frame points of frame k, in the design frame."""
    part = to_part(ren, k, points.astype(float))
    q = ren.drum.placement.to_design(part)
    return np.hypot(q[:, 0], q[:, 1]) - surface_radius_part(ren.drum, part)


@pytest.mark.parametrize("setup", [STILL, SHAKEN], ids=["still", "placed-and-shaken"])
def test_truth_points_lie_on_the_drum_body(setup):
    """Without the flange step (tested below), every true point is on the
    surface r(phi, z) once the frame's rotation and vibration are undone."""
    ren = renderer(**setup)
    for k in range(FRAMES):
        _, truth = ren.render(k)
        rows = np.flatnonzero(np.isfinite(truth["centre_left"]))
        res = drum_residual(ren, k, truth["points_left"][rows])
        assert np.isfinite(res).all()            # no true point in a hole
        assert np.abs(res).max() < 0.005


def test_unflagged_truth_is_exact_on_the_default_drum(clean_frames):
    ren, frames = clean_frames
    for k, (_, truth) in enumerate(frames):
        rows = np.flatnonzero(np.isfinite(truth["centre_left"])
                              & (truth["cases_left"] & CASE_JUMP == 0))
        assert np.abs(drum_residual(ren, k, truth["points_left"][rows])).max() < 0.005
        check_projection(ren, truth, rows)


def test_vibration_is_seeded_and_moves_the_truth():
    still = renderer()
    shaken = renderer(ambient=Ambient.clean(vibration_mm=(0.05, 0.05, 0.05)))
    assert not still.vibration.any()
    assert shaken.vibration.shape == (FRAMES, 3)
    assert 0.01 < shaken.vibration.std() < 0.1
    np.testing.assert_array_equal(
        renderer(ambient=Ambient.clean(vibration_mm=(0.05, 0.05, 0.05))).vibration,
        shaken.vibration)
    a, b = still.render(1)[1]["points_left"], shaken.render(1)[1]["points_left"]
    both = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    assert np.nanmax(np.abs(a[both] - b[both])) > 0.005


def holes_on_sheet(ren: Renderer, k: int) -> list[dict]:
    """The drum's holes whose centre the laser sheet crosses at frame k,
    with the distance (mm) of the sheet from the centre."""
    out = []
    for hole in ren.drum.holes():
        off = (np.radians(hole["angle_deg"]) + theta(ren, k) + np.pi) % (2 * np.pi) - np.pi
        chord = ren.drum.radius_mm * off
        if abs(chord) < 0.5 * hole["diameter_mm"]:
            out.append(hole | {"offset_mm": abs(chord)})
    return out


def test_holes_are_rows_with_nan_truth_flagged_hole(clean_frames):
    ren, frames = clean_frames
    rows_per_mm = ren.rig.focal_px / (ren.rig.axis_distance_mm - ren.drum.radius_mm)
    seen = 0
    for k, (images, truth) in enumerate(frames):
        centre, cases = truth["centre_left"], truth["cases_left"]
        for hole in holes_on_sheet(ren, k):
            seen += 1
            r = ren.drum.radius_mm + ren.drum.dimple_depth_mm
            v = ren.project_world("left", np.array([[r, 0.0, hole["z_mm"]]]))[0, 1]
            row = int(round(v))
            assert np.isnan(centre[row - 2: row + 3]).all()
            assert (cases[row - 2: row + 3] & CASE_HOLE).all()
            assert np.isnan(truth["points_left"][row]).all()
            # The dark run is as long as the chord of the hole the sheet cuts.
            run = row
            while np.isnan(centre[run - 1]):
                run -= 1
            end = row
            while np.isnan(centre[end + 1]):
                end += 1
            chord = 2 * np.sqrt((0.5 * hole["diameter_mm"]) ** 2 - hole["offset_mm"] ** 2)
            assert abs((end - run + 1) - chord * rows_per_mm) <= 3
            # And there is no laser light there.
            u = int(round(np.nanmedian(centre)))
            assert images["left"][row - 2: row + 3, u - 4: u + 5].max() < 0.5 * (
                ren.ambient.laser_peak + ren.ambient.steel_grey)
        # Inside the lit span, a row has no true centre exactly when it is a hole row.
        fin = np.flatnonzero(np.isfinite(centre))
        span = slice(fin[0], fin[-1] + 1)
        np.testing.assert_array_equal(np.isnan(centre[span]), (cases[span] & CASE_HOLE) > 0)
    assert seen >= 3                   # frame 0 crosses three holes, frame 2 two


def test_no_hole_flags_without_a_hole(clean_frames):
    ren, frames = clean_frames
    for k, (_, truth) in enumerate(frames):
        if not holes_on_sheet(ren, k):
            assert not (truth["cases_left"] & CASE_HOLE).any(), k
            assert not (truth["cases_right"] & CASE_HOLE).any(), k


def flange_rows(ren: Renderer, truth: dict) -> tuple[int, int]:
    """The last row on the flange and the first on the body below it (rows
    grow downward, the flange is at the top)."""
    step = ren.drum.height_mm - ren.drum.flange_height_mm
    z = truth["points_left"][:, 2]
    on = np.isfinite(truth["centre_left"])
    return (int(np.flatnonzero(on & (z > step + 0.05)).max()),
            int(np.flatnonzero(on & (z < step - 0.05)).min()))


def test_flange_step_makes_a_jump_in_the_thesis_preset(thesis_frame):
    ren, (_, truth) = thesis_frame
    top, body = flange_rows(ren, truth)
    jump = abs(float(truth["centre_left"][top] - truth["centre_left"][body]))
    assert jump > 10.0
    # 8 mm of step seen from ~450 mm at 65 mm from the sheet: f * 8 * 65 / 450^2.
    assert jump == pytest.approx(ren.rig.focal_px * ren.drum.flange_step_mm * 65 / 450 ** 2,
                                 rel=0.15)


def test_flange_jump_is_flagged(thesis_frame):
    ren, (_, truth) = thesis_frame
    top, body = flange_rows(ren, truth)
    assert (truth["cases_left"][top + 1: body] & CASE_JUMP).all()
    assert (truth["cases_left"] & CASE_JUMP).any()
    assert (truth["cases_right"] & CASE_JUMP).any()


# -- the special cases of default_ambient() ------------------------------------------

def expected_flags(ambient: Ambient, camera: str, case: int, rows: int) -> np.ndarray:
    mask = np.zeros(rows, bool)
    for hl in ambient.highlights:
        if hl.camera == camera and hl.case == case:
            mask |= band_mask(rows, hl.rows)
    for eff in ambient.effects:
        if eff.camera == camera and EFFECT_CASES[eff.kind] == case:
            mask |= band_mask(rows, eff.rows)
    return mask


def widen(mask: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(mask, np.ones(2 * n + 1), mode="same") > 0


@pytest.mark.parametrize("case", [CASE_BESIDE, CASE_MERGED, CASE_BROAD, CASE_DOUBLE,
                                  CASE_PSEUDO, CASE_DIM], ids=lambda c: CASE_NAMES[c])
def test_each_ambient_case_flags_its_rows(case):
    """Every row of a case's band is flagged, in its camera only; a highlight
    may flag the 2 rows its soft edge reaches beyond the band, no more."""
    ambient = default_ambient()
    assert any(h.case == case for h in ambient.highlights) or any(
        EFFECT_CASES[e.kind] == case for e in ambient.effects)
    ren = renderer(ambient=ambient)
    edge = 2 if case & HIGHLIGHT_CASES else 0
    for k in (0, 1):
        _, truth = ren.render(k)
        for cam in ("left", "right"):
            want = expected_flags(ambient, cam, case, ren.shape[0])
            got = (truth[f"cases_{cam}"] & case) > 0
            msg = f"{CASE_NAMES[case]} {cam} frame {k}"
            assert got[want].all(), msg
            assert not got[~widen(want, edge)].any(), msg
    # A clean ambient flags none of them.
    _, truth = renderer().render(0)
    ambient_cases = HIGHLIGHT_CASES | CASE_DOUBLE | CASE_PSEUDO | CASE_DIM
    assert not (truth["cases_left"] & ambient_cases).any()
    assert not (truth["cases_right"] & ambient_cases).any()


@pytest.fixture(scope="module")
def ambient_layers():
    """Frame 0 under default_ambient() without noise, and the pieces to tell
    what each highlight and effect added."""
    ambient = replace(default_ambient(), **QUIET)
    full = renderer(ambient=ambient)
    plain = renderer(ambient=replace(ambient, highlights=(), effects=()))
    dark = renderer(ambient=replace(ambient, highlights=(), effects=(), laser_peak=0.0))
    return ambient, full.render(0), plain.render(0), dark.render(0)[0]


@pytest.mark.parametrize("i", range(4))
def test_each_highlight_shows_in_its_rows(i):
    # The laser off, so that nothing saturates where a highlight meets it.
    ambient = replace(default_ambient(), laser_peak=0.0, **QUIET)
    hl = ambient.highlights[i]
    images, truth = renderer(ambient=replace(ambient, highlights=(hl,), effects=())).render(0)
    plain, _ = renderer(ambient=replace(ambient, highlights=(), effects=())).render(0)
    rows = images[hl.camera].shape[0]
    band = band_mask(rows, hl.rows)
    inside = np.flatnonzero(band)[3:-3]
    added = images[hl.camera].astype(float) - plain[hl.camera]
    profile = added[inside].mean(axis=0)
    scale = RIG.focal_px / THESIS_FOCAL_PX
    line = np.nanmedian(truth[f"centre_{hl.camera}"][band])
    assert np.argmax(profile) == pytest.approx(line + hl.offset_px * scale, abs=1.0)
    assert profile.max() == pytest.approx(min(hl.peak, 255 - ambient.steel_grey), rel=0.25)
    # Camera-fixed: nothing far from its band, nothing in the other camera.
    far = np.abs(np.arange(rows) - np.flatnonzero(band).mean()) > band.sum() / 2 + 6
    assert np.abs(added[far]).max() == 0
    other = "right" if hl.camera == "left" else "left"
    assert np.array_equal(images[other], plain[other])


@pytest.mark.parametrize("i", range(4))
def test_rows_a_highlight_lights_are_flagged(i):
    ambient = replace(default_ambient(), **QUIET, laser_peak=0.0)
    hl = ambient.highlights[i]
    images, truth = renderer(ambient=replace(ambient, highlights=(hl,), effects=())).render(0)
    plain, _ = renderer(ambient=replace(ambient, highlights=(), effects=())).render(0)
    added = (images[hl.camera].astype(float) - plain[hl.camera]).max(axis=1)
    lit = added > 0.1 * hl.peak
    assert ((truth[f"cases_{hl.camera}"][lit] & hl.case) > 0).all()


def line_rows(ambient: Ambient, kind: str, images, truth, dark) -> tuple:
    eff = next(e for e in ambient.effects if e.kind == kind)
    rows = images[eff.camera].shape[0]
    band = band_mask(rows, eff.rows)
    centre = truth[f"centre_{eff.camera}"]
    inside = np.flatnonzero(band & np.isfinite(centre))
    outside = np.flatnonzero(~band & np.isfinite(centre)
                             & (np.abs(np.arange(rows) - inside.mean()) < 60))
    grey = images[eff.camera].astype(float) - dark[eff.camera]
    return eff, grey, centre, inside, outside


def _width(grey: np.ndarray, centre: np.ndarray, rows: np.ndarray) -> float:
    cols = np.rint(centre[rows]).astype(int)[:, None] + np.arange(-4, 5)[None, :]
    g = grey[rows[:, None], cols]
    mean = (g * cols).sum(1) / g.sum(1)
    return float(np.median(np.sqrt((g * (cols - mean[:, None]) ** 2).sum(1) / g.sum(1))))


def test_dim_effect_dims_the_line(ambient_layers):
    ambient, (images, truth), _, dark = ambient_layers
    eff, grey, centre, inside, outside = line_rows(ambient, "dim", images, truth, dark)
    peak_in = np.median([grey[r, int(round(centre[r])) - 2: int(round(centre[r])) + 3].max()
                         for r in inside])
    peak_out = np.median([grey[r, int(round(centre[r])) - 2: int(round(centre[r])) + 3].max()
                          for r in outside])
    assert peak_in / peak_out == pytest.approx(eff.gain, abs=0.1)


def test_double_effect_broadens_the_line(ambient_layers):
    ambient, (images, truth), _, dark = ambient_layers
    eff, grey, centre, inside, outside = line_rows(ambient, "double", images, truth, dark)
    split = eff.param * RIG.focal_px / THESIS_FOCAL_PX
    w_in, w_out = _width(grey, centre, inside), _width(grey, centre, outside)
    # Two peaks +-split/2 about the centre add (split/2)^2 to the variance.
    assert np.sqrt(w_in ** 2 - w_out ** 2) == pytest.approx(split / 2, rel=0.25)


def test_pseudo_effect_draws_a_faint_stripe(ambient_layers):
    ambient, (images, truth), _, dark = ambient_layers
    eff, grey, centre, inside, outside = line_rows(ambient, "pseudo", images, truth, dark)
    shift = eff.param * RIG.focal_px / THESIS_FOCAL_PX
    ghost = [grey[r, int(round(centre[r] + shift)) - 2: int(round(centre[r] + shift)) + 3].max()
             for r in inside]
    line = [grey[r, int(round(centre[r])) - 2: int(round(centre[r])) + 3].max() for r in inside]
    assert np.median(ghost) / np.median(line) == pytest.approx(eff.gain, abs=0.1)


# -- drum features --------------------------------------------------------------------

@pytest.mark.parametrize("kind, depth", [("dent", -0.1), ("bump", 0.15)])
def test_defect_changes_the_truth_radius_by_its_depth(kind, depth):
    k = 2
    # Centred on the sheet at frame k, between two rows of dimples.
    angle = -np.degrees(2 * np.pi * k / RIG.pulses_per_rev) % 360
    z0 = 108.0
    defect = Defect(kind, angle, z0, depth, 12.0, 10.0)
    plain = renderer()
    marked = renderer(drum=default_drum(defects=(defect,)))

    def radius_at(ren: Renderer, z: float) -> float:
        pts = ren.render(k)[1]["points_left"].astype(float)
        pts = pts[np.isfinite(pts[:, 0])]
        order = np.argsort(pts[:, 2])
        return float(np.interp(z, pts[order, 2], np.hypot(pts[order, 0], pts[order, 1])))

    assert radius_at(marked, z0) - radius_at(plain, z0) == pytest.approx(depth, abs=0.002)
    assert radius_at(marked, z0 + 4.0) - radius_at(plain, z0 + 4.0) == pytest.approx(
        depth * (1 - 0.8 ** 2) ** 2, abs=0.002)
    assert radius_at(marked, 60.0) == pytest.approx(radius_at(plain, 60.0), abs=1e-5)


def test_drum_spec_round_trips():
    spec = default_drum(
        ovality_mm=0.3, oval_phase_rad=0.4,
        defects=(Defect("dent", 12.0, 80.0, -0.1, 12.0, 9.0),
                 Defect("scratch", 200.0, 150.0, -0.04, 25.0, 0.3, 15.0)),
        placement=Placement((0.1, -0.2, 0.05), 1e-4, -2e-4))
    doc = json.loads(json.dumps(spec.to_dict()))
    again = DrumSpec.from_dict(doc)
    assert again == spec
    assert again.to_dict() == spec.to_dict()
    assert DrumSpec.from_dict(json.loads(json.dumps(DrumSpec().to_dict()))) == DrumSpec()
    phi, z = np.meshgrid(np.linspace(0, 2 * np.pi, 50), np.linspace(0, 250, 40))
    np.testing.assert_array_equal(again.radius(phi, z), spec.radius(phi, z))
