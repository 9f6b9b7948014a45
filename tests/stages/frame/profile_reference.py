"""The per-frame profile as it was before the compiled kernel (numpy, one
step at a time): the reference ``stages.frame.profile.frame_profile`` is held
to (``test_profile_kernel.py``). Only the tests use it."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable


import numpy as np

from stages.frame.detect import flags as F
from stages.frame.detect.classical import LineDetection
from stages.frame.laserplane import fit_plane, plane_residual
from stages.frame.rectify import Rectification, rectified_rows, rectify_points
from stages.frame.triangulate import ray_plane_points, stereo_points, to_world
from stages.filters import running_nanmedian
from stages.frame.profile import choose_tracks, profile_points

Detector = Callable[[np.ndarray], LineDetection]


def _step_row(prof: np.ndarray, smooth_rows: int) -> float:
    """Subpixel row of the strongest dark-to-bright step of a row profile."""
    k = np.ones(2 * smooth_rows + 1, np.float32) / (2 * smooth_rows + 1)
    sm = np.convolve(prof, k, mode="same")
    grad = np.diff(sm)
    i = int(np.argmax(grad[smooth_rows:-smooth_rows])) + smooth_rows
    if i + 9 > prof.size:  # the step is at the profile's end: no bright side to measure
        return float("nan")
    lo = float(np.mean(prof[max(i - 8, 0): max(i - 3, 1)]))
    hi = float(np.mean(prof[i + 4: i + 9]))
    if not hi > lo:
        return float("nan")
    mid = 0.5 * (lo + hi)
    for j in range(max(i - 4, 0), min(i + 5, prof.size - 1)):
        if prof[j] < mid <= prof[j + 1]:
            return j + (mid - prof[j]) / (prof[j + 1] - prof[j])
    return float("nan")


def edge_row(image: np.ndarray, line: np.ndarray, group_px: int = 16,
             exclude_px: float = 15.0, smooth_rows: int = 2, search_rows: int = 60) -> float:
    """Subpixel image row (px, stored image) of the part's top outer edge
    where the laser sheet meets it.

    The edge is found in groups of ``group_px`` columns (the strongest
    dark-to-bright step of each group's mean row profile, leaving out columns
    within ``exclude_px`` of the laser), a parabola ``v(u)`` is fitted to the
    groups, and it is read at the laser's column at the top of the line
    (``line``: the detected centre per row). There the edge point lies in the
    laser sheet, so a sideways shake of the part does not move it; elsewhere
    the rim's slope in the image would. Only ``search_rows`` rows either
    side of the line's first row are searched. NaN if it cannot be found.
    """
    ok = np.flatnonzero(np.isfinite(line))
    if ok.size < 10:
        return float("nan")
    u_top = float(np.median(line[ok[:10]]))
    # The edge is where the line begins: look only in rows around there.
    r0 = max(int(ok[0]) - search_rows, 0)
    image = image[r0:int(ok[0]) + search_rows]
    rows, cols = image.shape
    us, vs = [], []
    for c0 in range(0, cols - group_px + 1, group_px):
        centre = c0 + 0.5 * (group_px - 1)
        if abs(centre - u_top) <= exclude_px + 0.5 * group_px:
            continue
        v = _step_row(image[:, c0:c0 + group_px].astype(np.float32).mean(axis=1), smooth_rows)
        if np.isfinite(v):
            us.append(centre)
            vs.append(v)
    if len(us) < 4:
        return float("nan")
    u, v = np.asarray(us), np.asarray(vs)
    keep = np.ones(u.size, bool)
    for _ in range(3):
        coef = np.polyfit(u[keep] - u_top, v[keep], 2)
        resid = np.abs(np.polyval(coef, u - u_top) - v)
        new = resid <= max(3.0 * np.median(resid[keep]) * 1.4826, 0.05)
        if new.sum() < 4 or np.array_equal(new, keep):
            break
        keep = new
    return float(np.polyval(coef, 0.0)) + r0

#: Flags that make one camera's row untrustworthy for stereo.
UNTRUSTED = F.HELD | F.SATURATED


@dataclass(frozen=True)
class ProfileParams:
    """Parameters of the per-frame profile (mm, px)."""

    plane_tolerance_mm: float = 0.15
    plane_tolerance_px: float = 0.2
    min_plane_points: int = 50
    spike_half_rows: int = 5
    spike_tolerance_mm: float = 0.5
    repair_half_rows: int = 10
    repair_tolerance_mm: float = 1.5
    repair_tolerance_px: float = 0.2
    doubt_margin_px: float = 0.1
    judge_reach_px: float = 1.5
    judge_ratio: float = 3.0
    chain_gap_rows: int = 3
    chain_bend_px: float = 0.5
    plane_error_px: float = 0.1
    plane_blocks: int = 12
    lone_run_rows: int = 10
    repair_noise_px: float = 0.1
    repair_bright_ratio: float = 1.3
    repair_bright_half_rows: int = 100
    reference_band_mm: float = 8.0
    #: The detector's floor (grey) below which a partly lit row at a hole's
    #: edge goes undetected (``ClassicalParams.min_peak_grey``).
    edge_floor_grey: float = 12.0
    #: The share of the triangulation angle at which each camera must see the
    #: plane (``fit_plane``).
    view_share: float = 0.25
    #: A scan's plane as a prior (``fit_plane``'s ``prior``).
    prior_tolerance_mm: float = 0.1
    prior_margin: float = 0.05
    prior_angle_deg: float = 0.75

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class FrameProfile:
    """A frame's profile, one entry per rectified row."""

    xyz: np.ndarray          # (rows, 3) float32, turntable frame (mm), NaN none
    flags: np.ndarray        # (rows,) uint16
    u_left: np.ndarray       # (rows,) float32 rectified column (px)
    u_right: np.ndarray      # (rows,) float32
    plane: np.ndarray        # (4,) float64: n (rectified left frame), d (mm); NaN if none
    reference: np.ndarray    # (3,) radial x (mm) below the top edge, edge row (px, sensor), depth (mm)
    edge: np.ndarray | None = None  # (rows,) float32: see ``gap_edges``; NaN elsewhere


def camera_gap_edges(det: LineDetection, min_peak_grey: float, full: float = 0.9,
                     max_partial_rows: int = 3, ref_rows: tuple[int, int] = (3, 12)
                     ) -> list[tuple[int, int, float]]:
    """Where one camera's line stops at a gap (a hole), below the row step.

    A row the edge of a hole crosses is lit over part of its height, and its
    line's amplitude is that share of the full line's (the rows just before,
    ``ref_rows`` away). From the last row lit in full, the edge lies half a
    row on plus the shares of the partly lit rows after it, plus half the
    share the first undetected row can have (below the detection floor,
    ``min_peak_grey`` against the full amplitude).

    Returns
    -------
    list of (row, direction, edge)
        The detected stored row bounding each gap, the direction (+1 or -1)
        into the gap, and the edge (fractional stored row).
    """
    found = np.isfinite(det.centre)
    n = found.size
    out: list[tuple[int, int, float]] = []
    if found.sum() < 2 * ref_rows[1]:
        return out
    idx = np.flatnonzero(found)
    steps = np.flatnonzero(np.diff(idx) > 1)
    bounds = [(int(idx[i]), 1) for i in steps] + [(int(idx[i + 1]), -1) for i in steps]
    for r_b, direction in bounds:
        ref = [r_b - direction * k for k in range(ref_rows[0], ref_rows[1] + 1)]
        ref = [r for r in ref if 0 <= r < n and found[r]]
        if len(ref) < 3:
            continue
        a_ref = float(np.median(det.peak[ref]))
        if not a_ref > 0:
            continue
        shares = []
        r = r_b
        for _ in range(max_partial_rows + 1):
            if not (0 <= r < n and found[r]):
                break
            f = min(max(float(det.peak[r]) / a_ref, 0.0), 1.0)
            if f >= full:
                break
            shares.append(f)
            r -= direction
        else:
            continue  # no fully lit row near the gap: no edge to measure from
        if not (0 <= r < n and found[r]):
            continue
        floor = min(1.0, min_peak_grey / a_ref)
        edge = r + direction * (0.5 + sum(shares) + 0.5 * floor)
        out.append((r_b, direction, float(edge)))
    return out


def gap_edges(rect: Rectification, camera_edges: dict[str, list[tuple[int, int, float]]],
              centres: dict[str, np.ndarray], valid: np.ndarray, max_rows: float = 3.0
              ) -> np.ndarray:
    """Each profile point that ends a run before a gap: how far (rectified
    rows, >= 0) the surface goes on past it into the gap, from the cameras'
    ``camera_gap_edges`` (mapped into rectified rows; the two cameras'
    estimates averaged). NaN for every other row.
    """
    n = valid.size
    out = np.full(n, np.nan, np.float32)
    idx = np.flatnonzero(valid)
    if idx.size < 2:
        return out
    steps = np.flatnonzero(np.diff(idx) > 1)
    before, after = idx[steps], idx[steps + 1]   # last point before a gap, first after
    # a lone point between two gaps ends neither
    ends = {1: np.setdiff1d(before, after), -1: np.setdiff1d(after, before)}  # sorted
    marks: dict[int, list[float]] = {}
    for camera, edges in camera_edges.items():
        if not edges:
            continue
        rows = np.array([e[0] for e in edges], np.float64)
        cols = centres[camera][rows.astype(int)]
        # the camera's last rows and its edges, in rectified rows, at once
        _, v = rectify_points(rect, camera, np.concatenate([cols, cols]),
                              np.concatenate([rows, [e[2] for e in edges]]))
        for (r_b, direction, _), vb, ve in zip(edges, v[:rows.size], v[rows.size:]):
            if not (np.isfinite(vb) and np.isfinite(ve)):
                continue
            # the profile's end point on this side nearest the camera's last
            # row (the lower one of two as near), within max_rows
            cand = ends[direction]
            j = int(np.searchsorted(cand, vb))
            near = [int(q) for q in cand[max(j - 1, 0):j + 1] if abs(q - vb) <= max_rows]
            if not near:
                continue
            r = min(near, key=lambda q: abs(q - vb))
            ext = direction * (ve - r)
            if 0.0 <= ext <= max_rows:
                marks.setdefault(r, []).append(float(ext))
    for r, exts in marks.items():
        out[r] = np.float32(np.mean(exts))
    return out


def _depth_deviation(depth: np.ndarray, good: np.ndarray, half: int) -> np.ndarray:
    """|depth - running median of the good depths| (mm), NaN-aware."""
    return np.abs(depth - running_nanmedian(np.where(good, depth, np.nan), half))


def _depth_near(depth: np.ndarray, good: np.ndarray, half: int) -> np.ndarray:
    """The depth the good points around each row suggest (mm): their running
    median, interpolated across gaps (a highlight band has none inside)."""
    med = running_nanmedian(np.where(good, depth, np.nan), half)
    ok = np.flatnonzero(np.isfinite(med) & good)
    if ok.size < 2:
        return np.full(depth.shape, np.nan)
    return np.interp(np.arange(depth.size), ok, med[ok])


def frame_profile(left: np.ndarray, right: np.ndarray, rect: Rectification,
                  world: tuple[np.ndarray, np.ndarray], detector: Detector,
                  params: ProfileParams = ProfileParams(),
                  prior: np.ndarray | None = None) -> FrameProfile:
    """Triangulate one stereo frame (``prior``: the scan's plane (4,), or None).

    Parameters
    ----------
    left, right:
        Stored images (rows, cols), uint8 or uint16.
    rect:
        The rig's rectification with the scan's windows.
    world:
        ``(R_cw, t_cw)`` of the turntable frame in the left camera frame.
    detector:
        A function image -> :class:`LineDetection`.
    """
    det_l, det_r = detector(left), detector(right)

    def points(a: LineDetection, b: LineDetection) -> tuple:
        return profile_points(_route(left, a, b, rect, world, params, prior))

    def rows_of(cam: int, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return rectify_points(rect, ("left", "right")[cam], cols, rows)[1]

    # The product's choice between each camera's two tracks, on this route.
    det_l, det_r = choose_tracks(det_l, det_r, points, rectified_rows=rows_of)
    return _route(left, det_l, det_r, rect, world, params, prior)


def _route(left: np.ndarray, det_l: LineDetection, det_r: LineDetection, rect: Rectification,
           world: tuple[np.ndarray, np.ndarray], params: ProfileParams,
           prior: np.ndarray | None = None) -> FrameProfile:
    """Everything after the detector."""
    n = rect.rows
    cols_rect, flags_rect, doubt_rect, peak_rect = {}, {}, {}, {}
    camera_edges: dict[str, list] = {}
    centres: dict[str, np.ndarray] = {}
    for camera, det in (("left", det_l), ("right", det_r)):
        camera_edges[camera] = camera_gap_edges(det, params.edge_floor_grey)
        centres[camera] = det.centre
        if camera == "left":
            edge = edge_row(left, det.centre) + rect.windows["left"][1]
        raw_rows = np.arange(det.centre.size, dtype=np.float64)
        u, v = rectify_points(rect, camera, det.centre, raw_rows)
        cols_rect[camera], flags_rect[camera] = rectified_rows(u, v, det.flags, n)
        doubt_rect[camera] = _rectified_doubt(u, v, det, n)
        peak_rect[camera] = _rectified_doubt(u, v, LineDetection(det.centre, det.peak, det.width,
                                                                 det.flags, doubt=det.peak), n)
    ul, ur = cols_rect["left"], cols_rect["right"]
    fl, fr = flags_rect["left"], flags_rect["right"]
    stereo = stereo_points(rect, ul, ur)
    both = np.isfinite(stereo[:, 0]) & ((fl | fr) & UNTRUSTED == 0)
    centres_mm = np.array([[0.0, 0.0, 0.0], [rect.baseline_mm, 0.0, 0.0]])
    plane = fit_plane(stereo[both], min_points=params.min_plane_points, cameras=centres_mm,
                      view_share=params.view_share,
                      prior=None if prior is None else (np.asarray(prior[:3]), float(prior[3])),
                      prior_tolerance_mm=params.prior_tolerance_mm,
                      prior_margin=params.prior_margin,
                      prior_angle_deg=params.prior_angle_deg)
    xyz = np.where(both[:, None], stereo, np.nan)
    out_flags = (fl | fr).astype(np.uint16) & ~np.uint16(F.HELD | F.SATURATED)
    if plane is not None:
        resid = np.abs(plane_residual(stereo, plane))
        from_left = ray_plane_points(rect, "left", ul, plane)
        from_right = ray_plane_points(rect, "right", ur, plane)
        # The right column the plane predicts from the left one.
        f, cx_r, baseline = rect.P1[0, 0], rect.P2[0, 2], rect.baseline_mm
        pred = f * (from_left[:, 0] - baseline) / from_left[:, 2] + cx_r
        with np.errstate(invalid="ignore"):
            off = both & ((resid > params.plane_tolerance_mm)
                          | ~(np.abs(ur - pred) <= params.plane_tolerance_px))
        # A row off the plane with no flag to say which camera is wrong is
        # dropped (OUTLIER), not guessed; a flagged camera is replaced.
        left_ok = np.isfinite(ul) & (fl & UNTRUSTED == 0) & ~off
        right_ok = np.isfinite(ur) & (fr & UNTRUSTED == 0) & ~off
        good = left_ok & right_ok & both
        # An isolated stereo point far from its neighbours' depth is a
        # mismatch (a stray peak in one camera), not the surface.
        spike = good & (_depth_deviation(stereo[:, 2], good, params.spike_half_rows)
                        > params.spike_tolerance_mm)
        good &= ~spike
        off |= spike
        xyz = np.where(good[:, None], stereo, np.nan)
        # Repair only where the other camera is blinded (its line is there but
        # hidden by a highlight) or sees no line while this one's runs on
        # either side; where both lose it within a few rows, the row is at
        # a hole's edge, and a lone point there is not to be trusted.
        # ... but not inside a gap this camera sees a hole's edges around:
        # the sheet passes through a hole, so the other camera's light
        # there is stray.
        hole_l = _hole_gap(rect, "left", det_l, ul, camera_edges["left"], params.edge_floor_grey)
        hole_r = _hole_gap(rect, "right", det_r, ur, camera_edges["right"],
                           params.edge_floor_grey)
        blind_l = ~hole_l & ((fl & UNTRUSTED > 0)
                             | (~np.isfinite(ul) & _runs_on(ur, params.lone_run_rows)))
        blind_r = ~hole_r & ((fr & UNTRUSTED > 0)
                             | (~np.isfinite(ur) & _runs_on(ul, params.lone_run_rows)))
        only_l = left_ok & ~good & ~right_ok & blind_r
        only_r = right_ok & ~good & ~left_ok & blind_l
        # The plane is poorly held about the line itself (the points are
        # nearly collinear): a repaired point must stay near the depth of
        # the good points around it, or it is not kept.
        near = _depth_near(stereo[:, 2], good, params.repair_half_rows)
        close, devs = [], []
        for camera, u_c, pts_c in (("left", ul, from_left), ("right", ur, from_right)):
            per_px = np.abs(ray_plane_points(rect, camera, u_c + 1.0, plane)[:, 2] - pts_c[:, 2])
            dev = np.abs(pts_c[:, 2] - near)
            devs.append(dev / per_px)
            with np.errstate(invalid="ignore"):
                close.append((dev <= params.repair_tolerance_mm)
                             & (dev / per_px <= params.repair_tolerance_px))
        near_l, near_r = close
        with np.errstate(invalid="ignore"):
            dev_l, dev_r = devs
            clear_l = (dev_l <= params.judge_reach_px) & (dev_r >= params.judge_ratio * dev_l)
            clear_r = (dev_r <= params.judge_reach_px) & (dev_l >= params.judge_ratio * dev_r)
            only_l &= (np.abs(from_left[:, 2] - near) <= params.repair_tolerance_mm) \
                & (dev_l <= params.judge_reach_px)
            only_r &= (np.abs(from_right[:, 2] - near) <= params.repair_tolerance_mm) \
                & (dev_r <= params.judge_reach_px)
        # Off the plane: the camera whose ray meets the surface around, or
        # where both do, the one less pulled by stray light.
        judge = off & ((fl | fr) & UNTRUSTED == 0)
        dl, dr = doubt_rect["left"], doubt_rect["right"]
        both_near = near_l & near_r
        by_doubt_l = both_near & (dr - dl >= params.doubt_margin_px)
        by_doubt_r = both_near & (dl - dr >= params.doubt_margin_px)
        take_l = ~both_near & (near_l | clear_l)
        take_r = ~both_near & ~take_l & (near_r | clear_r)
        with np.errstate(invalid="ignore"):
            rest = ~both_near & ~take_l & ~take_r
            take_l |= rest & (dev_l <= params.judge_reach_px) & (dr - dl >= params.doubt_margin_px)
            take_r |= rest & ~take_l & (dev_r <= params.judge_reach_px) \
                & (dl - dr >= params.doubt_margin_px)
        # ... but where one camera's line is brightened by a merged
        # highlight, that one is pulled, and the other's is taken.
        bright_l = _brightened(ul, fl, peak_rect["left"], params)
        bright_r = _brightened(ur, fr, peak_rect["right"], params)
        one_bright = bright_l != bright_r
        with np.errstate(invalid="ignore"):
            by_bright_l = one_bright & bright_r & (dev_l <= params.judge_reach_px)
            by_bright_r = one_bright & bright_l & (dev_r <= params.judge_reach_px)
        only_l |= judge & (by_bright_l | (~one_bright & (by_doubt_l | take_l)))
        only_r |= judge & (by_bright_r | (~one_bright & (by_doubt_r | take_r)))
        # Only where the plane is known well enough for a ray's point.
        sure_l = _plane_sure(rect, stereo, good, plane, "left", ul, from_left, params)
        sure_r = _plane_sure(rect, stereo, good, plane, "right", ur, from_right, params)
        # ... and where the camera's line is steady.
        sure_l &= _steady(ul, 2 * params.repair_half_rows, params.repair_noise_px)
        sure_r &= _steady(ur, 2 * params.repair_half_rows, params.repair_noise_px)
        # ... and where its line is not brightened by a merged highlight.
        only_l &= sure_l & ~bright_l
        only_r &= sure_r & ~bright_r
        # ... and not from a DOUBLE ray where the other camera found a line
        # but HELD it.
        only_l &= ~(((fl & F.DOUBLE) > 0) & ((fr & F.HELD) > 0) & np.isfinite(ur))
        only_r &= ~(((fr & F.DOUBLE) > 0) & ((fl & F.HELD) > 0) & np.isfinite(ul))
        # Blinded rows whose ray continues the profile from the points kept.
        per = [np.abs(ray_plane_points(rect, cam, u_c + 1.0, plane)[:, 2] - pts_c[:, 2])
               for cam, u_c, pts_c in (("left", ul, from_left), ("right", ur, from_right))]
        cand_l = left_ok & sure_l & ~right_ok & blind_r
        cand_r = right_ok & sure_r & ~left_ok & blind_l
        # ... at constant depth, or along the slope of the last two points
        # kept, bending by at most ``chain_bend_px`` a row; a DOUBLE centre
        # continues the chain but is not taken.
        keep_l = ((fl & F.DOUBLE) == 0) & ~bright_l
        keep_r = ((fr & F.DOUBLE) == 0) & ~bright_r
        gap = params.chain_gap_rows
        for order in (range(n), range(n - 1, -1, -1)):
            last_r, last_z = -10 ** 9, 0.0
            prev_r, prev_z = -10 ** 9, 0.0
            seen = [False, False]   # a column of each camera since the last point kept
            for r in order:
                z = np.nan
                if good[r]:
                    z = stereo[r, 2]
                elif only_l[r]:
                    z = from_left[r, 2]
                elif only_r[r]:
                    z = from_right[r, 2]
                elif last_r > -10 ** 9:
                    # Across a longer gap: only the camera with no column in
                    # it, at the last point's depth.
                    near = abs(r - last_r) <= gap
                    slope = (last_z - prev_z) / (last_r - prev_r) \
                        if near and abs(last_r - prev_r) <= gap else 0.0
                    pred = last_z + slope * (r - last_r)
                    bend = params.chain_bend_px * abs(r - last_r) if near else 0.0
                    for c, (cand, take, keep, pts_c, p_c) in enumerate((
                            (cand_l, only_l, keep_l, from_left, per[0]),
                            (cand_r, only_r, keep_r, from_right, per[1]))):
                        if cand[r] and (near or not seen[c]) and (
                                abs(pts_c[r, 2] - last_z) <= params.repair_tolerance_px * p_c[r]
                                or abs(pts_c[r, 2] - pred) <= bend * p_c[r]):
                            take[r] = keep[r]
                            z = pts_c[r, 2]
                            break
                if np.isfinite(z):
                    prev_r, prev_z = last_r, last_z
                    last_r, last_z = r, z
                    seen = [False, False]
                else:
                    seen = [seen[0] or bool(np.isfinite(ul[r])),
                            seen[1] or bool(np.isfinite(ur[r]))]
        xyz[only_l] = from_left[only_l]
        xyz[only_r] = from_right[only_r]
        out_flags[only_l | only_r] |= F.REPAIRED
        out_flags[off] |= F.OUTLIER
        lit = np.isfinite(ul) | np.isfinite(ur) | ((fl | fr) & UNTRUSTED > 0)
        blind = lit & ~(good | only_l | only_r)
        out_flags[blind] |= F.BLINDED
        plane_arr = np.array([*plane[0], plane[1]])
    else:
        plane_arr = np.full(4, np.nan)
    pts = to_world(rect, xyz, *world).astype(np.float32)
    ref = _reference(pts, xyz, params.reference_band_mm, edge)
    edges = gap_edges(rect, camera_edges, centres, np.isfinite(pts[:, 0]))
    return FrameProfile(pts, out_flags, ul.astype(np.float32), ur.astype(np.float32), plane_arr,
                        ref, edges)


def _steady(u: np.ndarray, half: int, max_px: float) -> np.ndarray:
    """Where the robust scatter of ``u``'s second differences (a single
    row's noise) is at most ``max_px`` over the ``half`` rows up to each row
    and over those from it on (a side with fewer than ``half // 2`` known
    not judged; at least one judged)."""
    n = u.size
    d2 = np.full(n, np.nan)
    d2[1:-1] = np.abs(u[1:-1] - 0.5 * (u[:-2] + u[2:]))
    out = np.zeros(n, bool)
    for r in range(n):
        sides = []
        for w in (d2[max(r - half, 0):r + 1], d2[r:r + half + 1]):
            w = w[np.isfinite(w)]
            if w.size >= half // 2:
                sides.append(1.4826 * np.median(w) / np.sqrt(1.5) <= max_px)
        out[r] = bool(sides) and all(sides)
    return out


def _clear_of_floor(det: LineDetection, r_b: int, direction: int, floor: float,
                    sigmas: float = 3.0, ref_rows: tuple[int, int] = (3, 12)) -> bool:
    """Whether the median peak of the line's rows ``ref_rows`` before the
    gap edge at ``r_b`` lies ``sigmas`` robust standard deviations (of
    those peaks) above ``floor``."""
    r = r_b - direction * np.arange(ref_rows[0], ref_rows[1] + 1)
    r = r[(r >= 0) & (r < det.centre.size)]
    p = det.peak[r[np.isfinite(det.centre[r])]]
    if p.size < 3:
        return False
    med = np.median(p)
    return bool(med - floor >= sigmas * 1.4826 * np.median(np.abs(p - med)))


def _hole_gap(rect: Rectification, camera: str, det: LineDetection, u: np.ndarray,
              edges: list[tuple[int, int, float]], floor: float) -> np.ndarray:
    """Rectified rows strictly inside a gap of the camera's line with a
    hole's edge (``camera_gap_edges``) at both of its ends, the line before
    each clear of the detection floor (``_clear_of_floor``), and rows mostly
    dark (not HELD or SATURATED), and the rows without a rectified column
    (``u``) that run on from them."""
    centre = det.centre
    n = u.size
    out = np.zeros(n, bool)
    found = np.isfinite(centre)
    ends = {(r_b, d) for r_b, d, _ in edges}
    for r_b, d, _ in edges:
        if d != 1:
            continue
        after = np.flatnonzero(found[r_b + 1:])
        if after.size == 0:
            continue
        nb = r_b + 1 + int(after[0])
        inside = det.flags[r_b + 1:nb]
        if (nb, -1) not in ends or 2 * int(np.sum(inside & UNTRUSTED > 0)) >= inside.size:
            continue
        if not (_clear_of_floor(det, r_b, 1, floor) and _clear_of_floor(det, nb, -1, floor)):
            continue
        _, v = rectify_points(rect, camera, centre[[r_b, nb]], np.array([r_b, nb], np.float64))
        if not np.all(np.isfinite(v)):
            continue
        r = np.arange(n)
        out |= (r > v.min()) & (r < v.max())
    for r in range(1, n):
        out[r] |= out[r - 1] and not np.isfinite(u[r])
    for r in range(n - 2, -1, -1):
        out[r] |= out[r + 1] and not np.isfinite(u[r])
    return out


def _runs_on(u: np.ndarray, rows: int) -> np.ndarray:
    """Whether ``u`` is finite on every row within ``rows`` of each row."""
    lit = np.concatenate(([0], np.cumsum(np.isfinite(u))))
    n = u.size
    r = np.arange(n)
    a, b = r - rows, r + rows + 1
    inside = (a >= 0) & (b <= n)
    out = np.zeros(n, bool)
    out[inside] = lit[b[inside]] - lit[a[inside]] == 2 * rows + 1
    return out


def _plane_sure(rect: Rectification, stereo: np.ndarray, good: np.ndarray, plane,
                camera: str, u: np.ndarray, pts: np.ndarray, params: ProfileParams) -> np.ndarray:
    """Where the plane's delete-a-block jackknife standard error moves a
    ray's point by at most ``plane_error_px`` of the camera's column."""
    nb = params.plane_blocks
    idx = np.flatnonzero(good)
    m = idx.size
    if m < 3 * nb:
        return np.zeros(u.size, bool)
    block = np.minimum(np.arange(m) * nb // m, nb - 1)
    p = stereo[idx]
    cnt = np.bincount(block, minlength=nb).astype(float)
    sm = np.stack([np.bincount(block, p[:, i], minlength=nb) for i in range(3)], -1)
    sp = np.stack([np.stack([np.bincount(block, p[:, i] * p[:, j], minlength=nb)
                             for j in range(3)], -1) for i in range(3)], -2)
    normal = np.asarray(plane[0], float)
    dev = []
    for bi in range(nb):
        c = cnt.sum() - cnt[bi]
        mu = (sm.sum(0) - sm[bi]) / c
        _, vec = np.linalg.eigh((sp.sum(0) - sp[bi]) - c * np.outer(mu, mu))
        nv = vec[:, 0] * (1 if vec[:, 0] @ normal >= 0 else -1)
        dev.append(pts @ nv - nv @ mu)
    dev = np.array(dev)
    se = np.sqrt(((dev - dev.mean(0)) ** 2).sum(0) * (nb - 1) / nb)
    origin = np.array([0.0 if camera == "left" else rect.baseline_mm, 0.0, 0.0])
    ray = pts - origin
    cos = np.abs(ray @ normal) / np.linalg.norm(ray, axis=1)
    per_px = np.linalg.norm(ray_plane_points(rect, camera, u + 1.0, plane) - pts, axis=1)
    with np.errstate(invalid="ignore"):
        return np.isfinite(pts[:, 0]) & (se / np.maximum(cos, 1e-9) <= params.plane_error_px
                                         * per_px)


def _brightened(u: np.ndarray, flags: np.ndarray, peak: np.ndarray,
                params: ProfileParams) -> np.ndarray:
    """Rows whose line is more than ``repair_bright_ratio`` times its own
    unclipped peak around it (running median), grown over the rows next to
    them above ``BRIGHT_FLANK`` of that excess."""
    from stages.frame.profile import BRIGHT_FLANK
    lit = np.where(np.isfinite(u) & (flags & F.SATURATED == 0), peak, np.nan)
    med = running_nanmedian(lit, params.repair_bright_half_rows)
    with np.errstate(invalid="ignore"):
        out = lit > params.repair_bright_ratio * med
        above = lit > (1.0 + (params.repair_bright_ratio - 1.0) * BRIGHT_FLANK) * med
    for order in (range(1, u.size), range(u.size - 2, -1, -1)):
        step = 1 if order.step == 1 else -1
        for r in order:
            if out[r - step] and above[r]:
                out[r] = True
    return out


def _rectified_doubt(u: np.ndarray, v: np.ndarray, det: LineDetection, n: int) -> np.ndarray:
    """Per rectified row, the larger ``doubt`` of the two stored rows around
    it (as ``rectified_rows`` brackets them)."""
    doubt = np.zeros(u.size) if det.doubt is None else np.nan_to_num(det.doubt, nan=0.0)
    idx = np.flatnonzero(np.isfinite(u))
    if idx.size < 2:
        return np.zeros(n)
    order = np.argsort(v[idx], kind="stable")
    idx, vv = idx[order], v[idx][order]
    p = np.clip(np.searchsorted(vv, np.arange(n, dtype=np.float64), side="right") - 1,
                0, idx.size - 2)
    return np.maximum(doubt[idx[p]], doubt[idx[p + 1]])


def _reference(xyz: np.ndarray, xyz_rect: np.ndarray, band_mm: float, edge: float) -> np.ndarray:
    """The part's top outer edge, what vibration cancellation compares with
    its steady state: the median radial x (mm) of the points within
    ``band_mm`` below the topmost one, the edge's image row (px) and the
    depth of those points from the left camera (mm)."""
    z = xyz[:, 2]
    ok = np.isfinite(z)
    if not ok.any():
        return np.array([np.nan, edge, np.nan])
    near = ok & (z > float(np.max(z[ok])) - band_mm)
    return np.array([float(np.median(xyz[near, 0])), edge, float(np.median(xyz_rect[near, 2]))])
