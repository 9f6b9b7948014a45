"""The laser sheet as a plane, fitted from a frame's own stereo points."""
from __future__ import annotations

import numpy as np


#: Points per consensus anchor set: planes through every triple of this many
#: points spread over the line are scored (dimensionless).
CONSENSUS_ANCHORS = 18
#: A point within this distance of a candidate plane supports it (mm). A
#: camera's column a px off moves a stereo point only about 0.05 mm off the
#: sheet on the thesis rig: a looser tolerance lets a camera that follows a
#: highlight over a long stretch support (and tilt) the plane.
CONSENSUS_TOLERANCE_MM = 0.02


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
        rays = np.median(pts, axis=0) - cameras
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        angle = np.arccos(np.clip(rays[0] @ rays[1], -1.0, 1.0))
        slant = np.all(np.abs(rays @ normal.T) >= np.sin(view_share * angle), axis=0)
        normal, dist = normal[slant], dist[slant]
    if not normal.shape[0]:
        return None
    support = (np.abs(pts @ normal.T - dist) <= tol).sum(axis=0)
    best = int(np.argmax(support))
    return np.abs(pts @ normal[best] - dist[best]) <= tol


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
              tolerance_mm: float = CONSENSUS_TOLERANCE_MM) -> tuple[np.ndarray, float] | None:
    """Robust least-squares plane ``n . X = d`` through (n, 3) points (mm).

    The start is the plane most points agree on within ``tolerance_mm``
    among those both ``cameras`` (their centres, (m, 3) mm; None: any plane)
    see at a slant of at least ``view_share`` of the triangulation angle
    (see ``_consensus``): a least-squares start from all points is pulled by
    a consistent wrong track. Each iteration then drops points farther than
    ``clip_sigma`` robust sigmas (from the median absolute deviation) and
    refits. Returns None when fewer than ``min_points`` finite points remain.
    """
    pts = points[np.all(np.isfinite(points), axis=1)]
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
    return normal, dist


def plane_residual(points: np.ndarray, plane: tuple[np.ndarray, float]) -> np.ndarray:
    """Signed distance (mm) of each point from the plane."""
    normal, dist = plane
    return points @ normal - dist
