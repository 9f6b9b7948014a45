"""The single-image gauge (thesis chapter 7): fits, the a:b:c:d height, the
three displacement cases, and renders of open cylinders at the thesis's five
positions on a quarter-size thesis camera (1028x752 px)."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from stages.camera import project
from stages.rig.gauge import (Contour, Ellipse, GaugeError, GaugeParams, choose_pair,
                              distance_to_plane, edge_support, ellipse_in_image, fit_circle,
                              fit_ellipse, from_top_view, gauge, measure_cylinder, overlay,
                              thesis_case, to_top_view)
from stages.render.boards import pixel_rays
from stages.render.cylinder import (POSITIONS, THESIS_PIXEL_MM, CylinderLook, CylinderSpec,
                                    GaugeViewRanges, plane_camera, random_gauge_view,
                                    render_cylinder, thesis_positions)

SCALE = 0.25
SIZE = (1028, 752)


def camera(lens_mm=16.0, distance_mm=351.94, scale=SCALE, tilt=(0.0, 0.0)):
    size = (int(round(4112 * scale)), int(round(3008 * scale)))
    return plane_camera(size, lens_mm / THESIS_PIXEL_MM * scale, distance_mm, tilt_deg=tilt)


def accuracy(measured: float, true: float) -> float:
    """The thesis's accuracy, %: 100 - |error| / true * 100."""
    return 100.0 - abs(measured - true) / true * 100.0


def circle_points(centre_xy, radius, z, n=720):
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([centre_xy[0] + radius * np.cos(phi), centre_xy[1] + radius * np.sin(phi),
                     np.full(n, z)], axis=-1)


def exact_contours(cam, cyl, centre):
    """The rim and foot circles projected exactly into the image (px)."""
    out = []
    for z in (0.0, cyl.height_mm):
        pts = circle_points(centre, cyl.diameter_mm / 2, z) @ cam.R.T + cam.t
        out.append(project(pts, cam.K, cam.dist))
    return out


def test_fit_circle_and_ellipse():
    phi = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    pts = np.stack([3 + 5 * np.cos(phi), -2 + 5 * np.sin(phi)], axis=-1)
    centre, radius, rms = fit_circle(pts)
    np.testing.assert_allclose(centre, [3, -2], atol=1e-9)
    assert abs(radius - 5) < 1e-9 and rms < 1e-9
    a, b, th = 40.0, 25.0, np.radians(30)
    x, y = a * np.cos(phi), b * np.sin(phi)
    pts = np.stack([100 + x * np.cos(th) - y * np.sin(th), 50 + x * np.sin(th) + y * np.cos(th)], -1)
    e = fit_ellipse(pts)
    np.testing.assert_allclose([e.cx, e.cy], [100, 50], atol=1e-3)
    np.testing.assert_allclose(sorted([e.a, e.b]), [25, 40], atol=1e-3)
    assert e.distances(pts).max() < 1e-3
    half_x = np.sqrt((a * np.cos(th)) ** 2 + (b * np.sin(th)) ** 2)
    half_y = np.sqrt((a * np.sin(th)) ** 2 + (b * np.cos(th)) ** 2)
    np.testing.assert_allclose(e.extremes(0), [100 - half_x, 100 + half_x], atol=1e-3)
    np.testing.assert_allclose(e.extremes(1), [50 - half_y, 50 + half_y], atol=1e-3)


def test_thesis_cases():
    pp = (500.0, 400.0)
    assert thesis_case(Ellipse(501, 400, 100, 100, 0), pp, 0.05) == 1
    assert thesis_case(Ellipse(700, 410, 100, 100, 0), pp, 0.05) == 2
    assert thesis_case(Ellipse(490, 150, 100, 100, 0), pp, 0.05) == 3


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (2.0, -1.5)])
def test_abcd_height_is_exact_on_exact_contours(tilt):
    """Exactly projected contours give the true diameter and both heights of
    (7.7), in all three cases, also for a camera not quite perpendicular."""
    cam = camera(tilt=tilt)
    cyl = CylinderSpec(73.0, 125.0)
    for name, centre in thesis_positions(cam, cyl).items():
        bottom_px, top_px = exact_contours(cam, cyl, centre)
        bottom_tv, top_tv = to_top_view(bottom_px, cam), to_top_view(top_px, cam)
        m = measure_cylinder(fit_ellipse(bottom_tv), fit_ellipse(top_tv), bottom_tv, cam)
        assert m["case"] == {"centre": 1, "left": 2, "right": 2, "top": 3, "bottom": 3}[name]
        assert abs(m["diameter_mm"] - 73.0) < 1e-4
        for key in ("height_mm", "height_first_mm", "height_second_mm"):
            assert abs(m[key] - 125.0) < 1e-3, (name, key, m[key])
        a, b, c, d = m["abcd_px"]
        assert abs((b + c) * m["scale_mm_per_px"] - 73.0) < 1e-6       # (7.1), (7.5)
        assert abs(m["distance_mm"] - 351.94) < 1e-6


@pytest.mark.parametrize("diameter, height, distance, lens", [
    (73.0, 125.0, 351.94, 16.0),      # the thesis's can (C2)
    (495.0, 370.0, 1060.62, 8.0),     # the thesis's drum (C3)
])
def test_five_positions_render(diameter, height, distance, lens):
    cam = camera(lens, distance)
    cyl = CylinderSpec(diameter, height)
    rays = pixel_rays(cam.K, cam.dist, cam.image_size)
    cases = []
    for n, (name, centre) in enumerate(thesis_positions(cam, cyl).items()):
        result = gauge(render_cylinder(cam, cyl, centre, seed=n, rays=rays), cam)
        cases.append(result.case)
        assert accuracy(result.diameter_mm, diameter) >= 99.9, name
        assert accuracy(result.height_mm, height) >= 99.5, name
        assert result.fit_rms_px[0] < 0.3 and result.fit_rms_px[1] < 0.3
    assert cases == [2, 2, 1, 3, 3]


def test_small_cylinder_at_half_size():
    """The plastic cylinder (C1): its two contours only 9 px apart here. Off
    centre the foot is displaced toward the principal point and is measured;
    centred, a foot 9 px inside the top looks like a rim's inner edge, and the
    gauge refuses rather than guess."""
    cam = camera(scale=0.5)
    cyl = CylinderSpec(30.0, 30.0)
    rays = pixel_rays(cam.K, cam.dist, cam.image_size)
    positions = thesis_positions(cam, cyl)
    result = gauge(render_cylinder(cam, cyl, positions["bottom"], seed=1, rays=rays), cam)
    assert accuracy(result.diameter_mm, 30.0) >= 99.9
    assert accuracy(result.height_mm, 30.0) >= 99.5
    with pytest.raises(GaugeError, match="rim"):
        gauge(render_cylinder(cam, cyl, positions["centre"], seed=0, rays=rays), cam)


def test_tilted_camera_and_sixteen_bits():
    cam = camera(tilt=(2.0, 1.0))
    cyl = CylinderSpec(73.0, 125.0)
    centre = thesis_positions(cam, cyl)["right"]
    image = render_cylinder(cam, cyl, centre, look=CylinderLook(bit_depth=16))
    assert image.dtype == np.uint16
    result = gauge(image, cam)
    assert accuracy(result.diameter_mm, 73.0) >= 99.9
    assert accuracy(result.height_mm, 125.0) >= 99.5


def test_positions_and_distance():
    cam = camera()
    assert abs(distance_to_plane(cam) - 351.94) < 1e-9
    pos = thesis_positions(cam, CylinderSpec(73.0, 125.0))
    assert list(pos) == list(POSITIONS)
    assert pos["left"][0] < 0 < pos["right"][0] and pos["left"][1] == pytest.approx(0.0)
    assert pos["top"][1] > 0 > pos["bottom"][1]        # image up is plane +Y here
    with pytest.raises(ValueError, match="does not fit"):
        thesis_positions(cam, CylinderSpec(400.0, 100.0))


def test_positions_keep_the_contours_inside_the_lens_fold():
    """With strong barrel distortion the polynomial turns before the image's
    edge, and the forward projection folds points beyond it back into the
    image, where the lens shows other rays: the drum's top was put beyond
    the fold at the left position (its top circle half outside the field)
    and the gauge found one contour. Every contour point of every position
    now undistorts back to its own ray."""
    from stages.render.boards import undistort_normalised
    from stages.render.cylinder import camera_centre
    cyl = CylinderSpec(495.0, 370.0)
    cam = plane_camera((2056, 1504), 8.0 / THESIS_PIXEL_MM * 0.5, 1060.62,
                       dist=(-0.08, -0.085, 0.0, 0.0, 0.0))
    up = 1.0 if camera_centre(cam)[2] > 0 else -1.0
    for name, centre in thesis_positions(cam, cyl, fill=0.95).items():
        for z in (0.0, up * cyl.height_mm):
            pts = circle_points(centre, cyl.diameter_mm / 2, z) @ cam.R.T + cam.t
            ideal = pts[:, :2] / pts[:, 2:3]
            back = undistort_normalised(project(pts, cam.K, cam.dist), cam.K, cam.dist)
            assert np.abs(back - ideal).max() < 1e-4, (name, z)


def test_nothing_measurable():
    cam = camera()
    with pytest.raises(GaugeError, match="edge points"):
        gauge(np.full((752, 1028), 60, np.uint8), cam)
    # One disc is one contour, not a cylinder.
    yy, xx = np.mgrid[0:752, 0:1028]
    disc = np.where((xx - 500) ** 2 + (yy - 380) ** 2 < 150 ** 2, 200, 50).astype(np.uint8)
    with pytest.raises(GaugeError, match="1 elliptical contour"):
        gauge(disc, cam, GaugeParams())


# -- contours chosen by geometry (issue 18) ------------------------------------------------------

def rim_look(kind="bright", width_px=3.0, cam=None, cyl=None, **kw):
    """A look with a rim ``width_px`` wide in the image of ``cam``."""
    px_per_mm = cam.K[0, 0] / (distance_to_plane(cam) - cyl.height_mm)
    grey = 250.0 if kind == "bright" else 10.0
    return CylinderLook(rim_width_mm=width_px / px_per_mm, rim=grey, **kw)


@pytest.mark.parametrize("kind, width, position", [
    ("bright", 3.0, "right"), ("dark", 5.0, "top"), ("bright", 2.0, "centre"),
    ("bright", 8.0, "left")])
def test_rim_edges_are_not_top_and_bottom(kind, width, position):
    """A thin ring on the top edge gives two strong concentric edges; the top
    is the outer one and the bottom the foot, wherever the can stands."""
    cam = camera()
    cyl = CylinderSpec(73.0, 125.0)
    centre = thesis_positions(cam, cyl)[position]
    image = render_cylinder(cam, cyl, centre, look=rim_look(kind, width, cam, cyl), seed=3)
    result = gauge(image, cam)
    assert accuracy(result.diameter_mm, 73.0) >= 99.5, result.diameter_mm
    assert accuracy(result.height_mm, 125.0) >= 99.5, result.height_mm
    # Wide enough to be resolved, the rim's inner edge was found too, and left unused.
    rim_inner = [c for c in result.contours if c.index != result.top_index
                 and abs(c.ellipse.radius - (result.top.radius - width)) < 1.0]
    if width >= 3:
        assert rim_inner and result.role(rim_inner[0].index) == "unused"
    assert result.contours[result.top_index].ellipse.radius == max(
        c.ellipse.radius for c in result.contours)


def test_rim_alone_is_refused():
    """Centred, with the floor as grey as the wall's foot, only the rim's two
    edges are left: no cylinder can be measured, and the gauge says so."""
    cam = camera()
    cyl = CylinderSpec(73.0, 125.0)
    look = rim_look("bright", 3.0, cam, cyl, wall_shading=0.0, floor=110.0, inner_wall=110.0)
    image = render_cylinder(cam, cyl, thesis_positions(cam, cyl)["centre"], look=look)
    with pytest.raises(GaugeError, match="rim"):
        gauge(image, cam)


def test_floor_texture_and_spot_are_not_the_bottom():
    cam = camera()
    cyl = CylinderSpec(73.0, 125.0)
    look = CylinderLook(floor_texture=8.0, table_texture=8.0, spot_gain=60.0,
                        spot_offset=(0.02, -0.01), spot_radii=(0.2, 0.2), spot_softness=0.1,
                        inner_depth_shading=-30.0, texture_seed=5)
    for position in ("centre", "bottom"):
        image = render_cylinder(cam, cyl, thesis_positions(cam, cyl)[position], look=look)
        result = gauge(image, cam)
        assert accuracy(result.diameter_mm, 73.0) >= 99.5, position
        assert accuracy(result.height_mm, 125.0) >= 99.5, position


def contour(k, cx, cy, r):
    return Contour(k, Ellipse(cx, cy, r, r, 0.0), 100, 1.0, 0.1)


def test_choose_pair_by_the_model():
    pp = (500.0, 400.0)
    top = (700.0, 400.0, 200.0)                       # 200 px right of pp
    s = 0.7                                           # h = 0.3 Z
    bottom = (pp[0] + s * (top[0] - pp[0]), pp[1], s * top[2])
    rim_inner = (top[0], top[1], top[2] - 4.0)
    spot = (bottom[0] + 30.0, bottom[1] + 20.0, 20.0)
    cs = [contour(0, *top), contour(1, *rim_inner), contour(2, *bottom), contour(3, *spot)]
    assert choose_pair(cs, pp) == (0, 2)
    # Centred, the rim's inner edge fits the model too: only its spacing tells.
    top_c, bottom_c = (500.0, 400.0, 200.0), (500.0, 400.0, 140.0)
    cs = [contour(0, *top_c), contour(1, 500.0, 400.0, 196.0), contour(2, *bottom_c)]
    assert choose_pair(cs, pp) == (0, 2)
    with pytest.raises(GaugeError, match="rim"):
        choose_pair(cs[:2], pp)
    # A bottom displaced away from the principal point is no cylinder's.
    away = (top[0] + (1 - s) * (top[0] - pp[0]), pp[1], s * top[2])
    with pytest.raises(GaugeError, match="no pair"):
        choose_pair([contour(0, *top), contour(1, *away)], pp)


def test_overlay_and_inverse_mapping():
    cam = camera(tilt=(1.0, -0.5))
    cyl = CylinderSpec(73.0, 125.0)
    centre = thesis_positions(cam, cyl)["left"]
    image = render_cylinder(cam, cyl, centre, look=rim_look("bright", 3.0, cam, cyl))
    result = gauge(image, cam)
    pts = ellipse_in_image(result.top, cam)
    np.testing.assert_allclose(to_top_view(pts, cam)[:5],
                               np.asarray(to_top_view(from_top_view(to_top_view(pts[:5], cam),
                                                                    cam), cam)), atol=1e-6)
    drawn = overlay(image, cam, result)
    assert drawn.shape == image.shape + (3,) and drawn.dtype == np.uint8
    # The top is drawn in red where it is.
    u, v = np.rint(pts[len(pts) // 3]).astype(int)
    patch = drawn[v - 1:v + 2, u - 1:u + 2].reshape(-1, 3)
    assert (patch[:, 2] > 200).any() and (patch[:, 1] < 60).any()


def test_random_views_are_drawn_from_the_ranges():
    cam_size, f = SIZE, 16.0 / THESIS_PIXEL_MM * SCALE
    ranges = GaugeViewRanges()
    kinds = set()
    for k in range(30):
        view = random_gauge_view(np.random.default_rng(k), CylinderSpec(73.0, 125.0), 351.94, f,
                                 cam_size, POSITIONS[k % 5])
        kinds.add(view.rim_kind)
        assert np.hypot(*view.tilt_deg) <= ranges.tilt_max_deg + 1e-9
        assert ranges.k1[0] <= view.camera.dist[0] <= ranges.k1[1]
        if view.rim_kind != "absent":
            assert ranges.rim_width_px[0] <= view.rim_width_px <= ranges.rim_width_px[1]
            assert view.look.rim_width_mm > 0
        else:
            assert view.look.rim_width_mm == 0
        assert 0 <= view.look.floor <= 255 and 0 <= view.look.rim <= 255
    assert kinds == {"bright", "dark", "absent"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_views_of_the_can(seed):
    """Randomized looks of the can on a half-size sensor (rims 1-8 px, tilt,
    distortion, textures, spot, noise, blur)."""
    scale = 0.5
    size = (int(round(4112 * scale)), int(round(3008 * scale)))
    rng = np.random.default_rng([18, seed])
    view = random_gauge_view(rng, CylinderSpec(73.0, 125.0), 351.94,
                             16.0 / THESIS_PIXEL_MM * scale, size, POSITIONS[seed % 5])
    image = render_cylinder(view.camera, view.cylinder, view.centre_xy, view.look, seed=seed)
    result = gauge(image, view.camera)
    assert accuracy(result.diameter_mm, 73.0) >= 99.5, view.describe()
    assert accuracy(result.height_mm, 125.0) >= 99.5, view.describe()


def test_wrong_image_size():
    with pytest.raises(ValueError, match="sensor"):
        gauge(np.zeros((100, 100), np.uint8), camera())


def test_an_edge_inside_a_rim_is_never_the_top():
    # Measured on a randomized can view (benchmarks/gauge.py, C2 top look 8):
    # the foot's edge was lost, and a shading edge fitted 2 px off centre
    # between the bright rim's two edges made a "pair" with the rim's inner
    # edge (112.3 x 2.1 mm for a 73 x 125 mm can).
    pp = (1028.0, 752.0)
    cs = [contour(0, 1041.61, 641.93, 373.44), contour(1, 1043.58, 641.34, 371.88),
          contour(2, 1041.63, 641.95, 369.92)]
    with pytest.raises(GaugeError, match="inside a rim"):
        choose_pair(cs, pp)
    # With the foot found, the outer edge and the foot are the pair.
    s = 0.645
    foot = (pp[0] + s * (1041.61 - pp[0]), pp[1] + s * (641.93 - pp[1]), s * 373.44)
    assert choose_pair(cs + [contour(3, *foot)], pp) == (0, 3)


def test_an_implausible_height_is_refused():
    from stages.rig.gauge import check_plausible
    good = {"distance_mm": 350.0, "diameter_mm": 73.0, "height_mm": 125.0,
            "height_first_mm": 124.0, "height_second_mm": 126.0, "abcd_px": (1.0, 2.0, 3.0, 4.0)}
    check_plausible(good)
    for key, value in (("height_mm", -3.0), ("height_first_mm", 400.0),
                       ("height_second_mm", float("nan")), ("diameter_mm", 0.0)):
        with pytest.raises(GaugeError):
            check_plausible(dict(good, **{key: value}))


def test_a_foot_beside_a_bright_rim_is_found_by_the_model():
    """A randomized can view (benchmarks/gauge.py, C2 top look 8, bright rim
    1.8 px): the foot's centre vote drowned beside the top's, and the gauge
    paired edges inside the rim (112.3 x 2.1 mm). The model's family of
    bottoms (centre pp + s (c_top - pp), radius s r_top) finds the foot."""
    cyl = CylinderSpec(73.0, 125.0)
    rng = np.random.default_rng([18, 73, POSITIONS.index("top"), 8])
    size = (2056, 1504)
    view = random_gauge_view(rng, cyl, 351.94, 16.0 / THESIS_PIXEL_MM * 0.5, size, "top")
    image = render_cylinder(view.camera, view.cylinder, view.centre_xy, view.look,
                            seed=int(rng.integers(2 ** 31)))
    result = gauge(image, view.camera)
    assert accuracy(result.diameter_mm, 73.0) >= 99.5
    assert accuracy(result.height_mm, 125.0) >= 99.5


def test_the_foot_is_the_best_supported_of_its_near_twins():
    # Measured on a randomized can view (benchmarks/gauge.py, C2 bottom look
    # 7): a part-covered edge fitted 3 px off beside the foot was taken as
    # the innermost partner (72.66 x 125.79 mm for 73 x 125).
    pp = (500.0, 400.0)
    top, sc = (700.0, 400.0, 200.0), 0.645
    foot = (pp[0] + sc * (top[0] - pp[0]), pp[1], sc * top[2])
    cs = [Contour(0, Ellipse(*top[:2], top[2], top[2], 0.0), 2453, 1.0, 0.06),
          Contour(1, Ellipse(*foot[:2], foot[2], foot[2], 0.0), 1614, 1.0, 0.10),
          Contour(2, Ellipse(foot[0] - 1.0, foot[1] + 0.9, foot[2] - 2.0, foot[2] - 2.0, 0.0),
                  849, 0.71, 0.26)]
    assert choose_pair(cs, pp) == (0, 1)


def random_views(cyl, distance_mm, lens_mm, scale, ranges, seeds):
    """Randomized views of ``cyl`` drawn from ``ranges`` (sub-ranges of the
    benchmark's), one per seed, the positions taken in turn."""
    size = (int(round(4112 * scale)), int(round(3008 * scale)))
    for k, seed in enumerate(seeds):
        rng = np.random.default_rng([18, 9, seed])
        view = random_gauge_view(rng, cyl, distance_mm, lens_mm / THESIS_PIXEL_MM * scale, size,
                                 POSITIONS[k % len(POSITIONS)], ranges)
        yield view, render_cylinder(view.camera, view.cylinder, view.centre_xy, view.look,
                                    seed=int(rng.integers(2 ** 31)))


def test_a_dark_rims_weak_outer_edge_is_the_top():
    """Dark rims 3-8 px wide on a dark textured table: the rim's outer edge
    lies under the global edge threshold, and the rim's inner edge was taken
    as the top (the can read 120.3 mm high for 125). The top is the outer
    boundary, located from profiles averaged along the contour."""
    cyl = CylinderSpec(73.0, 125.0)
    ranges = GaugeViewRanges(rim_kinds=("dark",), rim_width_px=(3.0, 8.0), table=(20.0, 35.0),
                             texture=(8.0, 12.0))
    for view, image in random_views(cyl, 351.94, 16.0, 0.5, ranges, range(3)):
        result = gauge(image, view.camera)
        assert accuracy(result.diameter_mm, 73.0) >= 99.5, view.describe()
        assert accuracy(result.height_mm, 125.0) >= 99.5, view.describe()


def test_a_top_without_a_rim_stays_where_its_edge_is():
    """Without a rim, the small cylinder's top (found within a few
    hundredths of a px) was moved by 0.1-0.2 px by single blurred steps
    fitted beside shading slopes, 0.5-1 % of its height."""
    cyl = CylinderSpec(30.0, 30.0)
    ranges = GaugeViewRanges(rim_kinds=("absent",))
    for view, image in random_views(cyl, 351.94, 16.0, 1.0, ranges, range(3)):
        result = gauge(image, view.camera)
        assert accuracy(result.diameter_mm, 30.0) >= 99.5, view.describe()
        assert accuracy(result.height_mm, 30.0) >= 99.5, view.describe()


def test_a_textured_drum_is_measured():
    """The drum on a strongly textured table and floor, blurred: the edge
    normals scatter by degrees, the centre votes spread over tens of px and
    the texture lifts the edge threshold above the foot's edge; the gauge
    found no contour or one, and refused."""
    cyl = CylinderSpec(495.0, 370.0)
    ranges = GaugeViewRanges(texture=(10.0, 12.0), blur_px=(1.1, 1.5), floor_contrast=(35.0, 50.0))
    for view, image in random_views(cyl, 1060.62, 8.0, 0.5, ranges, range(3)):
        result = gauge(image, view.camera)
        assert accuracy(result.diameter_mm, 495.0) >= 99.5, view.describe()
        assert accuracy(result.height_mm, 370.0) >= 99.5, view.describe()


@pytest.mark.parametrize("seed", range(4))
def test_a_textured_floor_gives_no_bottom(seed):
    """The can on a bright floor with a dense texture (12 waves of 1-5 mm):
    the texture's edges give hundreds of circles that pass the contour
    tests, some of them fitting the model by chance inside the foot, and
    the innermost of those was taken for the foot (the drum right of centre
    read 85.4 x 72.5 % of its size). A contour is an edge that runs along
    most of its length; a texture circle is bare between its edges."""
    cyl = CylinderSpec(73.0, 125.0)
    size = SIZE
    ranges = GaugeViewRanges(rim_kinds=("absent",), texture=(10.0, 12.0), spot_gain=(0.0, 0.0))
    rng = np.random.default_rng([18, 10, seed])
    position = ("left", "right", "top", "bottom")[seed % 4]
    view = random_gauge_view(rng, cyl, 351.94, 16.0 / THESIS_PIXEL_MM * SCALE, size, position,
                             ranges)
    look = replace(view.look, texture_waves=12, texture_wavelength_mm=(1.0, 5.0),
                   table_texture=0.0)
    image = render_cylinder(view.camera, cyl, view.centre_xy, look,
                            seed=int(rng.integers(2 ** 31)))
    result = gauge(image, view.camera)
    assert accuracy(result.diameter_mm, 73.0) >= 99.5, view.describe()
    assert accuracy(result.height_mm, 125.0) >= 99.5, view.describe()
    bottom = result.contours[result.bottom_index]
    assert bottom.support >= GaugeParams().min_support


def test_edge_support_tells_a_contour_from_a_texture_circle():
    """A full circle's edge supports its whole length; points on a third of
    it, in short runs, a third; points off it or with normals along it none."""
    rng = np.random.default_rng(5)
    e = Ellipse(200.0, 150.0, 80.0, 80.0, 0.0)
    phi = rng.uniform(0, 2 * np.pi, 4000)
    ring = np.column_stack([200 + 80 * np.cos(phi), 150 + 80 * np.sin(phi)])
    radial = np.column_stack([np.cos(phi), np.sin(phi)])
    assert edge_support(ring, radial, e) == pytest.approx(1.0)
    assert edge_support(ring, -radial, e) == pytest.approx(1.0)        # either polarity
    runs = (phi % (2 * np.pi / 12)) < (2 * np.pi / 36)                  # a third, in 12 runs
    # (each run also touches an arc at either end it covers only in part)
    assert edge_support(ring[runs], radial[runs], e) == pytest.approx(1 / 3 + 12 / 251, abs=0.02)
    tangent = np.column_stack([-np.sin(phi), np.cos(phi)])
    assert edge_support(ring, tangent, e) == 0.0
    off = np.column_stack([200 + 83 * np.cos(phi), 150 + 83 * np.sin(phi)])     # 3 px off
    assert edge_support(off, radial, e) == 0.0
    assert edge_support(np.zeros((0, 2)), np.zeros((0, 2)), e) == 0.0


def test_choose_pair_leaves_out_unsupported_contours():
    pp = (500.0, 400.0)
    top, s = (700.0, 400.0, 200.0), 0.7
    foot = (pp[0] + s * (top[0] - pp[0]), pp[1], s * top[2])
    s2 = 0.5                                          # a texture circle on the model's line
    texture = (pp[0] + s2 * (top[0] - pp[0]), pp[1], s2 * top[2])
    cs = [Contour(0, Ellipse(*top[:2], top[2], top[2], 0.0), 2400, 1.0, 0.07, 1.0),
          Contour(1, Ellipse(*foot[:2], foot[2], foot[2], 0.0), 1500, 1.0, 0.2, 0.93),
          Contour(2, Ellipse(*texture[:2], texture[2], texture[2], 0.0), 600, 1.0, 0.45, 0.3)]
    assert choose_pair(cs, pp) == (0, 1)
    with pytest.raises(GaugeError, match="texture"):
        choose_pair([cs[0], cs[2]], pp)
    # Of two full contours that both fit, the innermost is the foot.
    cs[2] = replace(cs[2], support=0.9)
    assert choose_pair(cs, pp) == (0, 2)


def shaded_disc(rng, size=480, rim_px=0.0, blur=None):
    """A blurred disc of known radius whose inside is shaded radially (a wall
    shaded with depth), optionally with a dark ring ``rim_px`` wide just
    inside its edge, on a flat surround; an undistorted, untilted camera, so
    the top view is the image. Returns (camera, image, centre, radius, blur)."""
    radius = rng.uniform(120.0, 200.0)
    centre = size / 2 + rng.uniform(-3.0, 3.0, 2)
    blur = rng.uniform(0.6, 1.5) if blur is None else blur
    edge = rng.uniform(130.0, 170.0)                               # inside, at the edge
    outside = edge + rng.choice([-1.0, 1.0]) * rng.uniform(40.0, 80.0)
    slope = rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 3.0)       # grey levels per px inward
    n = 4                                                          # supersampling per side
    u = (np.arange(size * n) + 0.5) / n - 0.5
    rho = np.hypot(*np.meshgrid(u - centre[0], u - centre[1]))
    # The shading over a band 20 px wide (a small cylinder's wall), flat within.
    inside = edge + slope * np.clip(radius - rim_px - rho, 0.0, 20.0)
    grey = np.where(rho > radius, outside, inside)
    if rim_px > 0:
        grey = np.where((rho <= radius) & (rho > radius - rim_px), min(outside, edge) - 40.0, grey)
    grey = grey.reshape(size, n, size, n).mean(axis=(1, 3))
    image = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), blur)
    image = np.clip(np.rint(image + rng.normal(0.0, 1.0, image.shape)), 0, 255).astype(np.uint8)
    cam = plane_camera((size, size), 1000.0, 500.0, dist=(0.0,) * 5, principal_offset_px=(0.5, 0.5))
    return cam, image, centre, radius, blur


@pytest.mark.parametrize("seed", range(4))
def test_an_edge_beside_a_shading_slope_is_located_on_the_grey_levels(seed):
    """A blurred step with a slope on one side has its gradient maximum
    displaced by about slope x sigma^2 / step (0.05-0.2 px here), which a
    small cylinder's height feels at once (0.09 px of its top radius is
    0.5 % of its height): the bottom was fitted to those maxima. The edge
    is located on the profiles across it, with a level and a slope either
    side of the step."""
    from stages.rig.gauge import edge_points, refine_edge
    rng = np.random.default_rng([18, 31, seed])
    cam, image, centre, radius, _ = shaded_disc(rng)
    # The contour as the gauge finds it: the gradient maxima along the edge.
    pts = edge_points(image)
    pts = pts[np.abs(np.hypot(*(pts - centre).T) - radius) < 2.0]
    maxima = fit_ellipse(pts)
    assert abs(maxima.radius - radius) > 0.04            # the scene shows the bias
    far = Ellipse(centre[0], centre[1], 3 * radius, 3 * radius, 0.0)
    located = refine_edge(image, cam, maxima, far)
    assert located is not None
    assert abs(located.ellipse.radius - radius) < 0.02, (located.ellipse, radius)
    assert np.hypot(located.ellipse.cx - centre[0], located.ellipse.cy - centre[1]) < 0.03


@pytest.mark.parametrize("seed", range(4))
def test_a_narrow_dark_rims_outer_edge_is_located_jointly(seed):
    """A dark ring 1.5-3 px wide inside a blurred disc's edge, the inside
    shaded: fitted sector by sector, two steps that close trade their
    positions against each other and the blur, and the top landed 0.1-0.5 px
    off (the small cylinder's height 1-3 % off). Fitted on all sectors at
    once (one width, the blur measured elsewhere) the outer edge is found
    to a few hundredths of a px."""
    from stages.rig.gauge import refine_beside_rim, refine_edge
    rng = np.random.default_rng([18, 37, seed])
    rim = rng.uniform(1.5, 3.0)
    cam, image, centre, radius, blur = shaded_disc(rng, rim_px=rim)
    start = Ellipse(centre[0] + 0.3, centre[1] - 0.2, radius + 0.8, radius + 0.8, 0.0)
    far = Ellipse(centre[0], centre[1], 3 * radius, 3 * radius, 0.0)
    # The blur as the gauge takes it, from an isolated edge (the bottom's)
    # seen through the same optics.
    cam2, alone, centre2, radius2, _ = shaded_disc(rng, blur=blur)
    sigma = refine_edge(alone, cam2, Ellipse(*centre2, radius2, radius2, 0.0),
                        Ellipse(*centre2, 3 * radius2, 3 * radius2, 0.0)).sigma_px
    top = refine_beside_rim(image, cam, start, -rim - 0.8, far, GaugeParams(), sigma)
    assert top is not None
    assert abs(top.radius - radius) < 0.04, (top, radius, rim, blur)


def test_silhouette_lines_touch_both_circles():
    """The wall's silhouette in the top view: the outer common tangents of
    the top and foot circles, none where one circle holds the other."""
    from stages.rig.gauge import silhouette_lines
    rng = np.random.default_rng([18, 41])
    for _ in range(5):
        r1, r2 = rng.uniform(150, 250), rng.uniform(100, 150)
        a = rng.uniform(0, 2 * np.pi)
        c1 = rng.uniform(0, 100, 2)
        c2 = c1 + (r1 - r2 + rng.uniform(5, 100)) * np.array([np.cos(a), np.sin(a)])
        top, foot = Ellipse(*c1, r1, r1, 0.0), Ellipse(*c2, r2, r2, 0.0)
        lines = silhouette_lines(top, foot)
        assert len(lines) == 2
        for a, b in lines:
            assert abs(np.hypot(*(a - c1)) - r1) < 1e-9 and abs(np.hypot(*(b - c2)) - r2) < 1e-9
            # Tangent at both points: the segment is perpendicular to both radii.
            assert abs((b - a) @ (a - c1)) < 1e-6 * r1 * np.hypot(*(b - a))
            assert abs((b - a) @ (b - c2)) < 1e-6 * r2 * np.hypot(*(b - a))
    assert silhouette_lines(Ellipse(0, 0, 200, 200, 0), Ellipse(5, 0, 180, 180, 0)) == ()


def test_weighted_circle_fit():
    """Points with no weight do not move the circle; equal weights give the
    least-squares circle."""
    from stages.rig.gauge import fit_circle_weighted
    rng = np.random.default_rng([18, 43])
    phi = rng.uniform(0, 2 * np.pi, 400)
    pts = np.column_stack([1500 + 210 * np.cos(phi), 900 + 210 * np.sin(phi)])
    pts += rng.normal(0, 0.01, pts.shape)
    w = np.ones(len(pts))
    pts[:40] += 3.0 * np.column_stack([np.cos(phi[:40]), np.sin(phi[:40])])
    w[:40] = 1e-9
    e = fit_circle_weighted(pts, w)
    assert abs(e.cx - 1500) < 3e-3 and abs(e.cy - 900) < 3e-3 and abs(e.a - 210) < 3e-3
    assert e.a == e.b
    full = fit_circle_weighted(pts, np.ones(len(pts)))
    assert full.a > 210.1


def rimmed_disc(rng, rim_px, blur, size=480):
    """A blurred disc with a ring ``rim_px`` wide inside its edge, darker or
    brighter than both its sides, the inside shaded radially and both sides'
    grey levels changing around the circle (a cylinder's top has floor or
    inner wall inside, table or outer wall outside); an undistorted,
    untilted camera, so the top view is the image. Returns (camera, image,
    centre, radius)."""
    radius = rng.uniform(120.0, 200.0)
    centre = size / 2 + rng.uniform(-3.0, 3.0, 2)
    n = 4                                                          # supersampling per side
    u = (np.arange(size * n) + 0.5) / n - 0.5
    dx, dy = np.meshgrid(u - centre[0], u - centre[1])
    rho, phi = np.hypot(dx, dy), np.arctan2(dy, dx)
    edge = 140.0 + rng.uniform(20.0, 40.0) * np.cos(phi - rng.uniform(0, 2 * np.pi))
    outside = (edge.mean() + rng.choice([-1.0, 1.0]) * rng.uniform(40.0, 70.0)
               + rng.uniform(10.0, 25.0) * np.cos(phi - rng.uniform(0, 2 * np.pi)))
    slope = rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 2.5)       # grey levels per px inward
    inside = edge + slope * np.clip(radius - rim_px - rho, 0.0, 20.0)
    grey = np.where(rho > radius, outside, inside)
    if rng.uniform() < 0.5:
        ring = max(edge.max(), outside.max()) + rng.uniform(20.0, 50.0)
    else:
        ring = min(edge.min(), outside.min()) - rng.uniform(20.0, 50.0)
    grey = np.where((rho <= radius) & (rho > radius - rim_px), ring, grey)
    grey = grey.reshape(size, n, size, n).mean(axis=(1, 3))
    image = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), blur)
    image = np.clip(np.rint(image + rng.normal(0.0, 1.0, image.shape)), 0, 255).astype(np.uint8)
    cam = plane_camera((size, size), 1000.0, 500.0, dist=(0.0,) * 5, principal_offset_px=(0.5, 0.5))
    return cam, image, centre, radius


@pytest.mark.parametrize("seed", range(4))
def test_a_rim_narrower_than_the_blur_is_told_from_the_step(seed):
    """A ring 1-2.5 px wide under a blur of 1-1.5 px, dark or bright, inside
    a disc's edge: its two edges merge with the step into one blurred edge,
    and no contour of its own is found. Fitted as two free steps, or one,
    the top landed on the merged edge (up to half a px or more off: a small
    cylinder 1 px off its top read 93.5 % of its height). A box of one
    width and grey level all round at the step's outer edge, the blur
    measured on an isolated edge, puts the top within a few hundredths of
    a px."""
    from stages.rig.gauge import refine_beside_rim, refine_edge
    rng = np.random.default_rng([18, 53, seed])
    rim, blur = rng.uniform(1.0, 2.5), rng.uniform(1.0, 1.5)
    cam, image, centre, radius = rimmed_disc(rng, rim, blur)
    # The contour as the gauge finds it, on the merged edge.
    start = Ellipse(centre[0] + 0.3, centre[1] - 0.2, radius - 0.5 * rim, radius - 0.5 * rim, 0.0)
    far = Ellipse(centre[0], centre[1], 3 * radius, 3 * radius, 0.0)
    cam2, alone, centre2, radius2, _ = shaded_disc(rng, blur=blur)
    sigma = refine_edge(alone, cam2, Ellipse(*centre2, radius2, radius2, 0.0),
                        Ellipse(*centre2, 3 * radius2, 3 * radius2, 0.0)).sigma_px
    top = refine_beside_rim(image, cam, start, None, far, GaugeParams(), sigma)
    assert top is not None
    assert abs(top.radius - radius) < 0.04, (top, radius, rim, blur)
    assert np.hypot(top.cx - centre[0], top.cy - centre[1]) < 0.04, (top, centre, rim, blur)
