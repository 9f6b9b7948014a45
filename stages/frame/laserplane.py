"""The laser sheet as a plane, fitted from a frame's own stereo points,
and the one plane a whole scan shares (``scan_plane``): the sheet is fixed
to the rig, so a frame whose own plane turns by degrees about its nearly
straight profile takes the scan's instead, unless its own points clearly
say otherwise (``fit_plane``'s ``prior``)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


#: Points per consensus anchor set: planes through every triple of this many
#: points spread over the line are scored (dimensionless).
CONSENSUS_ANCHORS = 18
#: A point within this distance of a candidate plane supports it (mm). A
#: camera's column a px off moves a stereo point only about 0.05 mm off the
#: sheet on the thesis rig: a looser tolerance lets a camera that follows a
#: highlight over a long stretch support (and tilt) the plane.
CONSENSUS_TOLERANCE_MM = 0.02
#: A point within this distance of the scan's plane (the prior) or of a
#: frame's own plane holds it, when the two are weighed (mm). Loose on
#: purpose: disparity noise moves stereo points along the left camera's
#: ray, so within ``CONSENSUS_TOLERANCE_MM`` a plane turned about a drum's
#: nearly straight profile (towards that ray) can hold more of the noisy
#: line than the sheet does; within this the sheet holds the whole line
#: and the flange's step, the turned plane loses the flange.
PRIOR_TOLERANCE_MM = 0.1
#: A frame's own plane far from the prior is kept only where it holds this
#: share of the frame's points more than the prior does (dimensionless):
#: the sheet is fixed to the rig, so the prior is wrong only where the rig
#: moved (or the scan's frames mostly turned alike).
PRIOR_MARGIN = 0.05
#: A frame's own plane within this angle of the prior is kept as it is
#: (deg): a turn this small moves a point 8 mm off the line (the flange's
#: step) by less than ``PRIOR_TOLERANCE_MM``, so the weighing of the two
#: planes cannot tell them apart, and each frame's fit follows its own
#: points more closely than one chosen from other frames.
PRIOR_ANGLE_DEG = 0.75
#: ``scan_plane`` takes the frames' plane with the most others within this
#: angle (deg) of it.
SCAN_CLUSTER_DEG = 0.25


def _triples(m: int) -> np.ndarray:
    i, j, k = np.meshgrid(np.arange(m), np.arange(m), np.arange(m), indexing="ij")
    sel = (i < j) & (j < k)
    return np.stack([i[sel], j[sel], k[sel]])


def _consensus(pts: np.ndarray, anchors: int, tol: float, cameras: np.ndarray | None,
               view_share: float) -> np.ndarray | None:
    """Which points lie on the plane most of them agree on, among planes
    both cameras see at a slant; None if no such plane is spanned.

    Candidate planes go through every triple of ``anchors`` points spread
    evenly over the (row-ordered) points, deterministic; the one with the
    most points within ``tol`` wins. A plane is seen at a slant when the
    ray from each of ``cameras`` (m, 3) to the points' median meets it at
    least ``view_share`` of the angle the two rays make there (the
    triangulation angle; the laser sheet lies between the cameras). A
    straight track in one camera's image (a highlight stripe it follows, or
    the line on a straight stretch while the other camera is astray)
    back-projects to a plane through that camera's centre, so its stereo
    points are exactly planar and would otherwise pass as the sheet.
    """
    n = pts.shape[0]
    idx = np.unique(np.linspace(0, n - 1, min(anchors, n)).round().astype(int))
    i, j, k = _triples(idx.size)
    a, b, c = pts[idx[i]], pts[idx[j]], pts[idx[k]]
    normal = np.cross(b - a, c - a)
    norm = np.linalg.norm(normal, axis=1)
    span = np.maximum(np.linalg.norm(b - a, axis=1), np.linalg.norm(c - a, axis=1))
    # A triple nearly on one line leaves its plane's rotation about it free.
    ok = norm > 1e-3 * span ** 2
    normal = normal[ok] / norm[ok, None]
    dist = np.einsum("ij,ij->i", normal, a[ok])
    if cameras is not None and cameras.shape[0] >= 2 and normal.shape[0]:
        slant = _at_slant(normal, pts, cameras, view_share)
        normal, dist = normal[slant], dist[slant]
    if not normal.shape[0]:
        return None
    support = (np.abs(pts @ normal.T - dist) <= tol).sum(axis=0)
    best = int(np.argmax(support))
    return np.abs(pts @ normal[best] - dist[best]) <= tol


def _at_slant(normals: np.ndarray, pts: np.ndarray, cameras: np.ndarray,
              view_share: float) -> np.ndarray:
    """Which of the (k, 3) unit ``normals``' planes both ``cameras`` see at a
    slant (``_consensus``): the ray from each camera centre to the (n, 3)
    points' median meets the plane at least ``view_share`` of the angle the
    two rays make there."""
    rays = np.median(pts, axis=0) - cameras
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    angle = np.arccos(np.clip(rays[0] @ rays[1], -1.0, 1.0))
    return np.all(np.abs(rays @ normals.T) >= np.sin(view_share * angle), axis=0)


def seen_at_slant(normal: np.ndarray, pts: np.ndarray, cameras: np.ndarray | None,
                  view_share: float) -> bool:
    """Whether both ``cameras`` (their centres, (m, 3) mm; None: no test)
    see the plane of ``normal`` at a slant at the finite (n, 3) points
    (``_consensus``). A frame's own plane can fail it although its
    consensus start passed: the least-squares refit from that start takes
    in the points within a few robust sigmas, and where one camera follows
    a highlight merged with its line over hundreds of rows (its centre
    pulled by px, slowly along the line) while the other keeps the line,
    the stereo points of that stretch lie on the plane through the line
    and the other camera's centre (the points move along the other
    camera's rays), which holds both stretches and more of the line than
    the sheet does; the refit turns onto it (the triangulation's half
    angle, some 8 deg on the thesis rig, layout 1086 of the random
    layouts)."""
    if cameras is None or cameras.shape[0] < 2 or not pts.shape[0]:
        return True
    n = np.asarray(normal, np.float64)[:3]
    return bool(_at_slant((n / np.linalg.norm(n))[None], pts, cameras, view_share)[0])


def plane_normal(centred: np.ndarray) -> np.ndarray:
    """The unit normal of the least-squares plane through (k, 3) points
    about their centroid: the eigenvector of their scatter matrix with the
    smallest eigenvalue (the SVD's last right singular vector, from a 3x3
    problem). Its sign is fixed, its largest component positive: an SVD's
    sign is arbitrary, and a stored plane should not flip from frame to
    frame with it."""
    _, vec = np.linalg.eigh(centred.T @ centred)
    normal = vec[:, 0]
    return normal if normal[np.argmax(np.abs(normal))] >= 0 else -normal


def fit_plane(points: np.ndarray, iterations: int = 3, clip_sigma: float = 3.0,
              min_points: int = 50, cameras: np.ndarray | None = None,
              view_share: float = 0.25, anchors: int = CONSENSUS_ANCHORS,
              tolerance_mm: float = CONSENSUS_TOLERANCE_MM,
              prior: tuple[np.ndarray, float] | None = None,
              prior_tolerance_mm: float = PRIOR_TOLERANCE_MM,
              prior_margin: float = PRIOR_MARGIN,
              prior_angle_deg: float = PRIOR_ANGLE_DEG) -> tuple[np.ndarray, float] | None:
    """Robust least-squares plane ``n . X = d`` through (n, 3) points (mm).

    The start is the plane most points agree on within ``tolerance_mm``
    among those both ``cameras`` (their centres, (m, 3) mm; None: any plane)
    see at a slant of at least ``view_share`` of the triangulation angle
    (see ``_consensus``): a least-squares start from all points is pulled by
    a consistent wrong track. Each iteration then drops points farther than
    ``clip_sigma`` robust sigmas (from the median absolute deviation) and
    refits. Returns None when fewer than ``min_points`` finite points remain,
    or where the refit ends on a plane both ``cameras`` do not see at a
    slant (``seen_at_slant``: the plane through one camera's centre, which
    holds more of the frame's points than any plane they tell from it).

    With a ``prior`` (the scan's plane, ``scan_plane``; None or NaN: none)
    an own plane more than ``prior_angle_deg`` from it is replaced by the
    prior's normal with its offset refitted through the points within
    ``prior_tolerance_mm`` of it (``prior_offset``), unless the own plane
    holds ``prior_margin`` of the points more within that tolerance (or
    the prior holds fewer than ``min_points``): a drum's profile is nearly
    one straight line, and the frame's own fit is free to turn about it.
    Where the frame has no plane of its own, the prior is taken as well,
    and where its own plane is not seen at a slant by both ``cameras``
    (``seen_at_slant``: a plane through one camera's centre, which holds a
    stretch that camera's partner follows off the line, is not the sheet).
    """
    pts = points[np.all(np.isfinite(points), axis=1)]
    own = _own_plane(pts, iterations, clip_sigma, min_points, cameras, view_share, anchors,
                     tolerance_mm)
    if prior is None or not (np.all(np.isfinite(prior[0])) and np.isfinite(prior[1])):
        return own
    normal = np.asarray(prior[0], np.float64)
    held = np.abs(pts @ normal - prior[1]) <= prior_tolerance_mm
    if held.sum() < min_points:
        return own
    if own is not None and seen_at_slant(own[0], pts, cameras, view_share):
        if plane_angle_deg(own[0], normal) <= prior_angle_deg:
            return own
        held_own = int(np.sum(np.abs(pts @ own[0] - own[1]) <= prior_tolerance_mm))
        if held_own - int(held.sum()) > prior_margin * pts.shape[0]:
            return own
    return normal, prior_offset(pts, normal, float(prior[1]), prior_tolerance_mm,
                                iterations, clip_sigma)


def prior_offset(pts: np.ndarray, normal: np.ndarray, dist: float, tolerance_mm: float,
                 iterations: int = 3, clip_sigma: float = 3.0,
                 consensus_mm: float = CONSENSUS_TOLERANCE_MM) -> float:
    """The offset (mm) of the plane of ``normal`` through the finite (n, 3)
    points, near ``normal . X = dist``: as ``fit_plane``'s own plane, but
    in one dimension (the normal stays: it cannot turn). The start is the
    offset most points agree on within ``consensus_mm`` among the points'
    own offsets within ``tolerance_mm`` of ``dist`` (a stretch one camera
    follows off the line puts a second mode beside the line's); then
    ``iterations`` times the mean of the points within ``clip_sigma``
    robust sigmas. ``dist`` where no point is that near."""
    off = pts @ normal
    s = np.sort(off)
    count = (np.searchsorted(s, s + consensus_mm, "right")
             - np.searchsorted(s, s - consensus_mm, "left"))
    count[~(np.abs(s - dist) <= tolerance_mm)] = -1
    if not s.size or count.max() < 0:
        return dist
    keep = np.abs(off - s[int(np.argmax(count))]) <= consensus_mm
    d = dist
    for _ in range(iterations + 1):
        d = float(np.mean(off[keep]))
        resid = np.abs(off - d)
        mad = np.median(resid[keep]) * 1.4826 + 1e-6
        keep = resid <= clip_sigma * mad
        if not keep.any():
            break
    return d


def _own_plane(pts, iterations, clip_sigma, min_points, cameras, view_share, anchors,
               tolerance_mm) -> tuple[np.ndarray, float] | None:
    """``fit_plane`` without a prior, on finite points."""
    if pts.shape[0] < min_points:
        return None
    keep = _consensus(pts, anchors, tolerance_mm, cameras, view_share)
    if keep is None or keep.sum() < min_points:
        keep = np.ones(pts.shape[0], bool)
    normal, dist = np.array([1.0, 0.0, 0.0]), 0.0
    for _ in range(iterations + 1):
        sel = pts[keep]
        if sel.shape[0] < min_points:
            return None
        centre = sel.mean(axis=0)
        normal = plane_normal(sel - centre)
        dist = float(normal @ centre)
        resid = np.abs(pts @ normal - dist)
        mad = np.median(resid[keep]) * 1.4826 + 1e-6
        keep = resid <= clip_sigma * mad
    if not seen_at_slant(normal, pts, cameras, view_share):
        # The refit turned onto a plane one camera sees edge-on (``seen_at_slant``):
        # not the sheet, and the frame's points tell no other plane from it.
        return None
    return normal, dist


def plane_residual(points: np.ndarray, plane: tuple[np.ndarray, float]) -> np.ndarray:
    """Signed distance (mm) of each point from the plane."""
    normal, dist = plane
    return points @ normal - dist


#: Frames of a scan whose own planes the scan's plane is chosen among
#: (``scan_plane``; the flow samples them evenly over the scan).
SCAN_PLANE_FRAMES = 24
#: ... of which at least this many must have a plane (dimensionless).
SCAN_PLANE_MIN_FRAMES = 3
#: The scan's plane is the typical one among the frames' planes that score
#: within this share of the best (``scan_plane``; dimensionless): a plane
#: turned by degrees about the profile loses the flange's share of points
#: (about 5 % of the rows on a drum), one off by tenths of a degree none.
SCAN_PLANE_SLACK = 0.01
#: ... and of those, the ones within the same slack of the best score at
#: this share of the tolerance (dimensionless): a plane turned by tenths
#: of a degree about the profile moves the flange's step (8 mm off the
#: line) by less than the tolerance, but not by less than half of it,
#: while the sheet holds the whole line at both. When every frame sees
#: the same highlight merged with its line in one camera (a drum of
#: revolution before a fixed light), the frames that follow it turn
#: alike, so that their planes cluster as tightly as the sheet's.
SCAN_PLANE_FINE = 0.5
#: Points per sample frame ``scan_plane`` scores with (evenly spread).
SCAN_PLANE_POINTS = 1000
#: A frame's own plane agrees with the scan's within this angle (deg) and
#: offset (mm): reported, not used to choose.
SCAN_AGREE_DEG = 0.1
SCAN_AGREE_MM = 0.3


@dataclass(frozen=True)
class ScanPlane:
    """The laser sheet of one scan (rectified left camera frame)."""

    plane: np.ndarray    # (4,) n, d (mm)
    frames: int          # sample frames with a plane of their own
    agree: int           # ... whose own plane agrees with it (SCAN_AGREE_*)
    held: float          # median share of a sample frame's points within the tolerance

    def to_dict(self) -> dict:
        return {"plane": [float(v) for v in self.plane], "frames": int(self.frames),
                "agree": int(self.agree), "held": float(self.held)}


def sample_frames(total: int, count: int) -> list[int]:
    """``count`` positions spread evenly over ``total`` frames (all of a
    scan with no more), for ``scan_plane``."""
    if count <= 0 or total <= 0:
        return []
    return sorted({int(i) for i in np.linspace(0, total - 1, min(count, total)).round()})


def plane_angle_deg(p: np.ndarray, q: np.ndarray) -> float:
    """The angle (deg) between two planes' normals, either orientation."""
    cos = abs(float(np.dot(p[:3], q[:3]))) / (np.linalg.norm(p[:3]) * np.linalg.norm(q[:3]))
    return float(np.degrees(np.arccos(min(cos, 1.0))))


def scan_plane(planes: np.ndarray, points: list[np.ndarray],
               tolerance_mm: float = PRIOR_TOLERANCE_MM, slack: float = SCAN_PLANE_SLACK,
               min_frames: int = SCAN_PLANE_MIN_FRAMES, min_points: int = 50,
               max_points: int = SCAN_PLANE_POINTS, cluster_deg: float = SCAN_CLUSTER_DEG,
               fine: float = SCAN_PLANE_FINE, cameras: np.ndarray | None = None,
               view_share: float = 0.25) -> ScanPlane | None:
    """The plane every frame of a scan shares, from a sample of its frames:
    ``planes`` (k, 4) their own planes (n, d; NaN where none), ``points``
    their stereo points (rectified left frame, mm; any plane's, not only
    those on their own).

    The laser sheet is fixed to the rig, so one plane holds the line in
    every frame; a frame's own fit can turn about its nearly straight
    profile (``fit_plane``), each frame by its own amount. So each frame's
    own plane is scored by the mean over the frames of the share of each
    frame's points within ``tolerance_mm``: the sheet holds every frame's
    whole line, flange and dimples included; a plane turned by degrees
    loses them (where the flange is seen). Planes turned by tenths of a
    degree hold as much, so the scan's plane is, among those within
    ``slack`` of the best score and of those within ``slack`` of the best
    score at ``fine`` times the tolerance (where the flange's step tells a
    turn of tenths of a degree), the one with the most others within
    ``cluster_deg`` of it (frames turned each by its own amount spread out,
    the sheet's do not), of those the one whose angles to the others sum
    least: the frames' typical plane, not a refit (a least-squares refit
    through the pooled noisy points turns as a frame's does; distances at
    the points would not see a turn about the line they lie on). None
    where fewer than ``min_frames`` frames have a plane and ``min_points``
    finite points. ``max_points``: points per frame used (evenly spread).

    A frame's plane that ``cameras`` (their centres, (m, 3) mm, rectified
    left frame; None: no test) do not both see at a slant at its frame's
    points (``seen_at_slant``, ``view_share``) is scored but not chosen,
    unless no frame's is: where one camera follows a highlight merged with
    its line in every frame (a drum of revolution before a fixed light),
    the frames whose own fit turned onto the plane through the line and the
    other camera's centre hold more of every frame's points than the sheet,
    at any tolerance, and outnumber the frames that kept it.
    """
    pts = []
    for p in points:
        p = p[np.all(np.isfinite(p), axis=1)]
        pts.append(p[np.unique(np.linspace(0, p.shape[0] - 1, max_points).round().astype(int))]
                   if p.shape[0] > max_points else p)
    use = [i for i in range(len(pts)) if np.all(np.isfinite(planes[i]))
           and pts[i].shape[0] >= min_points]
    if len(use) < min_frames:
        return None
    pts = [pts[i] for i in use]
    cands = np.asarray(planes, np.float64)[use].copy()
    # One orientation for all: the first's.
    cands[cands[:, :3] @ cands[0, :3] < 0] *= -1
    held = np.array([[np.mean(np.abs(p @ c[:3] - c[3]) <= tolerance_mm) for p in pts]
                     for c in cands])                       # (candidates, frames)
    score = held.mean(axis=1)
    seen = np.array([seen_at_slant(c[:3], p, cameras, view_share) for c, p in zip(cands, pts)])
    if seen.any():
        score = np.where(seen, score, -np.inf)
    near = np.flatnonzero(score >= score.max() - slack)
    finer = np.array([np.mean([np.mean(np.abs(p @ c[:3] - c[3]) <= fine * tolerance_mm)
                               for p in pts]) for c in cands[near]])
    near = near[finer >= finer.max() - slack]
    unit = cands[near, :3] / np.linalg.norm(cands[near, :3], axis=1, keepdims=True)
    angle = np.arccos(np.clip(np.abs(unit @ unit.T), 0.0, 1.0))
    count = (np.degrees(angle) <= cluster_deg).sum(axis=1)
    total = np.where(count == count.max(), angle.sum(axis=1), np.inf)
    best = cands[near[int(np.argmin(total))]]
    if best[np.argmax(np.abs(best[:3]))] < 0:
        best = -best
    agree = sum(plane_angle_deg(c, best) <= SCAN_AGREE_DEG
                and abs(np.sign(c[:3] @ best[:3]) * c[3] - best[3]) <= SCAN_AGREE_MM
                for c in cands)
    b = int(np.flatnonzero(np.all(cands == best, axis=1) | np.all(cands == -best, axis=1))[0])
    return ScanPlane(best, len(use), int(agree), float(np.median(held[b])))
