"""One stereo frame -> one 3D profile: the per-frame route of the product.

detect (each camera, stored rows; its best track and its second track) ->
choose each camera's track stretch by stretch on the laser plane
(``choose_tracks``) -> rectify the centres -> resample at
rectified rows -> stereo triangulation -> laser plane from the frame's own
good points -> cross-camera repair: rows that one camera does not see well
(a merged highlight, a clipped peak) are triangulated from the other camera's
ray and the plane; rows off the plane with no flag to blame either camera
are dropped as outliers -> turntable frame.

After the two detector calls, the whole route is one compiled kernel
(``_frame_kernel``, numba, without the GIL; run once more for every stretch
``choose_tracks`` tries): two frames run truly at once on two threads. The
numpy functions of ``rectify``, ``triangulate`` and ``laserplane`` are the
reference it is held to (``tests/stages/frame``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable


import numpy as np
from stages.jit import njit  # numba's, compiled on first call

from stages.frame.detect import flags as F
from stages.frame.detect.classical import LineDetection
from stages.frame.rectify import (Rectification, RectificationMap, rectification_map,
                                  rectify_mapped, rectify_points_mapped)
from stages.filters import _running_nanmedian
from stages.frame.laserplane import (CONSENSUS_ANCHORS, CONSENSUS_TOLERANCE_MM,
                                     PRIOR_ANGLE_DEG, PRIOR_MARGIN, PRIOR_TOLERANCE_MM,
                                     SCAN_PLANE_FRAMES)
from stages.frame.triangulate import stereo_points
from stages.frame.vibration import edge_row

Detector = Callable[[np.ndarray], LineDetection]

#: Flags that make one camera's row untrustworthy for stereo.
UNTRUSTED = F.HELD | F.SATURATED


@dataclass(frozen=True)
class ProfileParams:
    """Parameters of the per-frame profile (mm, px)."""

    plane_tolerance_mm: float = 0.15
    #: ... and the two cameras agree with the plane within this (px): the
    #: right camera's column against the one the plane predicts from the
    #: left's. A column a few tenths of a px off is a radial error of about
    #: 0.1 mm on the thesis rig but moves the stereo point only some um off
    #: the plane, far inside ``plane_tolerance_mm``.
    plane_tolerance_px: float = 0.2
    min_plane_points: int = 50
    spike_half_rows: int = 5
    spike_tolerance_mm: float = 0.5
    repair_half_rows: int = 10
    repair_tolerance_mm: float = 1.5
    #: A point from one camera's ray on the plane (a repair) lies within
    #: this of the depth the good points around it suggest, in px of that
    #: camera's column (the depth a column error of this much makes).
    repair_tolerance_px: float = 0.2
    #: Where the cameras disagree on the plane and both rays are within
    #: ``repair_tolerance_px`` of the surface around, the camera whose
    #: centre is less pulled by stray light (``LineDetection.doubt``, px)
    #: by at least this margin is taken; otherwise the row is a hole.
    doubt_margin_px: float = 0.1
    #: ... and where only one is near the surface around but farther than
    #: ``repair_tolerance_px`` (the surface curves across a long stretch
    #: one camera lost), it is taken if within ``judge_reach_px`` and the
    #: other camera's ray ``judge_ratio`` times as far.
    judge_reach_px: float = 1.5
    judge_ratio: float = 3.0
    #: A point from one camera's ray is only as good as the laser plane
    #: where the ray meets it: a repair is taken only where the plane's
    #: standard error there (``PLANE_BLOCKS``) moves the point by at most
    #: this much, in px of that camera's column. The good points mostly lie
    #: at one depth, so the plane's tilt is known loosely, and a repair at
    #: another depth (a flange) can be 0.1 mm off with a perfect column.
    plane_error_px: float = 0.1
    #: A camera that sees no line on a row lets the other's ray be taken
    #: there (as where it is blinded) only if the other's line runs on for
    #: this many rows either side: at a hole's edge the two lose the line a
    #: few rows apart (``camera_gap_edges``' partly lit rows), and a lone
    #: point there is not to be trusted. Nor is any ray of the other camera
    #: inside a hole as this one sees it (``_hole_gap``: its line, clear of
    #: the detection floor, cut by a hole's edges on both sides, dark
    #: between): the sheet passes through a hole, and what the other finds
    #: there is stray light.
    lone_run_rows: int = 10
    #: A ray is taken (a repair) only where its camera's line is steady:
    #: the robust row-to-row scatter of its column over twice
    #: ``repair_half_rows`` rows on each side (``_steady``) at most this
    #: (px). A stereo point has the other camera to check its noise; a
    #: repair has none, and 0.2 px of column is about 0.1 mm on the thesis
    #: rig (a clean line scatters by 0.01 to 0.04 px, a faint or broken one
    #: by tenths).
    repair_noise_px: float = 0.1
    #: A ray is taken (a repair) only where its camera's line is no
    #: brighter than this factor times its own unclipped peak along the
    #: ``repair_bright_half_rows`` rows either side (the running median):
    #: a line's amplitude changes slowly along it (the surface's
    #: reflectance and slant), so a line that brightens by itself is a
    #: highlight or glint merged with it, whose light pulls its centre by
    #: tenths of a px. A stereo point has the other camera to catch that
    #: pull (the laser plane); a repair has none. The row is a hole
    #: instead (its neighbours keep the profile). Where the cameras
    #: disagree on the plane and one camera's line is brightened so, that
    #: one is the one pulled, and the other's ray is taken (within
    #: ``judge_reach_px``): the pull moves the stereo points on the hump's
    #: fainter flanks too, and with them the surface around that would
    #: otherwise judge.
    repair_bright_ratio: float = 1.3
    repair_bright_half_rows: int = 100
    reference_band_mm: float = 8.0
    #: The detector's floor (grey) below which a partly lit row at a hole's
    #: edge goes undetected (``ClassicalParams.min_peak_grey``).
    edge_floor_grey: float = 12.0
    #: Each camera sees the laser sheet at a slant of at least this share of
    #: the triangulation angle: a plane through one camera's centre (a
    #: straight track in its image) is not the sheet (``fit_plane``).
    view_share: float = 0.25
    #: The second track (``choose_tracks``): stretches of at least this
    #: many rows are tried, the ``track_tries`` longest per camera, and one
    #: replaces the best track where the frame gains this many profile
    #: points per row of it.
    track_min_rows: int = 8
    track_tries: int = 6
    track_gain: float = 0.5
    #: ... and leaves the laser plane within this angle (deg) and offset
    #: (mm, twice the plane tolerance) of where it was.
    track_plane_deg: float = 0.1
    track_plane_mm: float = 0.3
    #: The scan's laser plane (``laserplane.scan_plane``), a prior: a
    #: frame's own plane more than ``prior_angle_deg`` (deg) from it gives
    #: way to it (its normal; the offset refitted) unless the own plane
    #: holds ``prior_margin`` of the frame's points more within
    #: ``prior_tolerance_mm`` (mm; see ``laserplane.fit_plane``). The flow
    #: chooses it among the own planes of ``scan_plane_frames`` frames
    #: spread over the scan (0: no prior, each frame on its own).
    prior_tolerance_mm: float = PRIOR_TOLERANCE_MM
    prior_margin: float = PRIOR_MARGIN
    prior_angle_deg: float = PRIOR_ANGLE_DEG
    scan_plane_frames: int = SCAN_PLANE_FRAMES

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
    centre = np.ascontiguousarray(det.centre, np.float64)
    n = centre.size
    rb, dr, edge = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n)
    count = _camera_gap_edges(centre, np.ascontiguousarray(det.peak, np.float64),
                              float(min_peak_grey), float(full), int(max_partial_rows),
                              int(ref_rows[0]), int(ref_rows[1]), rb, dr, edge)
    return [(int(rb[i]), int(dr[i]), float(edge[i])) for i in range(count)]


def frame_profile(left: np.ndarray, right: np.ndarray, rect: Rectification,
                  world: tuple[np.ndarray, np.ndarray], detector: Detector,
                  params: ProfileParams = ProfileParams(),
                  geometry: "FrameGeometry | None" = None,
                  prior: np.ndarray | None = None) -> FrameProfile:
    """Triangulate one stereo frame.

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
    geometry:
        ``frame_geometry(rect, world)``, made once per part by the caller
        (made here when absent).
    prior:
        The scan's laser plane (4,) (n in the rectified left frame, d mm;
        ``laserplane.scan_plane``), which the frame keeps unless its own
        points clearly say otherwise (``laserplane.fit_plane``); None or
        NaN: the frame's own plane.
    """
    return frame_tracks(left, right, rect, world, detector, params, geometry, prior)[0]


def frame_tracks(left: np.ndarray, right: np.ndarray, rect: Rectification,
                 world: tuple[np.ndarray, np.ndarray], detector: Detector,
                 params: ProfileParams = ProfileParams(),
                 geometry: "FrameGeometry | None" = None, prior: np.ndarray | None = None
                 ) -> tuple[FrameProfile, LineDetection, LineDetection]:
    """``frame_profile`` with the two tracks it was made from (each
    camera's best track, spliced with its second where ``choose_tracks``
    took that)."""
    geo = geometry if geometry is not None else frame_geometry(rect, world)
    best_l, best_r = detector(left), detector(right)
    edge = float(edge_row(left, best_l.centre) + rect.windows["left"][1])
    known: dict = {}
    first = _route(best_l, best_r, geo, params, edge, prior, known)
    # Every pair of tracks routed here, with its profile: the pair that
    # ``choose_tracks`` keeps is one it routed, so its profile is at hand
    # where the edge stays the same (the route is a pure function of the
    # tracks, the geometry, the edge and the prior).
    routed = [(best_l, best_r, first)]

    def points(a: LineDetection, b: LineDetection) -> tuple:
        prof = first if a is best_l and b is best_r else _route(a, b, geo, params, edge, prior,
                                                                known)
        routed.append((a, b, prof))
        return profile_points(prof)

    def rows_of(cam: int, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return rectify_points_mapped(geo.rmap, ("left", "right")[cam], cols, rows)[1]

    det_l, det_r = choose_tracks(best_l, best_r, points, params, rows_of)
    if det_l is best_l and det_r is best_r:
        return first, det_l, det_r
    new_edge = edge
    if det_l is not best_l:
        new_edge = float(edge_row(left, det_l.centre) + rect.windows["left"][1])
    if new_edge == edge or (new_edge != new_edge and edge != edge):
        for a, b, prof in routed:
            if a is det_l and b is det_r:
                return prof, det_l, det_r
    return _route(det_l, det_r, geo, params, new_edge, prior, known), det_l, det_r


def profile_points(prof: FrameProfile, step_mm: float = 0.5) -> tuple:
    """(stereo points, all points, steps, plane, lost, stereo rows) of a frame's
    profile: repairs are the points that are not stereo; steps count
    consecutive points (gaps between them skipped) whose radial x differs
    by more than ``step_mm``; lost counts the rows without a point where
    the cameras disagree (OUTLIER, BLINDED) or only one sees a line, and
    the rows repaired where they disagreed (OUTLIER): the most another
    track could win as stereo points; stereo rows is the mask of the
    rectified rows with a stereo point."""
    ok = np.isfinite(prof.xyz[:, 0])
    x = prof.xyz[ok, 0].astype(np.float64)
    steps = int(np.sum(np.abs(np.diff(x)) > step_mm))
    one = np.isfinite(prof.u_left) != np.isfinite(prof.u_right)
    # A row judged between disagreeing cameras (OUTLIER, then perhaps
    # repaired from one) is lost to stereo as well.
    lost = (~ok & ((prof.flags & (F.OUTLIER | F.BLINDED) > 0) | one)) \
        | (prof.flags & F.OUTLIER > 0)
    stereo = ok & (prof.flags & F.REPAIRED == 0)
    return (int(stereo.sum()), int(ok.sum()), steps,
            np.asarray(prof.plane, np.float64).copy(), int(lost.sum()), stereo)


def same_plane(p: np.ndarray, q: np.ndarray, params: ProfileParams) -> bool:
    """Whether two laser planes (n, d), either orientation, agree: normals
    within ``track_plane_deg`` and offsets within ``track_plane_mm``."""
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        return bool(np.all(np.isfinite(p)) == np.all(np.isfinite(q)))
    if np.dot(p[:3], q[:3]) < 0:
        q = -q
    cos = float(np.clip(np.dot(p[:3], q[:3]), -1.0, 1.0))
    return (np.degrees(np.arccos(cos)) <= params.track_plane_deg
            and abs(p[3] - q[3]) <= params.track_plane_mm)


def stretches(det: LineDetection, alt: LineDetection, min_rows: int) -> list[tuple[int, int]]:
    """The runs of rows ``[a, b)`` of at least ``min_rows`` where the second
    track has a centre and the first has none or one more than 1 px away,
    longest first."""
    c, d = det.centre, alt.centre
    differ = np.isfinite(d) & ~(np.abs(c - d) <= 1.0)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], differ.astype(np.int8), [0]))))
    runs = [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_rows]
    return sorted(runs, key=lambda ab: ab[0] - ab[1])


def splice(det: LineDetection, alt: LineDetection, a: int, b: int) -> LineDetection:
    """``det`` with rows ``[a, b)`` taken from ``alt``."""
    out = LineDetection(det.centre.copy(), det.peak.copy(), det.width.copy(), det.flags.copy(),
                        det.line_width_px, det.seed_row, det.alternative, _doubt(det).copy(),
                        None if det.split is None else det.split.copy())
    for name in ("centre", "peak", "width", "flags", "doubt"):
        getattr(out, name)[a:b] = (_doubt(alt) if name == "doubt" else getattr(alt, name))[a:b]
    if out.split is not None:
        out.split[:, a:b] = np.nan  # the components were of the best track's rows
    return out


def split_stretches(det: LineDetection, min_rows: int) -> list[tuple[int, int]]:
    """The stretches ``[a, b)`` of rows with two components
    (``LineDetection.split``), bridging runs of fewer than ``min_rows`` rows
    without (a row between where the peak read as one), with at least
    ``min_rows`` rows that have them; most such rows first."""
    if det.split is None:
        return []
    has = np.flatnonzero(np.isfinite(det.split[0]) & np.isfinite(det.split[1]))
    if has.size == 0:
        return []
    cut = np.flatnonzero(np.diff(has) > min_rows)
    starts = np.concatenate(([0], cut + 1))
    ends = np.concatenate((cut, [has.size - 1]))
    runs = [(int(has[i]), int(has[j]) + 1, int(j - i + 1)) for i, j in zip(starts, ends)
            if j - i + 1 >= min_rows]
    return [(a, b) for a, b, _ in sorted(runs, key=lambda t: -t[2])]


def take_split(det: LineDetection, rows: np.ndarray, side: int) -> LineDetection:
    """``det`` with ``rows`` centred on their component ``side``
    (``LineDetection.split``; 0: the lower column, 1: the higher)."""
    out = splice(det, det, 0, 0)
    out.centre[rows] = det.split[side, rows]
    return out


def _on_rows(mask: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``mask`` (by rectified row) at the rectified rows ``v`` (rounded;
    False outside it)."""
    i = np.rint(np.nan_to_num(v, nan=-1.0)).astype(np.int64)
    inside = (i >= 0) & (i < mask.size)
    out = np.zeros(i.size, bool)
    out[inside] = mask[i[inside]]
    return out


def _doubt(det: LineDetection) -> np.ndarray:
    """A detection's ``doubt`` (px), 0 where its detector gives none."""
    if det.doubt is None:
        return np.zeros(det.centre.size)
    return np.nan_to_num(np.asarray(det.doubt, np.float64), nan=0.0)


def choose_tracks(det_l: LineDetection, det_r: LineDetection,
                  points: Callable[[LineDetection, LineDetection], tuple],
                  params: ProfileParams = ProfileParams(),
                  rectified_rows: "Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None"
                  = None) -> tuple[LineDetection, LineDetection]:
    """Each camera's track, chosen on the laser plane between its detector's
    best and second-best (``LineDetection.alternative``).

    A stretch of the second track replaces the best one where the frame then
    has more stereo points (``points``: (stereo points on the plane both
    cameras agree on, all points)): a highlight one camera followed gives
    points off the plane through the other camera's line, so the line wins
    there wherever it is in the image. Rows the second track marks as
    untrusted (a clipped or merged line) add no stereo point but let the
    other camera's ray repair them: repairs count, up to the number of
    those rows. On its trusted rows repairs would come from its own rays,
    which is no evidence for it. Two wrong tracks can agree with the plane
    by chance (a highlight in each camera, where the plane maps one onto
    the other), but not with the surface around them: a stretch is taken
    only if the profile gets no more radial steps (``profile_points``).
    The plane is the judge, not the subject: a stretch that moves it (and
    with it which points agree) is not taken.
    The longest stretches are tried first, at most ``track_tries`` per
    camera. Then the rows whose peak may be two (``LineDetection.split``)
    are chosen on the same plane, row by row, where ``rectified_rows``
    (camera 0 or 1, stored columns, stored rows -> rectified rows) tells
    which rows of the profile a stored row makes.
    """
    dets = [det_l, det_r]
    alts = [d.alternative for d in dets]
    if all(a is None for a in alts) and all(d.split is None for d in dets):
        return det_l, det_r
    base = points(*dets)
    for cam in (0, 1):
        if alts[cam] is None:
            continue
        for a, b in stretches(dets[cam], alts[cam], params.track_min_rows)[:params.track_tries]:
            if base[4] < params.track_gain * (b - a):
                continue  # too few rows lost for this stretch to win
            trial = list(dets)
            trial[cam] = splice(dets[cam], alts[cam], a, b)
            n = points(*trial)
            untrusted = int(np.sum(alts[cam].flags[a:b] & UNTRUSTED > 0))
            stereo = n[0] - base[0]
            # Repairs the stretch turns into stereo points are no loss.
            gain = stereo + max(min(n[1] - n[0] - (base[1] - base[0]), untrusted), 0)
            if (gain >= params.track_gain * (b - a) and n[2] <= base[2]
                    and same_plane(n[3], base[3], params)):
                dets, base = trial, n
    # A peak read as two (``LineDetection.split``): a diffused line is the
    # average of its halves (the detector's centre), a line beside a narrow
    # highlight one of them. A highlight is where its camera sees it, the
    # line is on the surface: on each row of a stretch of such rows where
    # the average makes no stereo point, the component the other camera
    # agrees with on the laser plane (a stereo point) is the line; where
    # neither or both do (the other camera cannot tell), the average stays. The rows so changed in a stretch are HELD
    # (see below) and taken together where the profile loses no point,
    # gains no step and keeps its plane.
    if rectified_rows is None:
        return dets[0], dets[1]
    for cam in (0, 1):
        for a, b in split_stretches(dets[cam], params.track_min_rows)[:params.track_tries]:
            det = dets[cam]
            rows = np.flatnonzero(np.isfinite(det.split[0, a:b])) + a
            # Only rows where the average makes no stereo point can gain.
            rows = rows[~_on_rows(base[5], rectified_rows(cam, det.centre[rows], rows))]
            if rows.size < params.track_min_rows or base[4] < params.track_gain * rows.size:
                continue
            good = []
            for side in (0, 1):
                trial = list(dets)
                trial[cam] = take_split(det, rows, side)
                v = rectified_rows(cam, det.split[side, rows], rows)
                good.append(_on_rows(points(*trial)[5], v) & ~_on_rows(base[5], v))
            pick = good[0] != good[1]   # one component agrees, the other not
            if not pick.any():
                continue
            mixed = take_split(det, rows[pick & good[0]], 0)
            mixed.centre[rows[pick & good[1]]] = det.split[1, rows[pick & good[1]]]
            # The component is the line's place, but its centre is still
            # pulled by the other's overlap (tenths of a px, which the plane's
            # tolerance lets through as 0.1 mm): the row is HELD, and the other
            # camera's ray, which agreed, gives its point (a repair).
            mixed.flags[rows[pick]] |= F.HELD
            trial = list(dets)
            trial[cam] = mixed
            n = points(*trial)
            if n[1] >= base[1] and n[2] <= base[2] and same_plane(n[3], base[3], params):
                dets, base = trial, n
    return dets[0], dets[1]


def plane_sample(prof: FrameProfile, rect: Rectification) -> np.ndarray:
    """A frame's stereo points (rectified left frame, mm) from its
    profile's two rectified columns, whichever plane they lie on: what
    ``laserplane.scan_plane`` scores a scan's candidate planes by."""
    pts = stereo_points(rect, np.asarray(prof.u_left, np.float64),
                        np.asarray(prof.u_right, np.float64))
    return pts[np.all(np.isfinite(pts), axis=1)]


def camera_centres(rect: Rectification) -> np.ndarray:
    """The two camera centres (2, 3) in the rectified left frame (mm): the
    ``cameras`` that ``laserplane.scan_plane`` and ``fit_plane`` ask to see
    the laser sheet at a slant."""
    return np.array([[0.0, 0.0, 0.0], [rect.baseline_mm, 0.0, 0.0]])


def _prior_array(prior: np.ndarray | None) -> np.ndarray:
    """A prior plane as the kernel takes it: (4,) float64, NaN for none."""
    if prior is None:
        return np.full(4, np.nan)
    return np.ascontiguousarray(prior, np.float64).reshape(4)


def _rectified(det: LineDetection, cam: int, geo: "FrameGeometry",
               known: dict | None) -> np.ndarray:
    """(2, rows): the rectified (u, v) of a track's centres (``rectify_mapped``
    of each stored row), kept in ``known`` by the identity of its centre
    array. The tracks ``choose_tracks`` tries are the frame's first pair
    with a stretch of rows changed: a camera's track is rectified in full
    once, and a try only on the rows whose centre differs from it to the
    bit (each row's point depends on its own centre alone)."""
    key = (cam, id(det.centre))
    hit = None if known is None else known.get(key)
    if hit is not None and hit[0] is det.centre:
        return hit[1]
    centre = np.asarray(det.centre, np.float64)
    rows = centre.size
    base = None if known is None else known.get((cam, "first"))
    if base is not None and base[0].size == rows:
        uv = base[1].copy()
        todo = np.flatnonzero(centre.view(np.int64) != base[0].view(np.int64))
    else:
        uv = np.empty((2, rows))
        todo = np.arange(rows)
    if todo.size:
        uv[0, todo], uv[1, todo] = rectify_points_mapped(geo.rmap, ("left", "right")[cam],
                                                         centre[todo], todo.astype(np.float64))
    if known is not None:
        # The arrays kept with their uv: an id stays theirs while they live.
        known[key] = (det.centre, uv)
        known.setdefault((cam, "first"), (centre, uv))
    return uv


def _route(det_l: LineDetection, det_r: LineDetection, geo: "FrameGeometry",
           params: ProfileParams, edge: float, prior: np.ndarray | None = None,
           known: dict | None = None) -> FrameProfile:
    """The compiled route after the detector, on two cameras' tracks
    (``known``: rectified centres already made, see ``_rectified``)."""
    sizes = np.array([det_l.centre.size, det_r.centre.size], np.int64)
    size = int(sizes.max())
    centres = np.full((2, size), np.nan)
    uv = np.full((2, 2, size), np.nan)
    peaks = np.zeros((2, size))
    flags = np.zeros((2, size), np.uint16)
    doubts = np.zeros((2, size))
    for cam, det in enumerate((det_l, det_r)):
        centres[cam, :det.centre.size] = det.centre
        doubts[cam, :det.centre.size] = _doubt(det)
        peaks[cam, :det.centre.size] = det.peak
        flags[cam, :det.centre.size] = det.flags
        uv[cam, :, :det.centre.size] = _rectified(det, cam, geo, known)
    n = geo.rows
    pts = np.empty((n, 3), np.float32)
    out_flags = np.empty(n, np.uint16)
    u_rect = np.empty((n, 2), np.float32)
    plane = np.empty(4)
    ref = np.empty(3)
    edges = np.empty(n, np.float32)
    m, p = geo.rmap, params
    _frame_kernel(centres, uv, peaks, flags, doubts, sizes, n, m.step_px, m.K, m.dist, m.rot,
                  m.proj, m.window, m.grid, geo.Q, geo.proj, geo.R1, geo.R_cw, geo.t_cw, edge,
                  float(p.plane_tolerance_mm), int(p.min_plane_points), int(p.spike_half_rows),
                  float(p.spike_tolerance_mm), int(p.repair_half_rows),
                  float(p.repair_tolerance_mm), float(p.reference_band_mm),
                  float(p.edge_floor_grey), float(p.view_share), MAX_STEP_PX,
                  float(p.plane_tolerance_px), float(p.repair_tolerance_px),
                  float(p.doubt_margin_px), float(p.judge_reach_px), float(p.judge_ratio),
                  float(p.plane_error_px), int(p.lone_run_rows), float(p.repair_noise_px),
                  float(p.repair_bright_ratio), int(p.repair_bright_half_rows),
                  _prior_array(prior), float(p.prior_tolerance_mm), float(p.prior_margin),
                  float(p.prior_angle_deg),
                  pts, out_flags,
                  u_rect, plane, ref,
                  edges)
    return FrameProfile(pts, out_flags, u_rect[:, 0], u_rect[:, 1], plane, ref, edges)


#: ``rectified_rows``' default: two stored rows farther apart in column
#: straddle a height jump.
MAX_STEP_PX = 1.5


# -- the compiled per-frame kernel ------------------------------------------
# Everything after the detector, for one frame, in one nopython call that
# releases the GIL: the same steps and arithmetic as the numpy functions
# named in each comment (``rectify_points``, ``rectified_rows``,
# ``stereo_points``, ``fit_plane``, ``ray_plane_points``, ``to_world``,
# ``camera_gap_edges``, ``gap_edges``), which stay the reference.

_HELD_SAT = F.HELD | F.SATURATED


@dataclass(frozen=True, eq=False)
class FrameGeometry:
    """What the kernel needs of a rig and a scan, as arrays: the
    rectification map, ``Q``, the rectified left camera's projection
    (focal, principal point, right camera's principal column, baseline),
    ``R1`` and the turntable frame ``(R_cw, t_cw)``."""

    rmap: RectificationMap
    Q: np.ndarray
    proj: np.ndarray       # f, cx, cy, cx_right, baseline (px, px, px, px, mm)
    R1: np.ndarray
    R_cw: np.ndarray
    t_cw: np.ndarray
    rows: int
    window_y: float        # the left window's top row on the sensor (px)


def frame_geometry(rect: Rectification, world: tuple[np.ndarray, np.ndarray]) -> FrameGeometry:
    """Precompute a rig's and a scan's geometry for ``frame_profile``
    (tens of ms; done once per part)."""
    proj = np.array([rect.P1[0, 0], rect.P1[0, 2], rect.P1[1, 2], rect.P2[0, 2],
                     rect.baseline_mm], np.float64)
    return FrameGeometry(rectification_map(rect), np.ascontiguousarray(rect.Q, np.float64),
                         proj, np.ascontiguousarray(rect.R1, np.float64),
                         np.ascontiguousarray(world[0], np.float64),
                         np.ascontiguousarray(world[1], np.float64).reshape(3),
                         rect.rows, float(rect.windows["left"][1]))


@njit(cache=True, nogil=True, error_model="numpy")
def _median_sorted(buf, m):
    if m % 2 == 1:
        return buf[m // 2]
    return 0.5 * (buf[m // 2 - 1] + buf[m // 2])


@njit(cache=True, nogil=True, error_model="numpy")
def _edge_ref_peaks(centre, peak, rb, direction, ref0, ref1, out):
    """The peaks of the detected rows ``ref0`` .. ``ref1`` rows before the
    gap edge at stored row ``rb`` (the gap in ``direction``), into ``out``
    (at least ``ref1 - ref0 + 1`` long); returns their count. The reference
    of a gap edge's full line: ``_camera_gap_edges`` measures the partly
    lit rows' shares against it, ``_clear_of_floor`` its clearance of the
    detection floor."""
    n = centre.shape[0]
    m = 0
    for k in range(ref0, ref1 + 1):
        r = rb - direction * k
        if 0 <= r < n and np.isfinite(centre[r]):
            out[m] = peak[r]
            m += 1
    return m


@njit(cache=True, nogil=True, error_model="numpy")
def _camera_gap_edges(centre, peak, min_peak_grey, full, max_partial_rows, ref0, ref1,
                      out_rb, out_dir, out_edge):
    """``camera_gap_edges`` into preallocated arrays; returns the count."""
    n = centre.shape[0]
    nfound = 0
    for r in range(n):
        if np.isfinite(centre[r]):
            nfound += 1
    if nfound < 2 * ref1:
        return 0
    idx = np.empty(nfound, np.int64)
    m = 0
    for r in range(n):
        if np.isfinite(centre[r]):
            idx[m] = r
            m += 1
    steps = 0
    for i in range(nfound - 1):
        if idx[i + 1] - idx[i] > 1:
            steps += 1
    bounds_r = np.empty(2 * steps, np.int64)
    bounds_d = np.empty(2 * steps, np.int64)
    s = 0
    for i in range(nfound - 1):
        if idx[i + 1] - idx[i] > 1:
            bounds_r[s], bounds_d[s] = idx[i], 1
            bounds_r[steps + s], bounds_d[steps + s] = idx[i + 1], -1
            s += 1
    refs = np.empty(ref1 - ref0 + 1)
    count = 0
    for b in range(2 * steps):
        r_b, direction = bounds_r[b], bounds_d[b]
        m = _edge_ref_peaks(centre, peak, r_b, direction, ref0, ref1, refs)
        if m < 3:
            continue
        a_ref = np.median(refs[:m])
        if not a_ref > 0:
            continue
        shares = 0.0
        r = r_b
        ran_out = True
        for _ in range(max_partial_rows + 1):
            if not (0 <= r < n and np.isfinite(centre[r])):
                ran_out = False
                break
            f = min(max(peak[r] / a_ref, 0.0), 1.0)
            if f >= full:
                ran_out = False
                break
            shares += f
            r -= direction
        if ran_out:
            continue  # no fully lit row near the gap: no edge to measure from
        if not (0 <= r < n and np.isfinite(centre[r])):
            continue
        floor = min(1.0, min_peak_grey / a_ref)
        out_rb[count] = r_b
        out_dir[count] = direction
        out_edge[count] = r + direction * (0.5 + shares + 0.5 * floor)
        count += 1
    return count


@njit(cache=True, nogil=True, error_model="numpy")
def _rows_by_v(u, v, n_rows):
    """The stored rows with a point, sorted by their rectified row ``v``
    (stably), their ``v``, and for each rectified row 0 .. ``n_rows - 1``
    the index among them of the last at or above it (-1 if none)."""
    size = u.shape[0]
    m = 0
    for r in range(size):
        if np.isfinite(u[r]):
            m += 1
    idx0 = np.empty(m, np.int64)
    m = 0
    for r in range(size):
        if np.isfinite(u[r]):
            idx0[m] = r
            m += 1
    order = np.argsort(v[idx0], kind="mergesort")
    idx = idx0[order]
    vv = v[idx]
    pos = np.searchsorted(vv, np.arange(n_rows).astype(np.float64), side="right") - 1
    return idx, vv, pos


@njit(cache=True, nogil=True, error_model="numpy")
def _rectified_rows(u, flags, n_rows, max_step_px, idx, vv, pos, out_u, out_f):
    """``rectified_rows`` into ``out_u``, ``out_f`` (the stored rows by
    rectified row: ``_rows_by_v``)."""
    size = u.shape[0]
    m = idx.shape[0]
    out_u[:] = np.nan
    if m < 2:
        fmax = 0
        for r in range(size):
            fmax = max(fmax, flags[r])
        out_f[:] = fmax
        return
    target = np.arange(n_rows).astype(np.float64)
    near = np.rint(np.interp(target, vv, idx.astype(np.float64)))
    for t_i in range(n_rows):
        tv = target[t_i]
        p = min(max(min(pos[t_i], m - 2), 0), m - 2)
        a, b = idx[p], idx[p + 1]
        use = (tv >= vv[0] and tv <= vv[m - 1] and abs(b - a) == 1
               and abs(u[b] - u[a]) <= max_step_px)
        q = int(near[t_i])
        q = min(max(q, 0), size - 1)
        if use:
            t = (tv - vv[p]) / max(vv[p + 1] - vv[p], 1e-9)
            out_u[t_i] = u[a] * (1 - t) + u[b] * t
            out_f[t_i] = flags[a] | flags[b]
        else:
            out_f[t_i] = flags[q]


@njit(cache=True, nogil=True, error_model="numpy")
def _steady(u, half, max_px, skip, out):
    """Clears ``out[r]`` where a camera's rectified column ``u`` is not
    steady around row r: the robust scatter of its second differences
    (1.4826 times their median magnitude over sqrt(1.5), a single row's
    noise) above ``max_px`` over the ``half`` rows up to r or over those
    from r on (each side alone: a window across the end of a noisy stretch
    would be steady by its other half). A side with fewer than ``half // 2``
    of them known (the line ends there) is not judged; with neither, the
    row is not steady. Rows where ``skip`` (good stereo points, which are
    never repaired) or ``u`` is NaN are left as they are."""
    n = u.shape[0]
    d2 = np.full(n, np.nan)
    for r in range(1, n - 1):
        d2[r] = abs(u[r] - 0.5 * (u[r - 1] + u[r + 1]))
    # Whether a window's median is too large follows from how many of its
    # values are (the test is monotone in the value): running counts of the
    # known values and of those too large, with no median sorted. Only an
    # even count split evenly needs its two middle values, the largest of
    # the small ones and the smallest of the large, averaged as a median.
    known = np.zeros(n + 1, np.int64)
    large = np.zeros(n + 1, np.int64)
    for q in range(n):
        fin = np.isfinite(d2[q])
        known[q + 1] = known[q] + (1 if fin else 0)
        large[q + 1] = large[q] + (1 if fin and 1.4826 * d2[q] / np.sqrt(1.5) > max_px else 0)
    for r in range(n):
        if not out[r] or skip[r] or not np.isfinite(u[r]):
            continue
        judged = False
        for lo, hi in ((max(r - half, 0), r + 1), (r, min(r + half + 1, n))):
            m = known[hi] - known[lo]
            if m < half // 2 or m == 0:
                continue
            judged = True
            c = large[hi] - large[lo]
            k = m // 2
            if m % 2 == 1:
                bad = c >= k + 1
            elif c != k:
                bad = c > k
            else:
                a = -np.inf
                b = np.inf
                for q in range(lo, hi):
                    v = d2[q]
                    if np.isfinite(v):
                        if 1.4826 * v / np.sqrt(1.5) > max_px:
                            b = min(b, v)
                        else:
                            a = max(a, v)
                bad = 1.4826 * ((a + b) / 2) / np.sqrt(1.5) > max_px
            if bad:
                out[r] = False
                break
        if not judged:
            out[r] = False


#: The laser plane's standard error is judged by leaving out, one at a
#: time, this many blocks of consecutive good rows (a jackknife): a line's
#: errors are alike over many rows (a highlight's pull, a subpixel bias),
#: so the scatter of single points about the plane says little of how far
#: the plane itself may be off.
PLANE_BLOCKS = 12


@njit(cache=True, nogil=True, error_model="numpy")
def _jackknife_planes(stereo, good, plane, normals, offsets):
    """The planes (``normals``, ``offsets``: (PLANE_BLOCKS, 3), (PLANE_BLOCKS,))
    fitted (total least squares) through the good stereo points without
    each block of consecutive good rows in turn, each normal on ``plane``'s
    side. False (and nothing written) with fewer than 3 good points a
    block."""
    n = good.shape[0]
    nb = PLANE_BLOCKS
    m = 0
    for r in range(n):
        if good[r]:
            m += 1
    if m < 3 * nb:
        return False
    # Per block: count, sums and sums of products of the coordinates.
    cnt = np.zeros(nb)
    sm = np.zeros((nb, 3))
    sp = np.zeros((nb, 3, 3))
    k = 0
    for r in range(n):
        if good[r]:
            bi = min(k * nb // m, nb - 1)
            cnt[bi] += 1
            for i in range(3):
                sm[bi, i] += stereo[r, i]
                for j in range(3):
                    sp[bi, i, j] += stereo[r, i] * stereo[r, j]
            k += 1
    tc = cnt.sum()
    ts = np.zeros(3)
    tp = np.zeros((3, 3))
    for bi in range(nb):
        ts += sm[bi]
        tp += sp[bi]
    for bi in range(nb):
        c = tc - cnt[bi]
        mu = (ts - sm[bi]) / c
        scat = (tp - sp[bi]) - c * np.outer(mu, mu)
        _, vec = np.linalg.eigh(scat)
        nv = vec[:, 0].copy()
        if nv[0] * plane[0] + nv[1] * plane[1] + nv[2] * plane[2] < 0:
            nv = -nv
        normals[bi] = nv
        offsets[bi] = nv @ mu
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _plane_sure(normals, offsets, known, cand, plane, ray_pts, px_pts, origin_x, max_px, out):
    """``out[r]`` for the rows of ``cand`` (False elsewhere, and everywhere
    unless ``known``): whether the laser plane, as fitted through the good
    stereo points, puts the point of one camera's ray (``ray_pts``, the
    camera at ``(origin_x, 0, 0)``) within ``max_px`` of that camera's
    column at one standard error. The plane's standard error at a point is
    the delete-a-block jackknife's (``PLANE_BLOCKS``, ``_jackknife_planes``)
    of its signed distance from the planes fitted without each block;
    moving the plane by e along its normal moves the ray's point by
    e / cos(ray, normal). ``px_pts``: the ray's point one px of column on.
    Only rows a repair may take (``cand``: the camera has a column there and
    the row no good stereo point) are judged: no other row reads it.
    """
    n = out.shape[0]
    nb = PLANE_BLOCKS
    out[:] = False
    if not known:
        return
    dev = np.empty(nb)
    for r in range(n):
        if not cand[r]:
            continue
        px, py, pz = ray_pts[r, 0], ray_pts[r, 1], ray_pts[r, 2]
        if not np.isfinite(px):
            continue
        mean = 0.0
        for bi in range(nb):
            dev[bi] = normals[bi, 0] * px + normals[bi, 1] * py + normals[bi, 2] * pz - offsets[bi]
            mean += dev[bi]
        mean /= nb
        var = 0.0
        for bi in range(nb):
            var += (dev[bi] - mean) ** 2
        var *= (nb - 1) / nb
        r0, r1, r2 = px - origin_x, py, pz
        norm = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        cos = abs(r0 * plane[0] + r1 * plane[1] + r2 * plane[2]) / norm
        q0, q1, q2 = px_pts[r, 0] - px, px_pts[r, 1] - py, px_pts[r, 2] - pz
        per_px = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        out[r] = np.sqrt(var) / max(cos, 1e-9) <= max_px * per_px


#: A gap's edge is a hole's only where the line before it stands clear of
#: the detection floor by this many times its own row-to-row scatter of
#: peak (``_clear_of_floor``).
HOLE_EDGE_SIGMAS = 3.0
#: ... the peaks read on the rows this far before the edge (as
#: ``camera_gap_edges``' reference rows).
HOLE_EDGE_REF_ROWS = (3, 12)


@njit(cache=True, nogil=True, error_model="numpy")
def _clear_of_floor(centre, peak, rb, direction, floor):
    """Whether the line before the gap edge at stored row ``rb`` (the gap
    in ``direction``) is bright enough for a cut there to be a hole's edge:
    the median of its peak on the reference rows (``HOLE_EDGE_REF_ROWS``)
    at least ``HOLE_EDGE_SIGMAS`` robust standard deviations of those
    peaks above the detection floor ``floor``. A line that faint flickers
    across the floor from row to row: it drops out of detection where it
    merely dims, and its last rows read as fully lit by chance, so its stop
    tells nothing of a hole."""
    ref0, ref1 = HOLE_EDGE_REF_ROWS
    vals = np.empty(ref1 - ref0 + 1)
    m = _edge_ref_peaks(centre, peak, rb, direction, ref0, ref1, vals)
    if m < 3:
        return False
    med = np.median(vals[:m])
    dev = np.empty(m)
    for i in range(m):
        dev[i] = abs(vals[i] - med)
    return med - floor >= HOLE_EDGE_SIGMAS * 1.4826 * np.median(dev)


@njit(cache=True, nogil=True, error_model="numpy")
def _hole_gap(cam, centre, peak, det_flags, u, e_rb, e_dir, count, floor, step, K, dist, rot,
              proj, window, grid, out):
    """``out[r]``: whether rectified row r lies inside a hole as camera
    ``cam`` sees it: a gap of its line with a hole's edge at both ends
    (``_camera_gap_edges``: the line lit in full up to the gap, then cut
    within a few partly lit rows, on each side) whose rows are mostly dark
    at the line's place (HOLE, not HELD or SATURATED: a highlight that
    covers the line abruptly leaves such edges too, but its rows are
    bright). The laser sheet passes through a hole, so neither camera can
    see the line on the surface there: whatever the other camera finds in
    those rows is stray light (a highlight the line had merged with, seen
    on its own), not a point to take from its ray. A line that fades below
    the detection floor ``floor`` (too faint for this camera) ends with no
    such edge and is not blanked; nor one too faint for its stop to tell
    (``_clear_of_floor``, at either end). The blank reaches over the whole run of rectified
    rows without a column (``u``) around such a gap: the partly lit rows
    at its edges often straddle a jump of their centre and give none."""
    out[:] = False
    n = out.shape[0]
    rows = centre.shape[0]
    for i in range(count):
        if e_dir[i] != 1:
            continue
        rb = e_rb[i]
        nb = rb + 1
        bright = 0
        while nb < rows and not np.isfinite(centre[nb]):
            if (det_flags[nb] & _HELD_SAT) > 0:
                bright += 1
            nb += 1
        closed = False
        for j in range(count):
            if e_dir[j] == -1 and e_rb[j] == nb:
                closed = True
        if not closed or 2 * bright >= nb - rb - 1:
            continue
        if not (_clear_of_floor(centre, peak, rb, 1, floor)
                and _clear_of_floor(centre, peak, nb, -1, floor)):
            continue
        _, va = rectify_mapped(cam, centre[rb], float(rb), step, K, dist, rot, proj, window,
                               grid)
        _, vb = rectify_mapped(cam, centre[nb], float(nb), step, K, dist, rot, proj, window,
                               grid)
        if not (np.isfinite(va) and np.isfinite(vb)):
            continue
        lo, hi = min(va, vb), max(va, vb)
        for r in range(max(int(np.floor(lo)) + 1, 0), min(int(np.ceil(hi)), n)):
            if lo < r < hi:
                out[r] = True
    for r in range(1, n):
        if out[r - 1] and not np.isfinite(u[r]):
            out[r] = True
    for r in range(n - 2, -1, -1):
        if out[r + 1] and not np.isfinite(u[r]):
            out[r] = True


#: ``_brightened``: a brightened stretch reaches on over the rows next to
#: it brighter than this share of ``repair_bright_ratio``'s excess.
BRIGHT_FLANK = 0.3


@njit(cache=True, nogil=True, error_model="numpy")
def _brightened(u, flags, peak, good, half, ratio, out):
    """``out[r]``: whether a camera's line on row r (a column ``u``, its
    peak ``peak``) is more than ``ratio`` times as bright as its own
    unclipped line around it (the running median of ``peak`` over the rows
    ``half`` either side with a column and not SATURATED): a highlight or
    glint merged with the line (``ProfileParams.repair_bright_ratio``).
    A clipped row's peak says nothing of the light under it (the plateau
    is its own judge: SATURATED), nor a row with no such line around.
    A hump's flanks, where it is fainter, are its light as well
    (``BRIGHT_FLANK``): its pull falls with its share of the light, not to
    nothing at the threshold. It is read only where the camera's ray may
    be taken (a column, no good stereo point): with no such row, nothing is
    computed."""
    n = u.shape[0]
    out[:] = False
    any_ray = False
    for r in range(n):
        any_ray = any_ray or (np.isfinite(u[r]) and not good[r])
    if not any_ray:
        return
    lit = np.empty(n)
    for r in range(n):
        lit[r] = peak[r] if np.isfinite(u[r]) and (flags[r] & F.SATURATED) == 0 else np.nan
    med = np.empty(n)
    _running_nanmedian(lit, half, med)
    flank = 1.0 + (ratio - 1.0) * BRIGHT_FLANK
    for r in range(n):
        out[r] = np.isfinite(lit[r]) and np.isfinite(med[r]) and lit[r] > ratio * med[r]
    # The hump's flanks are the same highlight's light, less of it: grown
    # from the rows above ``ratio`` over the rows next to them above ``flank``.
    for direction in (1, -1):
        for i in range(1, n):
            r = i if direction == 1 else n - 1 - i
            q = r - direction
            if out[q] and not out[r] and np.isfinite(lit[r]) and np.isfinite(med[r]) \
                    and lit[r] > flank * med[r]:
                out[r] = True


@njit(cache=True, nogil=True, error_model="numpy")
def _blind(u, flags, u_other, run_rows, hole, out):
    """``out[r]``: whether a camera gives no ray on row r to judge the
    other's by: its line is covered (HELD) or clipped (SATURATED) there, or
    it has none while the other camera's line runs on for ``run_rows`` rows
    either side (too faint for this camera). Where neither camera's line
    runs on, the row is at a hole's edge: the cameras lose the line there a
    few rows apart, and a lone point is not trusted. Inside a hole as this
    camera sees it (``hole``, ``_hole_gap``) it is never blind: the other
    camera's light there is stray."""
    n = u.shape[0]
    lit = np.zeros(n + 1, np.int64)   # rows of the other camera with a line, cumulated
    for r in range(n):
        lit[r + 1] = lit[r] + (1 if np.isfinite(u_other[r]) else 0)
    for r in range(n):
        a = r - run_rows
        b = r + run_rows + 1
        runs = a >= 0 and b <= n and lit[b] - lit[a] == b - a
        out[r] = not hole[r] and ((flags[r] & _HELD_SAT) > 0 or (not np.isfinite(u[r]) and runs))


#: A blinded row continues the profile (``_blinded_chain``) from a point at
#: most this many rows before it (after it, going backwards); farther only
#: across rows where its camera has no line, and at that point's depth.
CHAIN_GAP_ROWS = 3
#: ... along the slope of the last two points kept, bending by at most
#: this much per row (px of its column), or with no slope (within the
#: tolerance): the line's column moves by itself across a slanted surface
#: (tenths of a px per row and more), and where the surface's slope changes
#: (a chamfer's edges) the line's blur spreads the change over a few rows;
#: a ray that continues it moves alike, while a ray that steps onto a
#: highlight jumps by about a line width or more at once.
CHAIN_BEND_PX = 0.5


@njit(cache=True, nogil=True, error_model="numpy")
def _continues(z, z_px, last_z, pred, tol_px, bend):
    """Whether a one-camera depth ``z`` continues the chain: within
    ``tol_px`` of the last point's depth, or within ``bend`` of the depth
    its slope predicts (``pred``), both in px of that camera's line (``z_px``:
    the depth one px along it gives)."""
    per_px = abs(z_px - z)
    return abs(z - last_z) <= tol_px * per_px or abs(z - pred) <= bend * per_px


@njit(cache=True, nogil=True, error_model="numpy")
def _blinded_chain(good, depth, left_ok, right_ok, keep_l, keep_r, blind_l, blind_r, from_left,
                   from_right, px_l, px_r, ul, ur, tol_px, gap_rows, bend_px, take_l, take_r):
    """Adds to ``take_l``/``take_r`` the rows where one camera is blinded
    (HELD, SATURATED) and the other's ray on the plane continues the
    profile from the last point kept (good, taken, or continued; at most
    ``gap_rows`` before it): within ``tol_px`` (px of its column) of that
    point's depth, or within ``bend_px`` per row of the depth the slope of
    the last two points kept predicts (where they are at most ``gap_rows``
    apart); grown downwards, then upwards, so that a ray that steps away
    from the surface (onto a highlight) is not followed. A row that
    continues the profile but not ``keep_l``/``keep_r`` is not taken; the
    chain goes on from it.

    Across a longer gap the chain goes on only where the camera whose ray
    continues it had no column (``ul``, ``ur``) on any row of the gap (its
    line covered or out of its view there, not seen and refused) and only
    at the last point's depth (within ``tol_px``): the surface beyond a
    stretch both cameras lost is where it was before it, unless it bends,
    and then nothing tells how (no slope is carried across)."""
    n = good.shape[0]
    for direction in (1, -1):
        last_r = -(10 ** 9)
        last_z = 0.0
        prev_r = -(10 ** 9)
        prev_z = 0.0
        seen_l = False   # a left (right) column on a row since the last point kept
        seen_r = False
        for i in range(n):
            r = i if direction == 1 else n - 1 - i
            z = np.nan
            if good[r]:
                z = depth[r]
            elif take_l[r]:
                z = from_left[r, 2]
            elif take_r[r]:
                z = from_right[r, 2]
            elif last_r > -(10 ** 9):
                near = abs(r - last_r) <= gap_rows
                slope = 0.0
                if near and abs(last_r - prev_r) <= gap_rows:
                    slope = (last_z - prev_z) / (last_r - prev_r)
                pred = last_z + slope * (r - last_r)
                bend = bend_px * abs(r - last_r) if near else 0.0
                if left_ok[r] and not right_ok[r] and blind_r[r] and (near or not seen_l):
                    zr = from_left[r, 2]
                    if _continues(zr, px_l[r, 2], last_z, pred, tol_px, bend):
                        take_l[r] = keep_l[r]
                        z = zr
                elif right_ok[r] and not left_ok[r] and blind_l[r] and (near or not seen_r):
                    zr = from_right[r, 2]
                    if _continues(zr, px_r[r, 2], last_z, pred, tol_px, bend):
                        take_r[r] = keep_r[r]
                        z = zr
            if np.isfinite(z):
                prev_r, prev_z = last_r, last_z
                last_r, last_z = r, z
                seen_l = False
                seen_r = False
            else:
                seen_l = seen_l or np.isfinite(ul[r])
                seen_r = seen_r or np.isfinite(ur[r])


@njit(cache=True, nogil=True, error_model="numpy")
def _rectified_values(values, n_rows, idx, pos, out):
    """Per rectified row, the larger of ``values`` at the two stored rows
    around it (as ``_rectified_rows`` brackets them, from the same
    ``_rows_by_v``; 0 where fewer than two stored rows have a point)."""
    out[:] = 0.0
    m = idx.shape[0]
    if m < 2:
        return
    for t_i in range(n_rows):
        p = min(max(min(pos[t_i], m - 2), 0), m - 2)
        out[t_i] = max(values[idx[p]], values[idx[p + 1]])


@njit(cache=True, nogil=True, error_model="numpy")
def _slant_limit(pts, m, baseline, view_share):
    """The unit rays from both cameras (the rectified left frame's origin
    and ``baseline`` mm along x) to the median of the first ``m`` rows of
    ``pts``, and the least sine a plane's normal must make with each for
    both cameras to see the plane at a slant (``view_share`` of the angle
    between the rays): ``(r0, r1, s_min)``."""
    med = np.empty(3)
    for c in range(3):
        med[c] = np.median(pts[:m, c])
    r0 = med.copy()
    r1 = med.copy()
    r1[0] -= baseline
    r0 /= np.sqrt(r0 @ r0)
    r1 /= np.sqrt(r1 @ r1)
    angle = np.arccos(min(max(r0 @ r1, -1.0), 1.0))
    return r0, r1, np.sin(view_share * angle)


@njit(cache=True, nogil=True, error_model="numpy")
def _consensus_keep(pts, m, baseline, view_share, keep):
    """``laserplane._consensus`` of the first ``m`` rows of ``pts`` (cameras
    at the rectified left frame's origin and ``baseline`` mm along x): marks
    in ``keep`` the points of the best-supported plane both cameras see at a
    slant; returns False where no such plane is spanned."""
    na = min(CONSENSUS_ANCHORS, m)
    idx = np.empty(na, np.int64)
    for a in range(na):
        idx[a] = int(np.round(a * (m - 1) / max(na - 1, 1)))
    r0, r1, s_min = _slant_limit(pts, m, baseline, view_share)
    # The points as three contiguous columns: the support count over them
    # is one vectorised pass per plane. The triples' vectors are scalars
    # (no small arrays made per triple).
    xs = pts[:m, 0].copy()
    ys = pts[:m, 1].copy()
    zs = pts[:m, 2].copy()
    best, b0, b1, b2, bd = -1, 0.0, 0.0, 0.0, 0.0
    for i in range(na):
        for j in range(i + 1, na):
            for k in range(j + 1, na):
                if idx[i] == idx[j] or idx[j] == idx[k]:
                    continue
                p, q, w = idx[i], idx[j], idx[k]
                u0, u1, u2 = xs[q] - xs[p], ys[q] - ys[p], zs[q] - zs[p]
                v0, v1, v2 = xs[w] - xs[p], ys[w] - ys[p], zs[w] - zs[p]
                n0 = u1 * v2 - u2 * v1
                n1 = u2 * v0 - u0 * v2
                n2 = u0 * v1 - u1 * v0
                norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                span = max(np.sqrt(u0 * u0 + u1 * u1 + u2 * u2),
                           np.sqrt(v0 * v0 + v1 * v1 + v2 * v2))
                if not norm > 1e-3 * span * span:
                    continue
                n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
                if (abs(r0[0] * n0 + r0[1] * n1 + r0[2] * n2) < s_min
                        or abs(r1[0] * n0 + r1[1] * n1 + r1[2] * n2) < s_min):
                    continue
                d = n0 * xs[p] + n1 * ys[p] + n2 * zs[p]
                support = 0
                for t in range(m):
                    support += abs(xs[t] * n0 + ys[t] * n1 + zs[t] * n2 - d) \
                        <= CONSENSUS_TOLERANCE_MM
                if support > best:
                    best, b0, b1, b2, bd = support, n0, n1, n2, d
    if best < 0:
        return False
    for t in range(m):
        keep[t] = abs(xs[t] * b0 + ys[t] * b1 + zs[t] * b2 - bd) <= CONSENSUS_TOLERANCE_MM
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _plane_normal(pts, m, keep, c0, c1, c2):
    """``laserplane.plane_normal`` of the kept rows of ``pts[:m]`` about
    their centroid (c0, c1, c2): the scatter matrix summed in place (no
    copy of the points, no SVD of a (k, 3) matrix)."""
    sxx = sxy = sxz = syy = syz = szz = 0.0
    for i in range(m):
        if keep[i]:
            dx = pts[i, 0] - c0
            dy = pts[i, 1] - c1
            dz = pts[i, 2] - c2
            sxx += dx * dx
            sxy += dx * dy
            sxz += dx * dz
            syy += dy * dy
            syz += dy * dz
            szz += dz * dz
    s = np.empty((3, 3))
    s[0, 0], s[0, 1], s[0, 2] = sxx, sxy, sxz
    s[1, 0], s[1, 1], s[1, 2] = sxy, syy, syz
    s[2, 0], s[2, 1], s[2, 2] = sxz, syz, szz
    _, vec = np.linalg.eigh(s)
    nx, ny, nz = vec[0, 0], vec[1, 0], vec[2, 0]
    big = nx
    if abs(ny) > abs(big):
        big = ny
    if abs(nz) > abs(big):
        big = nz
    if big < 0:
        nx, ny, nz = -nx, -ny, -nz
    return nx, ny, nz


@njit(cache=True, nogil=True, error_model="numpy")
def _own_plane(pts, m, iterations, clip_sigma, min_points, plane, baseline, view_share):
    """``laserplane._own_plane`` (``fit_plane`` without a prior) of the
    first ``m`` rows of ``pts``, started from the consensus plane
    (``_consensus_keep``); the plane into ``plane`` (nx, ny, nz, d);
    returns False where there is none."""
    if m < min_points:
        return False
    keep = np.ones(m, np.bool_)
    if _consensus_keep(pts, m, baseline, view_share, keep):
        if keep.sum() < min_points:
            keep[:] = True
    else:
        keep[:] = True
    resid = np.empty(m)
    buf = np.empty(m)
    nx, ny, nz, dist = 1.0, 0.0, 0.0, 0.0
    for _ in range(iterations + 1):
        k = 0
        c0 = c1 = c2 = 0.0
        for i in range(m):
            if keep[i]:
                c0 += pts[i, 0]
                c1 += pts[i, 1]
                c2 += pts[i, 2]
                k += 1
        if k < min_points:
            return False
        c0, c1, c2 = c0 / k, c1 / k, c2 / k
        nx, ny, nz = _plane_normal(pts, m, keep, c0, c1, c2)
        dist = nx * c0 + ny * c1 + nz * c2
        k = 0
        for i in range(m):
            resid[i] = abs(pts[i, 0] * nx + pts[i, 1] * ny + pts[i, 2] * nz - dist)
            if keep[i]:
                buf[k] = resid[i]
                k += 1
        mad = np.median(buf[:k]) * 1.4826 + 1e-6
        for i in range(m):
            keep[i] = resid[i] <= clip_sigma * mad
    plane[0], plane[1], plane[2], plane[3] = nx, ny, nz, dist
    # laserplane._own_plane: a plane one camera sees edge-on is none
    return _seen_at_slant(pts, m, plane, baseline, view_share)


@njit(cache=True, nogil=True, error_model="numpy")
def _held(pts, m, nx, ny, nz, dist, tol):
    """How many of the first ``m`` points lie within ``tol`` of the plane."""
    k = 0
    for i in range(m):
        k += abs(pts[i, 0] * nx + pts[i, 1] * ny + pts[i, 2] * nz - dist) <= tol
    return k


@njit(cache=True, nogil=True, error_model="numpy")
def _seen_at_slant(pts, m, plane, baseline, view_share):
    """``laserplane.seen_at_slant`` of ``plane`` at the first ``m`` rows of
    ``pts`` (cameras at the rectified left frame's origin and ``baseline``
    mm along x, as ``_consensus_keep``'s)."""
    if m < 1:
        return True
    r0, r1, s_min = _slant_limit(pts, m, baseline, view_share)
    norm = np.sqrt(plane[0] * plane[0] + plane[1] * plane[1] + plane[2] * plane[2])
    n0, n1, n2 = plane[0] / norm, plane[1] / norm, plane[2] / norm
    return (abs(r0[0] * n0 + r0[1] * n1 + r0[2] * n2) >= s_min
            and abs(r1[0] * n0 + r1[1] * n1 + r1[2] * n2) >= s_min)


@njit(cache=True, nogil=True, error_model="numpy")
def _fit_plane(pts, m, iterations, clip_sigma, min_points, plane, baseline, view_share,
               prior, prior_tol, prior_margin, prior_deg):
    """``fit_plane`` of the first ``m`` rows of ``pts``: the frame's own
    plane (``_own_plane``), or with a finite ``prior`` (nx, ny, nz, d) more
    than ``prior_deg`` from it the prior's normal with its offset refitted
    (``laserplane.prior_offset``) unless the own plane holds
    ``prior_margin`` of the points more within ``prior_tol``, or where the
    own plane is not seen at a slant by both cameras (``_seen_at_slant``);
    the plane into ``plane``; False where there is none."""
    ok = _own_plane(pts, m, iterations, clip_sigma, min_points, plane, baseline, view_share)
    if not (np.isfinite(prior[0]) and np.isfinite(prior[1]) and np.isfinite(prior[2])
            and np.isfinite(prior[3])):
        return ok
    px, py, pz, pd = prior[0], prior[1], prior[2], prior[3]
    held = _held(pts, m, px, py, pz, pd, prior_tol)
    if held < min_points:
        return ok
    if ok and _seen_at_slant(pts, m, plane, baseline, view_share):
        norm = np.sqrt((px * px + py * py + pz * pz)
                       * (plane[0] * plane[0] + plane[1] * plane[1] + plane[2] * plane[2]))
        cos = abs(px * plane[0] + py * plane[1] + pz * plane[2]) / norm
        if np.degrees(np.arccos(min(cos, 1.0))) <= prior_deg:
            return ok
        if _held(pts, m, plane[0], plane[1], plane[2], plane[3], prior_tol) - held \
                > prior_margin * m:
            return ok
    plane[0], plane[1], plane[2], plane[3] = px, py, pz, _prior_offset(
        pts, m, px, py, pz, pd, prior_tol, iterations, clip_sigma)
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _prior_offset(pts, m, px, py, pz, pd, tol, iterations, clip_sigma):
    """``laserplane.prior_offset`` of the first ``m`` points."""
    off = np.empty(m)
    for i in range(m):
        off[i] = pts[i, 0] * px + pts[i, 1] * py + pts[i, 2] * pz
    s = np.sort(off)
    best, centre = -1, pd
    for i in range(m):
        if not abs(s[i] - pd) <= tol:
            continue
        c = (np.searchsorted(s, s[i] + CONSENSUS_TOLERANCE_MM, "right")
             - np.searchsorted(s, s[i] - CONSENSUS_TOLERANCE_MM, "left"))
        if c > best:
            best, centre = c, s[i]
    if best < 0:
        return pd
    keep = np.empty(m, np.bool_)
    buf = np.empty(m)
    for i in range(m):
        keep[i] = abs(off[i] - centre) <= CONSENSUS_TOLERANCE_MM
    d = pd
    for _ in range(iterations + 1):
        k = 0
        total = 0.0
        for i in range(m):
            if keep[i]:
                total += off[i]
                k += 1
        d = total / k
        k = 0
        for i in range(m):
            if keep[i]:
                buf[k] = abs(off[i] - d)
                k += 1
        mad = np.median(buf[:k]) * 1.4826 + 1e-6
        k = 0
        for i in range(m):
            keep[i] = abs(off[i] - d) <= clip_sigma * mad
            k += keep[i]
        if k == 0:
            break
    return d


@njit(cache=True, nogil=True, error_model="numpy")
def _running_median_of(values, good, half):
    masked = np.empty(values.shape[0])
    for i in range(values.shape[0]):
        masked[i] = values[i] if good[i] else np.nan
    out = np.empty(values.shape[0])
    _running_nanmedian(masked, half, out)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _ray_plane(u, cam, f, cx, cy, cx_right, baseline, plane, out):
    """``ray_plane_points`` of one camera into ``out`` (rows, 3)."""
    nx, ny, nz, dist = plane[0], plane[1], plane[2], plane[3]
    ox = 0.0 if cam == 0 else baseline
    num = dist - (nx * ox)
    for r in range(u.shape[0]):
        rx = (u[r] - (cx if cam == 0 else cx_right)) / f
        ry = (r - cy) / f
        den = rx * nx + ry * ny + nz
        t = num / den
        out[r, 0] = ox + rx * t
        out[r, 1] = ry * t
        out[r, 2] = t


@njit(cache=True, nogil=True, error_model="numpy")
def _gap_edges(valid, n_cams, e_rb, e_dir, e_edge, e_count, centres, step, K, dist, rot,
               proj, window, grid, max_rows, out):
    """``gap_edges`` into ``out`` (rows,) float32."""
    n = valid.shape[0]
    out[:] = np.nan
    m = 0
    for r in range(n):
        if valid[r]:
            m += 1
    if m < 2:
        return
    idx = np.empty(m, np.int64)
    m = 0
    for r in range(n):
        if valid[r]:
            idx[m] = r
            m += 1
    # last point before a gap / first after; a lone point between two gaps ends neither
    is_before = np.zeros(n, np.bool_)
    is_after = np.zeros(n, np.bool_)
    for i in range(m - 1):
        if idx[i + 1] - idx[i] > 1:
            is_before[idx[i]] = True
            is_after[idx[i + 1]] = True
    n_down = n_up = 0
    for r in range(n):
        if is_before[r] and not is_after[r]:
            n_down += 1
        if is_after[r] and not is_before[r]:
            n_up += 1
    ends_down = np.empty(n_down, np.int64)   # direction +1
    ends_up = np.empty(n_up, np.int64)       # direction -1
    a = b = 0
    for r in range(n):
        if is_before[r] and not is_after[r]:
            ends_down[a] = r
            a += 1
        if is_after[r] and not is_before[r]:
            ends_up[b] = r
            b += 1
    total = np.zeros(n)
    count = np.zeros(n, np.int64)
    for cam in range(n_cams):
        for e in range(e_count[cam]):
            r_b, direction = e_rb[cam, e], e_dir[cam, e]
            col = centres[cam, r_b]
            _, vb = rectify_mapped(cam, col, float(r_b), step, K, dist, rot, proj, window, grid)
            _, ve = rectify_mapped(cam, col, e_edge[cam, e], step, K, dist, rot, proj, window,
                                   grid)
            if not (np.isfinite(vb) and np.isfinite(ve)):
                continue
            cand = ends_down if direction == 1 else ends_up
            j = np.searchsorted(cand, vb)
            best = -1
            for q_i in range(max(j - 1, 0), min(j + 1, cand.shape[0])):
                q = cand[q_i]
                if abs(q - vb) <= max_rows and (best < 0 or abs(q - vb) < abs(best - vb)):
                    best = q
            if best < 0:
                continue
            ext = direction * (ve - best)
            if 0.0 <= ext <= max_rows:
                total[best] += ext
                count[best] += 1
    for r in range(n):
        if count[r] > 0:
            out[r] = np.float32(total[r] / count[r])


@njit(cache=True, nogil=True, error_model="numpy")
def _frame_kernel(centres, uv, peaks, det_flags, det_doubt, sizes, n, step, K, dist, rot, proj,
                  window, grid, Q, pp, R1, R_cw, t_cw, edge, plane_tol, min_plane_points,
                  spike_half, spike_tol, repair_half, repair_tol, band_mm, edge_floor, view_share,
                  max_step_px, plane_tol_px, repair_tol_px, doubt_margin, judge_reach, judge_ratio,
                  plane_err_px, run_rows, noise_px, bright_ratio, bright_half, prior, prior_tol,
                  prior_margin, prior_deg, pts, out_flags, u_rect, plane, ref, edges):
    size = centres.shape[1]   # the longer camera's stored rows (the other NaN-padded)
    # -- each camera's gap edges, rectified points, resampled rows
    e_rb = np.zeros((2, size), np.int64)
    e_dir = np.zeros((2, size), np.int64)
    e_edge = np.zeros((2, size))
    e_count = np.zeros(2, np.int64)
    cols = np.empty((2, n))
    fl2 = np.empty((2, n), np.uint16)
    doubt2 = np.empty((2, n))
    peak2 = np.empty((2, n))
    u = np.empty(size)
    v = np.empty(size)
    for cam in range(2):
        rows = sizes[cam]
        e_count[cam] = _camera_gap_edges(centres[cam, :rows], peaks[cam, :rows], edge_floor,
                                         0.9, 3, 3, 12, e_rb[cam], e_dir[cam], e_edge[cam])
        for r in range(rows):
            # ``rectify_mapped`` of (centres[cam, r], r), made by ``_rectified``.
            u[r], v[r] = uv[cam, 0, r], uv[cam, 1, r]
        idx, vv, pos = _rows_by_v(u[:rows], v[:rows], n)
        _rectified_rows(u[:rows], det_flags[cam, :rows], n, max_step_px, idx, vv, pos,
                        cols[cam], fl2[cam])
        _rectified_values(det_doubt[cam, :rows], n, idx, pos, doubt2[cam])
        _rectified_values(peaks[cam, :rows], n, idx, pos, peak2[cam])
    ul, ur = cols[0], cols[1]
    fl, fr = fl2[0], fl2[1]
    # -- stereo (stereo_points), trusted pairs
    stereo = np.empty((n, 3))
    both = np.empty(n, np.bool_)
    good_pts = np.empty((n, 3))
    m = 0
    for r in range(n):
        d = ul[r] - ur[r]
        h0 = Q[0, 0] * ul[r] + Q[0, 1] * r + Q[0, 2] * d + Q[0, 3]
        h1 = Q[1, 0] * ul[r] + Q[1, 1] * r + Q[1, 2] * d + Q[1, 3]
        h2 = Q[2, 0] * ul[r] + Q[2, 1] * r + Q[2, 2] * d + Q[2, 3]
        h3 = Q[3, 0] * ul[r] + Q[3, 1] * r + Q[3, 2] * d + Q[3, 3]
        if d > 0:
            stereo[r, 0], stereo[r, 1], stereo[r, 2] = h0 / h3, h1 / h3, h2 / h3
        else:
            stereo[r, 0] = stereo[r, 1] = stereo[r, 2] = np.nan
        both[r] = np.isfinite(stereo[r, 0]) and ((fl[r] | fr[r]) & _HELD_SAT) == 0
        if (both[r] and np.isfinite(stereo[r, 1]) and np.isfinite(stereo[r, 2])):
            good_pts[m] = stereo[r]
            m += 1
    has_plane = _fit_plane(good_pts, m, 3, 3.0, min_plane_points, plane, pp[4], view_share,
                           prior, prior_tol, prior_margin, prior_deg)
    xyz = np.empty((n, 3))
    for r in range(n):
        out_flags[r] = (fl[r] | fr[r]) & ~np.uint16(_HELD_SAT)
        for c in range(3):
            xyz[r, c] = stereo[r, c] if both[r] else np.nan
    if has_plane:
        nx, ny, nz, pd = plane[0], plane[1], plane[2], plane[3]
        off = np.empty(n, np.bool_)
        left_ok = np.empty(n, np.bool_)
        right_ok = np.empty(n, np.bool_)
        good = np.empty(n, np.bool_)
        depth = stereo[:, 2].copy()
        from_left = np.empty((n, 3))
        from_right = np.empty((n, 3))
        _ray_plane(ul, 0, pp[0], pp[1], pp[2], pp[3], pp[4], plane, from_left)
        _ray_plane(ur, 1, pp[0], pp[1], pp[2], pp[3], pp[4], plane, from_right)
        # The depth one px of each camera's column makes on the plane.
        px_l = np.empty((n, 3))
        px_r = np.empty((n, 3))
        _ray_plane(ul + 1.0, 0, pp[0], pp[1], pp[2], pp[3], pp[4], plane, px_l)
        _ray_plane(ur + 1.0, 1, pp[0], pp[1], pp[2], pp[3], pp[4], plane, px_r)
        for r in range(n):
            resid = abs(stereo[r, 0] * nx + stereo[r, 1] * ny + stereo[r, 2] * nz - pd)
            # The right column the plane predicts from the left one.
            pred = pp[0] * (from_left[r, 0] - pp[4]) / from_left[r, 2] + pp[3]
            off[r] = both[r] and (resid > plane_tol or not abs(ur[r] - pred) <= plane_tol_px)
            left_ok[r] = np.isfinite(ul[r]) and (fl[r] & _HELD_SAT) == 0 and not off[r]
            right_ok[r] = np.isfinite(ur[r]) and (fr[r] & _HELD_SAT) == 0 and not off[r]
            good[r] = left_ok[r] and right_ok[r] and both[r]
        # an isolated stereo point far from its neighbours' depth is a mismatch
        med = _running_median_of(depth, good, spike_half)
        for r in range(n):
            if good[r] and abs(depth[r] - med[r]) > spike_tol:
                good[r] = False
                off[r] = True
        for r in range(n):
            for c in range(3):
                xyz[r, c] = stereo[r, c] if good[r] else np.nan
        # the depth the good points around each row suggest (_depth_near)
        med = _running_median_of(depth, good, repair_half)
        k = 0
        for r in range(n):
            if np.isfinite(med[r]) and good[r]:
                k += 1
        near = np.full(n, np.nan)
        if k >= 2:
            ok_r = np.empty(k)
            ok_v = np.empty(k)
            k = 0
            for r in range(n):
                if np.isfinite(med[r]) and good[r]:
                    ok_r[k], ok_v[k] = r, med[r]
                    k += 1
            near = np.interp(np.arange(n).astype(np.float64), ok_r, ok_v)
        # Where the plane is known well enough to repair from each camera.
        sure_l = np.empty(n, np.bool_)
        sure_r = np.empty(n, np.bool_)
        cand = np.empty(n, np.bool_)
        any_cand = False
        for r in range(n):
            cand[r] = (np.isfinite(ul[r]) or np.isfinite(ur[r])) and not good[r]
            any_cand = any_cand or cand[r]
        normals = np.empty((PLANE_BLOCKS, 3))
        offsets = np.empty(PLANE_BLOCKS)
        known = any_cand and _jackknife_planes(stereo, good, plane, normals, offsets)
        for r in range(n):
            cand[r] = np.isfinite(ul[r]) and not good[r]
        _plane_sure(normals, offsets, known, cand, plane, from_left, px_l, 0.0, plane_err_px,
                    sure_l)
        for r in range(n):
            cand[r] = np.isfinite(ur[r]) and not good[r]
        _plane_sure(normals, offsets, known, cand, plane, from_right, px_r, pp[4], plane_err_px,
                    sure_r)
        _steady(ul, 2 * repair_half, noise_px, good, sure_l)
        _steady(ur, 2 * repair_half, noise_px, good, sure_r)
        bright_l = np.empty(n, np.bool_)
        bright_r = np.empty(n, np.bool_)
        _brightened(ul, fl, peak2[0], good, bright_half, bright_ratio, bright_l)
        _brightened(ur, fr, peak2[1], good, bright_half, bright_ratio, bright_r)
        blind_l = np.empty(n, np.bool_)
        blind_r = np.empty(n, np.bool_)
        hole_l = np.empty(n, np.bool_)
        hole_r = np.empty(n, np.bool_)
        _hole_gap(0, centres[0, :sizes[0]], peaks[0, :sizes[0]], det_flags[0, :sizes[0]], ul,
                  e_rb[0], e_dir[0], e_count[0], edge_floor, step, K, dist, rot, proj, window,
                  grid, hole_l)
        _hole_gap(1, centres[1, :sizes[1]], peaks[1, :sizes[1]], det_flags[1, :sizes[1]], ur,
                  e_rb[1], e_dir[1], e_count[1], edge_floor, step, K, dist, rot, proj, window,
                  grid, hole_r)
        _blind(ul, fl, ur, run_rows, hole_l, blind_l)
        _blind(ur, fr, ul, run_rows, hole_r, blind_r)
        take_l = np.zeros(n, np.bool_)
        take_r = np.zeros(n, np.bool_)
        for r in range(n):
            # How far each camera's ray on the plane lies from the surface
            # around (px of its column; NaN where either is unknown).
            dev_l = abs(from_left[r, 2] - near[r]) / abs(px_l[r, 2] - from_left[r, 2])
            dev_r = abs(from_right[r, 2] - near[r]) / abs(px_r[r, 2] - from_right[r, 2])
            near_l = (abs(from_left[r, 2] - near[r]) <= repair_tol and dev_l <= repair_tol_px)
            near_r = (abs(from_right[r, 2] - near[r]) <= repair_tol and dev_r <= repair_tol_px)
            # Where the other camera is blinded, no ray competes: within
            # reach of the surface around (which a long blinded stretch
            # leaves to interpolation) is all the evidence there is.
            only_l = (left_ok[r] and not good[r] and not right_ok[r]
                      and blind_r[r]
                      and abs(from_left[r, 2] - near[r]) <= repair_tol and dev_l <= judge_reach)
            only_r = (right_ok[r] and not good[r] and not left_ok[r]
                      and blind_l[r]
                      and abs(from_right[r, 2] - near[r]) <= repair_tol and dev_r <= judge_reach)
            if off[r] and ((fl[r] | fr[r]) & _HELD_SAT) == 0:
                # The cameras disagree on the plane: one of them is off the
                # line. The one whose ray meets the surface around is
                # right; where both do, the one less pulled by stray light.
                if bright_l[r] != bright_r[r]:
                    # ... a line brightened by a merged highlight is the
                    # one pulled off it.
                    if bright_r[r] and dev_l <= judge_reach:
                        only_l = True
                    elif bright_l[r] and dev_r <= judge_reach:
                        only_r = True
                elif near_l and near_r:
                    if doubt2[1, r] - doubt2[0, r] >= doubt_margin:
                        only_l = True
                    elif doubt2[0, r] - doubt2[1, r] >= doubt_margin:
                        only_r = True
                elif near_l or (dev_l <= judge_reach and dev_r >= judge_ratio * dev_l):
                    only_l = True
                elif near_r or (dev_r <= judge_reach and dev_l >= judge_ratio * dev_r):
                    only_r = True
                # ... and where the surface around cannot tell (a long
                # stretch), the one less pulled by stray light.
                elif dev_l <= judge_reach and doubt2[1, r] - doubt2[0, r] >= doubt_margin:
                    only_l = True
                elif dev_r <= judge_reach and doubt2[0, r] - doubt2[1, r] >= doubt_margin:
                    only_r = True
            # A DOUBLE ray (a diffused line's average, or the line and a
            # narrow highlight beside it averaged) is not taken where the
            # other camera found a line but HELD it (a shoulder on a
            # highlight's flank, a line with a highlight beside it): stray
            # light is about the line there, and nothing tells which DOUBLE
            # reading is the line (``choose_tracks``' split needs the other
            # camera's line trusted). Where the other's line is covered
            # (HELD without a centre), the DOUBLE ray is all there is.
            take_l[r] = (only_l and sure_l[r] and not bright_l[r]
                         and not ((fl[r] & F.DOUBLE) > 0 and (fr[r] & F.HELD) > 0
                                  and np.isfinite(ur[r])))
            take_r[r] = (only_r and sure_r[r] and not bright_r[r]
                         and not ((fr[r] & F.DOUBLE) > 0 and (fl[r] & F.HELD) > 0
                                  and np.isfinite(ul[r])))
        # Deep in a long blinded stretch the surface around is far and its
        # interpolation says little: there a ray that continues the profile
        # row by row from the points kept so far is taken.
        # A centre fitted over two peaks as one (DOUBLE: a diffused line,
        # or the line on a highlight's hump) is off by tenths of a px as its
        # halves or the hump change from row to row, smoothly: continuity
        # cannot tell. The chain goes on through it but does not take it;
        # nor a line brightened by a highlight merged with it (``_brightened``).
        single_l = np.empty(n, np.bool_)
        single_r = np.empty(n, np.bool_)
        for r in range(n):
            single_l[r] = (fl[r] & F.DOUBLE) == 0 and not bright_l[r]
            single_r[r] = (fr[r] & F.DOUBLE) == 0 and not bright_r[r]
        _blinded_chain(good, depth, left_ok & sure_l, right_ok & sure_r, single_l, single_r,
                       blind_l, blind_r, from_left, from_right, px_l, px_r, ul, ur, repair_tol_px,
                       CHAIN_GAP_ROWS, CHAIN_BEND_PX, take_l, take_r)
        for r in range(n):
            only_l = take_l[r]
            only_r = take_r[r]
            if only_l:
                xyz[r, 0], xyz[r, 1], xyz[r, 2] = from_left[r, 0], from_left[r, 1], from_left[r, 2]
            if only_r:
                xyz[r, 0], xyz[r, 1], xyz[r, 2] = (from_right[r, 0], from_right[r, 1],
                                                   from_right[r, 2])
            if only_l or only_r:
                out_flags[r] |= F.REPAIRED
            if off[r]:
                out_flags[r] |= F.OUTLIER
            lit = np.isfinite(ul[r]) or np.isfinite(ur[r]) or ((fl[r] | fr[r]) & _HELD_SAT) > 0
            if lit and not (good[r] or only_l or only_r):
                out_flags[r] |= F.BLINDED
    else:
        plane[:] = np.nan
    # -- turntable frame (to_world), float32
    valid = np.empty(n, np.bool_)
    cam_pt = np.empty(3)
    for r in range(n):
        for i in range(3):
            cam_pt[i] = (xyz[r, 0] * R1[0, i] + xyz[r, 1] * R1[1, i] + xyz[r, 2] * R1[2, i]
                         - t_cw[i])
        for c in range(3):
            pts[r, c] = np.float32(cam_pt[0] * R_cw[0, c] + cam_pt[1] * R_cw[1, c]
                                   + cam_pt[2] * R_cw[2, c])
        valid[r] = np.isfinite(pts[r, 0])
        u_rect[r, 0] = np.float32(ul[r])
        u_rect[r, 1] = np.float32(ur[r])
    # -- the top outer edge reference (_reference)
    ref[1] = edge
    zmax = -np.inf
    anyz = False
    for r in range(n):
        if np.isfinite(pts[r, 2]):
            anyz = True
            zmax = max(zmax, pts[r, 2])
    if not anyz:
        ref[0] = ref[2] = np.nan
    else:
        thr = np.float32(np.float64(zmax) - band_mm)
        bx = np.empty(n, np.float32)
        bd = np.empty(n)
        k = 0
        for r in range(n):
            if np.isfinite(pts[r, 2]) and pts[r, 2] > thr:
                bx[k] = pts[r, 0]
                bd[k] = xyz[r, 2]
                k += 1
        sx = np.sort(bx[:k])
        if k % 2 == 1:
            ref[0] = sx[k // 2]
        else:
            ref[0] = np.float32((sx[k // 2 - 1] + sx[k // 2]) * np.float32(0.5))
        ref[2] = np.median(bd[:k])
    _gap_edges(valid, 2, e_rb, e_dir, e_edge, e_count, centres, step, K, dist, rot, proj,
               window, grid, 3.0, edges)
