"""Drain holes from the empty pattern of a part's unwrapped map, and their
match against the golden part's nominal holes.

A hole is a connected region without data (NaN in the deviation or radius
map, or ``False`` in a validity mask) that lies inside the part (it touches
neither the first nor the last z bin, which are off the part above and below)
and has a plausible size. Its centre is the centroid of its pixels in mm on
the unwrapped surface, its diameter that of the circle of equal area.
``refine_holes`` then measures each hole again from the points themselves: a
circle fitted to the hole's edge in every profile that crosses it, at the
profile's row resolution instead of the map's bins.
Frames are ``arc_mm_per_frame`` mm of circumference apart and z bins
``z_step_mm`` mm; for a full revolution (``wrap=True``) frame 0 follows
frame N-1.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares, linear_sum_assignment

from stages.part.segmentation import angle_at, label_periodic

STATUSES = ("ok", "missing", "extra")


@dataclass(frozen=True)
class HoleParams:
    """Finding holes.

    Attributes
    ----------
    min_diameter_mm, max_diameter_mm:
        Plausible equivalent diameters (mm); smaller empty regions are
        dropouts, larger ones are not holes (a missing stripe, the part's end).
    fill_islands:
        Fill valid islands enclosed by a hole (stray points inside it)
        before measuring.
    """

    min_diameter_mm: float = 1.0
    max_diameter_mm: float = 40.0
    fill_islands: bool = True
    #: Least number of profiles crossing a hole for its edge-circle fit; a
    #: hole seen by fewer keeps its equal-area measure.
    min_edge_profiles: int = 4
    #: A hole is roughly round: its extent along the circumference and along
    #: the height (mm) differ by at most this factor ...
    max_aspect: float = 2.5
    #: ... and it fills at least this share of the ellipse in its bounding
    #: box (a circle fills all of it; a stretch where the line was lost, a
    #: band or a ragged gap, does not).
    min_fill: float = 0.6
    #: A hole has surface around it: at least this share of the map's cells
    #: in a ring of ``ring_cells`` around the region hold data.
    min_surround: float = 0.8
    ring_cells: int = 2
    #: A hole's edge is a circle: the profiles' crossings of it lie on the
    #: circle fitted to them (``refine_holes``), four in five within this
    #: (mm) of it or ``max_edge_scatter_rows`` row steps,
    #: whichever is more. A punched or drilled edge measured at the row
    #: step scatters by 0.01 to 0.03 mm (0.3 row where the edges are not
    #: measured); the ends of a gap where the line faded out (a highlight
    #: blinding the inside of a dimple) lie where the light happened to
    #: fail, tenths of a mm to mm off any circle (a median of 0.24 to
    #: 0.85 mm on the blinded dimples of benchmarks/randomparts.py's layout
    #: 3003). Such a
    #: gap is no hole, and a golden that took it for one would expect it on
    #: every part.
    max_edge_scatter_mm: float = 0.1
    max_edge_scatter_rows: float = 1.0


@dataclass(frozen=True)
class MatchParams:
    """Matching found holes to nominal ones.

    Attributes
    ----------
    position_tol_mm:
        Greatest distance (mm, on the unwrapped surface) between a found hole
        and its nominal place for the two to match.
    diameter_tol_mm:
        Greatest difference (mm) of a matched hole's diameter from its
        nominal one (when the nominal one is known) for it to be in tolerance.
    """

    position_tol_mm: float = 2.0
    diameter_tol_mm: float = 0.3


@dataclass(frozen=True)
class Hole:
    """A hole found in a map.

    Attributes
    ----------
    angle_deg:
        Part-frame angle of its centre (deg, in [0, 360)).
    z_mm:
        Height of its centre (mm).
    diameter_mm:
        Equivalent-circle diameter (mm).
    area_mm2:
        Area (mm^2).
    frame:
        Fractional frame index of its centre.
    """

    angle_deg: float
    z_mm: float
    diameter_mm: float
    area_mm2: float
    frame: float


@dataclass(frozen=True)
class NominalHole:
    """A hole of the golden part: its place and, when known, its diameter (deg, mm)."""

    angle_deg: float
    z_mm: float
    diameter_mm: float | None = None


@dataclass(frozen=True)
class HoleMatch:
    """One row of the ``holes`` table (CONTRACT section 5).

    ``ok`` rows carry the found hole's place and diameter and the offset
    from its nominal place (mm); ``missing`` rows the nominal place, NaN
    diameter and offset; ``extra`` rows the found hole, NaN offset.
    ``diameter_ok`` is ``False`` only for an ``ok`` hole whose nominal
    diameter is known and missed by more than the tolerance.
    """

    hole_id: int
    angle_deg: float
    z_mm: float
    diameter_mm: float
    offset_mm: float
    status: str
    nominal: int | None = None
    diameter_ok: bool = True

    def to_dict(self) -> dict:
        return {"hole_id": self.hole_id, "angle_deg": self.angle_deg, "z_mm": self.z_mm,
                "diameter_mm": self.diameter_mm, "offset_mm": self.offset_mm,
                "status": self.status}


def find_holes(empty: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
               arc_mm_per_frame: float, z_step_mm: float,
               params: HoleParams = HoleParams(),
               wrap: bool = True, covered: np.ndarray | None = None
               ) -> tuple[list[Hole], np.ndarray]:
    """Holes as connected empty regions inside the part, of a hole's shape:
    closed (not touching the map's top or bottom, nor a frame the scan did
    not cover), of plausible size, roughly round and with surface around it.
    An empty region of any other shape is where the line was lost, not a
    hole; one cut by a partial scan's first or last frame is neither found
    nor (``stages.part.inspect.inspect_part``) expected.

    Parameters
    ----------
    empty:
        (frames, n_z) bool, ``True`` where there is no data; or a float map
        (deviation or radius, mm), whose NaNs are taken as empty.
    z_mm:
        (n_z,) bin centres (mm).
    angle_deg:
        (frames,) part-frame angles (deg).
    arc_mm_per_frame, z_step_mm:
        Grid steps (mm).
    params:
        Plausible sizes.
    wrap:
        Whether the map is a full revolution.
    covered:
        (frames,) bool: the frames the scan covered (default all); a region
        next to an uncovered frame is cut by the scan's end.

    Returns
    -------
    tuple
        The holes, in label order, and the (frames, n_z) int32 label image
        (hole ``i`` of the list has label ``i + 1``).
    """
    empty = np.asarray(empty)
    if empty.dtype != bool:
        empty = ~np.isfinite(empty.astype(np.float64))
    if empty.ndim != 2:
        raise ValueError(f"expected a (frames, n_z) mask, got shape {empty.shape}")
    z_mm = np.asarray(z_mm, dtype=np.float64)
    angle_deg = np.asarray(angle_deg, dtype=np.float64)
    if z_mm.shape != (empty.shape[1],) or angle_deg.shape != (empty.shape[0],):
        raise ValueError(f"z_mm {z_mm.shape} and angle_deg {angle_deg.shape} do not fit "
                         f"the map's shape {empty.shape}")
    if not (arc_mm_per_frame > 0 and z_step_mm > 0):
        raise ValueError("grid steps must be positive")
    n_frames, n_z = empty.shape
    labels = label_periodic(empty, wrap)
    edge = set(np.unique(np.concatenate([labels[:, 0], labels[:, -1]])).tolist())
    cut = np.zeros(n_frames, bool)
    if covered is not None:
        gone = ~np.asarray(covered, bool)
        # the frames next to an uncovered one (the scan's ends)
        cut |= gone | np.roll(gone, 1) | np.roll(gone, -1)
    if cut.any():
        edge |= set(np.unique(labels[cut]).tolist())
    edge.discard(0)
    pixel_mm2 = arc_mm_per_frame * z_step_mm
    found: list[Hole] = []
    out = np.zeros(empty.shape, dtype=np.int32)
    # Each region is handled inside its bounding box (one pixel of margin),
    # not on the whole map: a part has hundreds of holes.
    for lab, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None or lab in edge:
            continue
        fs, zs = box
        seam = wrap and fs.start == 0 and fs.stop == n_frames  # may cross the seam
        sub_f = slice(0, n_frames) if seam else slice(max(fs.start - 1, 0),
                                                      min(fs.stop + 1, n_frames))
        sub_z = slice(max(zs.start - 1, 0), min(zs.stop + 1, n_z))
        mask = labels[sub_f, sub_z] == lab
        if params.fill_islands:
            mask = _fill(mask, seam)
        fi, zi = np.nonzero(mask)
        fi = fi + sub_f.start
        zi = zi + sub_z.start
        area = fi.size * pixel_mm2
        d = 2.0 * np.sqrt(area / np.pi)
        if not params.min_diameter_mm <= d <= params.max_diameter_mm:
            continue
        if not _hole_shaped(mask, labels[sub_f, sub_z] == 0, empty[sub_f, sub_z],
                            arc_mm_per_frame, z_step_mm, params, seam):
            continue
        if wrap:
            # centre on a circle: unwrap around the circular mean of the frames
            phase = np.angle(np.mean(np.exp(2j * np.pi * fi / n_frames)))
            ref = phase / (2 * np.pi) * n_frames
            fi = ref + (fi - ref + n_frames / 2) % n_frames - n_frames / 2
        f_c = float(np.mean(fi)) % n_frames
        z_c = float(np.interp(np.mean(zi), np.arange(z_mm.size), z_mm))
        found.append(Hole(angle_deg=angle_at(f_c, angle_deg, wrap), z_mm=z_c,
                          diameter_mm=float(d), area_mm2=float(area), frame=f_c))
        window = out[sub_f, sub_z]
        window[mask & (window == 0)] = len(found)
    return found, out


def _hole_shaped(mask: np.ndarray, valid: np.ndarray, empty: np.ndarray, arc_mm: float,
                 z_mm: float, params: HoleParams, seam: bool) -> bool:
    """Whether a region (``mask`` in its window) is shaped like a hole:
    roughly round (``max_aspect``, ``min_fill``) with surface around it
    (``min_surround`` of its ring holds data, ``valid``)."""
    if seam:
        rows = np.nonzero(mask.any(axis=1))[0]
        shift = mask.shape[0] // 2 - int(rows[0]) if rows.size else 0
        mask, valid = np.roll(mask, shift, axis=0), np.roll(valid, shift, axis=0)
        empty = np.roll(empty, shift, axis=0)
    fi, zi = np.nonzero(mask)
    w = (fi.max() - fi.min() + 1) * arc_mm
    h = (zi.max() - zi.min() + 1) * z_mm
    if max(w, h) > params.max_aspect * min(w, h):
        return False
    if fi.size * arc_mm * z_mm < params.min_fill * np.pi / 4 * w * h:
        return False
    n = params.ring_cells
    pad = np.pad(mask, n)
    ring = ndimage.binary_dilation(pad, np.ones((2 * n + 1, 2 * n + 1), bool)) & ~pad
    ring = ring[n:-n, n:-n]
    data = ~np.asarray(empty, bool)
    total = ring.sum()
    return bool(total == 0 or (ring & data).sum() >= params.min_surround * total)


def _fill(mask: np.ndarray, wrap: bool) -> np.ndarray:
    if not wrap:
        return ndimage.binary_fill_holes(mask)
    # roll the hole away from the seam so filling sees it whole
    rows = np.nonzero(mask.any(axis=1))[0]
    shift = mask.shape[0] // 2 - int(rows[0]) if rows.size else 0
    filled = ndimage.binary_fill_holes(np.roll(mask, shift, axis=0))
    return np.roll(filled, -shift, axis=0)


def mm_per_deg(angle_deg: np.ndarray, arc_mm_per_frame: float) -> float:
    """Circumference per degree (mm/deg) of a map's frames."""
    angle_deg = np.asarray(angle_deg, dtype=np.float64)
    steps = np.abs((np.diff(angle_deg) + 180.0) % 360.0 - 180.0)
    return float(arc_mm_per_frame / np.median(steps))


def match_holes(found: list[Hole], nominal: list[NominalHole], mm_per_degree: float,
                params: MatchParams = MatchParams()) -> list[HoleMatch]:
    """Match found holes to nominal ones (least total distance, within tolerance).

    Parameters
    ----------
    found:
        The holes of the part.
    nominal:
        The golden part's holes.
    mm_per_degree:
        Circumference per degree (mm/deg), e.g. ``mm_per_deg(angle_deg, arc)``
        or ``radius_mm * pi / 180``.
    params:
        Tolerances.

    Returns
    -------
    list of HoleMatch
        One row per nominal hole (``ok`` or ``missing``, in nominal order)
        then one per unmatched found hole (``extra``); ``hole_id`` counts
        from 0 in that order.
    """
    if not mm_per_degree > 0:
        raise ValueError(f"mm_per_degree must be positive, got {mm_per_degree}")
    dist = np.full((len(nominal), len(found)), np.inf)
    for i, n in enumerate(nominal):
        for j, h in enumerate(found):
            da = (h.angle_deg - n.angle_deg + 180.0) % 360.0 - 180.0
            dist[i, j] = np.hypot(da * mm_per_degree, h.z_mm - n.z_mm)
    pairs: dict[int, int] = {}
    if dist.size:
        big = 1e9
        cost = np.where(dist <= params.position_tol_mm, dist, big)
        for i, j in zip(*linear_sum_assignment(cost)):
            if cost[i, j] < big:
                pairs[int(i)] = int(j)
    rows: list[HoleMatch] = []
    for i, n in enumerate(nominal):
        if i in pairs:
            h = found[pairs[i]]
            d_ok = (n.diameter_mm is None
                    or abs(h.diameter_mm - n.diameter_mm) <= params.diameter_tol_mm)
            rows.append(HoleMatch(len(rows), h.angle_deg, h.z_mm, h.diameter_mm,
                                  float(dist[i, pairs[i]]), "ok", i, d_ok))
        else:
            rows.append(HoleMatch(len(rows), n.angle_deg, n.z_mm, float("nan"),
                                  float("nan"), "missing", i))
    used = set(pairs.values())
    for j, h in enumerate(found):
        if j not in used:
            rows.append(HoleMatch(len(rows), h.angle_deg, h.z_mm, h.diameter_mm,
                                  float("nan"), "extra"))
    return rows


def void_fraction(empty: np.ndarray, covered: np.ndarray, angle_step_deg: float,
                  z_mm: np.ndarray, mm_per_degree: float, angle_deg: float, z_c_mm: float,
                  radius_mm: float) -> float:
    """The share of a map's covered cells within ``radius_mm`` of a place
    (deg, mm) that hold no data: near 1 where there is a hole (whatever the
    shape the found gap has), near 0 where there is surface. NaN where the
    scan covered no cell of the disk.

    ``empty`` is the (n_angle, n_z) mask of cells without data, angle bin
    ``i`` at ``i * angle_step_deg``; ``covered`` the (n_angle,) bins scanned.
    """
    n_a, n_z = empty.shape
    z_step = float(np.median(np.diff(z_mm))) if z_mm.size > 1 else 1.0
    half_a = int(np.ceil(radius_mm / (mm_per_degree * angle_step_deg)))
    half_z = int(np.ceil(radius_mm / z_step))
    a0 = int(np.rint(angle_deg / angle_step_deg))
    z0 = int(np.rint((z_c_mm - z_mm[0]) / z_step))
    ai = np.arange(a0 - half_a, a0 + half_a + 1)
    zi = np.arange(max(z0 - half_z, 0), min(z0 + half_z + 1, n_z))
    if zi.size == 0:
        return float("nan")
    # cells that overlap the disk: on a coarse grid a hole's centre may lie
    # between bin centres, none of them within its radius
    da = (ai[:, None] * angle_step_deg - angle_deg + 180.0) % 360.0 - 180.0
    gap_a = np.maximum(np.abs(da) * mm_per_degree - 0.5 * angle_step_deg * mm_per_degree, 0.0)
    gap_z = np.maximum(np.abs(z_mm[zi][None, :] - z_c_mm) - 0.5 * z_step, 0.0)
    inside = np.hypot(gap_a, gap_z) <= radius_mm
    ai = ai % n_a
    inside &= np.asarray(covered, bool)[ai][:, None]
    if not inside.any():
        return float("nan")
    return float(empty[np.ix_(ai, zi)][inside].mean())


def settle_by_surface(rows: list[HoleMatch], part_empty: np.ndarray,
                      golden_empty: np.ndarray, covered: np.ndarray, angle_step_deg: float,
                      z_mm: np.ndarray, mm_per_degree: float, hole_diameter_mm: float,
                      params: "SurfaceParams" = None) -> list[HoleMatch]:
    """Unmatched holes judged on what is there, not on the shape of a gap.

    A hole is missing when the part has surface where the golden has its
    hole (the hole was not punched), and extra when the part has a hole
    where the golden has surface. A gap whose outline was not taken for a
    hole (a hole merged with a stretch where the line was lost, or seen by
    one profile of a coarse scan) proves neither: a ``missing`` row whose
    place on the part is mostly empty is the hole, present and unmeasured
    (``ok``, NaN diameter and offset); an ``extra`` row whose place on the
    golden is mostly empty is a hole the golden has too (``ok``, NaN
    offset). ``part_empty`` and ``golden_empty`` are (n_angle, n_z) masks
    on the golden's grid; the share looked at is the core of the hole,
    ``params.core`` of its radius, so that a found place a little off the
    true one still looks into the hole.
    """
    params = params or SurfaceParams()
    out: list[HoleMatch] = []
    for r in rows:
        if r.status == "ok":
            out.append(replace(r, hole_id=len(out)))
            continue
        d = r.diameter_mm if np.isfinite(r.diameter_mm) else hole_diameter_mm
        where = part_empty if r.status == "missing" else golden_empty
        share = void_fraction(where, covered, angle_step_deg, z_mm, mm_per_degree,
                              r.angle_deg, r.z_mm, params.core * d / 2)
        if np.isfinite(share) and share >= params.min_void:
            r = replace(r, status="ok", diameter_mm=float("nan") if r.status == "missing"
                        else r.diameter_mm, offset_mm=float("nan"))
        out.append(replace(r, hole_id=len(out)))
    return out


@dataclass(frozen=True)
class SurfaceParams:
    """What decides an unmatched hole (``settle_by_surface``).

    Attributes
    ----------
    core:
        Share of the hole's radius looked into (1): the core stays inside
        the hole for a place off by up to the rest of the radius.
    min_void:
        Share of that core without data (1) from which the place is taken
        for a hole; below it, for surface.
    """

    core: float = 0.6
    min_void: float = 0.5


def _kasa(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic least-squares circle (centre x, centre y, radius)."""
    a = np.column_stack([x, y, np.ones_like(x)])
    c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    xc, yc = 0.5 * c[0], 0.5 * c[1]
    return float(xc), float(yc), float(np.sqrt(max(c[2] + xc * xc + yc * yc, 0.0)))


def hole_edges(z_by_profile: list[np.ndarray], z_centre_mm: float, half_span_mm: float,
               min_gap_mm: float, ext_by_profile: list[np.ndarray] | None = None):
    """Where each profile crosses a hole: the widest gap between its heights
    within ``z_centre_mm +- half_span_mm``, if wider than ``min_gap_mm``.

    Returns ``(index, below, above)``: the profiles that cross, the height of
    the last point below the hole and of the first above (mm); with
    ``ext_by_profile`` (each point's ``edge_rows``) also ``(below_ext,
    above_ext)``, those two points' values (rows, NaN where unknown).
    """
    idx, lo, hi, lo_e, hi_e = [], [], [], [], []
    for i, z in enumerate(z_by_profile):
        near = np.abs(z - z_centre_mm) <= half_span_mm
        order = np.argsort(z[near], kind="stable")
        zz = z[near][order]
        if zz.size < 2:
            continue
        gaps = np.diff(zz)
        j = int(np.argmax(gaps))
        if gaps[j] > min_gap_mm:
            idx.append(i)
            lo.append(zz[j])
            hi.append(zz[j + 1])
            if ext_by_profile is not None:
                e = ext_by_profile[i][near][order]
                lo_e.append(e[j])
                hi_e.append(e[j + 1])
    out = (np.array(idx, int), np.array(lo), np.array(hi))
    if ext_by_profile is None:
        return out
    return out + (np.array(lo_e, float), np.array(hi_e, float))


def _circle_by(cost, start: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """The circle (centre x, centre y, radius) minimising ``cost`` from
    ``start`` (Levenberg-Marquardt), or None when the fit fails."""
    try:
        fit = least_squares(cost, list(start), method="lm")
    except ValueError:
        return None
    if not (fit.success and np.all(np.isfinite(fit.x)) and fit.x[2] > 0):
        return None
    return float(fit.x[0]), float(fit.x[1]), float(fit.x[2])


def _geometric_circle(x: np.ndarray, y: np.ndarray, w: np.ndarray
                      ) -> tuple[float, float, float] | None:
    """Weighted least-squares circle on geometric distances."""
    return _circle_by(lambda p: w * (np.hypot(x - p[0], y - p[1]) - p[2]), _kasa(x, y))


def _crossings(s_mm: np.ndarray, below_mm: np.ndarray, above_mm: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each profile's two last points at a hole, as (s, height, side): side
    +1 for the point below it (the edge lies above the point), -1 above."""
    x = np.concatenate([s_mm, s_mm])
    last = np.concatenate([below_mm, above_mm])
    side = np.concatenate([np.ones(s_mm.size), -np.ones(s_mm.size)])
    return x, last, side


def _edge_points(last: np.ndarray, side: np.ndarray, row_mm: float,
                 beyond_rows: tuple[np.ndarray, np.ndarray] | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The edge beyond each last point (heights, mm): by the measured
    ``beyond_rows`` where known, else one row on (the row grid's most likely
    distance); and where it was measured."""
    if beyond_rows is None:
        known = np.zeros(last.size, bool)
        return last + side * row_mm, known
    ext = np.concatenate([np.asarray(beyond_rows[0], float), np.asarray(beyond_rows[1], float)])
    known = np.isfinite(ext)
    return last + side * np.where(known, ext, 1.0) * row_mm, known


def fit_edge_circle(s_mm: np.ndarray, below_mm: np.ndarray, above_mm: np.ndarray,
                    row_mm: float, beyond_rows: tuple[np.ndarray, np.ndarray] | None = None,
                    min_measured: float = 0.8) -> tuple[float, float, float] | None:
    """The hole's circle (centre along the circumference, centre height,
    radius; mm) from its crossings by profiles at ``s_mm``.

    A profile's last point below a hole is not the edge: the edge lies
    beyond it by what the row grid hides, the part of a row between that
    point and the first missing one (the detector's stored rows, uniform in
    [0, 1) row) plus the part of the rectified row resampling loses at a gap
    (again uniform in [0, 1) row). Their sum is triangular on [0, 2) rows,
    mode 1; the circle is the maximum-likelihood one under that error
    (a least-squares fit to the midpoints starts it). ``None`` when the fit
    fails.

    With ``beyond_rows`` (how far past each last point the frame flow put
    the edge from the partly lit rows, ``stages.frame.profile.gap_edges``; NaN
    where it could not) and at least ``min_measured`` of the points so
    measured, the edge points are those and the circle is their least
    squares one (points without a measure at the model's mode, one row on,
    weighted by the ratio of the two errors).
    """
    x, last, side = _crossings(s_mm, below_mm, above_mm)
    if x.size < 6 or not row_mm > 0:
        return None
    if beyond_rows is not None:
        edge, known = _edge_points(last, side, row_mm, beyond_rows)
        if known.mean() >= min_measured:
            # triangular on [0, 2) rows: sd 0.41 row; a measured edge about 0.15
            weight = np.where(known, 1.0, 0.15 / 0.41)
            return _geometric_circle(x, edge, weight)

    def cost(p: np.ndarray) -> np.ndarray:
        half = np.sqrt(np.maximum(p[2] ** 2 - (x - p[0]) ** 2, 1e-12))
        edge = p[1] - side * half                       # lower edge for points below
        beyond = side * (edge - last) / row_mm          # rows past the last point
        return np.sqrt(-np.log(np.clip(1.0 - np.abs(beyond - 1.0), 1e-3, None)))

    return _circle_by(cost, _kasa(x, last + side * row_mm))


#: The share (%) of a hole's edge points whose distance from its circle
#: ``edge_scatter_mm`` reports.
EDGE_SCATTER_PERCENTILE = 80.0


def edge_scatter_mm(fit: tuple[float, float, float], s_mm: np.ndarray, below_mm: np.ndarray,
                    above_mm: np.ndarray, row_mm: float,
                    beyond_rows: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """How far (mm) a hole's edge points lie from its fitted circle ``fit``
    (as :func:`fit_edge_circle` returns it), as the 80th percentile of
    their distances: each crossing's edge is its last point plus the
    measured ``beyond_rows`` where known, else one row on (the row grid's
    most likely distance). A stray point inside a hole moves one or two
    crossings in ten and leaves a round hole round; a hole whose side merges
    with a band where the line was lost (its edge there the band's straight
    border) is not one: half its crossings are off."""
    sc, zc, r = fit
    x, last, side = _crossings(s_mm, below_mm, above_mm)
    edge, _ = _edge_points(last, side, row_mm, beyond_rows)
    return float(np.percentile(np.abs(np.hypot(x - sc, edge - zc) - r), EDGE_SCATTER_PERCENTILE))


def refine_holes(found: list[Hole], point_z: np.ndarray, order: np.ndarray, starts: np.ndarray,
                 angle_deg: np.ndarray, arc_mm_per_frame: float, row_mm: float,
                 params: HoleParams = HoleParams(), wrap: bool = True,
                 point_edge_rows: np.ndarray | None = None,
                 keep_unmeasured: bool = True) -> list[Hole]:
    """Each hole's centre and diameter from its edge in the profiles.

    The map's bins (a frame step by some 0.2 mm) quantise a 5 mm hole's
    equal-area diameter by a few hundredths; the profiles hold its edge at
    every row. For each profile through the hole, the gap in its heights is
    taken, and a circle is fitted to all the gaps' ends
    (:func:`fit_edge_circle`).

    Parameters
    ----------
    found:
        Holes from :func:`find_holes` on the same grid.
    point_z:
        (n,) height of every point (mm); the points of angle bin ``a`` are
        ``order[starts[a]:starts[a + 1]]`` (``GridPoints.by_angle``).
    angle_deg:
        (frames,) part-frame angle of each bin (deg).
    arc_mm_per_frame:
        Circumference per bin (mm).
    row_mm:
        Height step between a profile's rows (mm).
    params:
        ``min_edge_profiles``.
    wrap:
        Whether the map is a full revolution.
    point_edge_rows:
        (n,) each point's ``edge_rows`` from the profiles (NaN where none),
        or None: the edge then follows the row grid's error model alone.
    keep_unmeasured:
        Keep a hole the fit cannot measure (too few profiles cross it, or
        its circle disagrees with the region's size) as it was found; False
        leaves it out.

    Returns
    -------
    list of Hole
        The same holes, measured again where the fit holds (the area is the
        fitted circle's); a hole the fit cannot measure is kept as it was.
        A region whose crossings the fit reaches but which are no circle
        (their scatter over ``max_edge_scatter_mm`` and
        ``max_edge_scatter_rows``: :func:`edge_scatter_mm`) is not a hole
        and is left out.
    """
    n = angle_deg.size
    out: list[Hole] = []
    for h in found:
        r0 = 0.5 * h.diameter_mm
        reach = int(np.ceil(r0 / arc_mm_per_frame)) + 2
        bins = np.arange(int(np.floor(h.frame)) - reach, int(np.ceil(h.frame)) + reach + 1)
        if wrap:
            bins_mod = bins % n
        else:
            keep = (bins >= 0) & (bins < n)
            bins, bins_mod = bins[keep], bins[keep]
        sel = [order[starts[a]:starts[a + 1]] for a in bins_mod]
        zs = [point_z[q] for q in sel]
        beyond = None
        if point_edge_rows is not None:
            idx, lo, hi, lo_e, hi_e = hole_edges(zs, h.z_mm, r0 + 1.0, 2.5 * row_mm,
                                                 [point_edge_rows[q] for q in sel])
            beyond = (lo_e, hi_e)
        else:
            idx, lo, hi = hole_edges(zs, h.z_mm, r0 + 1.0, 2.5 * row_mm)
        fit = None
        if idx.size >= params.min_edge_profiles:
            s = (bins[idx] - h.frame) * arc_mm_per_frame
            fit = fit_edge_circle(s, lo, hi, row_mm, beyond)
        if fit is not None and edge_scatter_mm(fit, s, lo, hi, row_mm, beyond) > max(
                params.max_edge_scatter_mm, params.max_edge_scatter_rows * row_mm):
            continue  # its edge is no circle: where the line was lost
        if fit is None or abs(fit[2] - r0) > 0.25 * r0:
            if keep_unmeasured:
                out.append(h)
            continue
        sc, zc, r = fit
        f_c = (h.frame + sc / arc_mm_per_frame) % n if wrap else h.frame + sc / arc_mm_per_frame
        out.append(Hole(angle_deg=angle_at(f_c, angle_deg, wrap), z_mm=zc, diameter_mm=2.0 * r,
                        area_mm2=float(np.pi * r * r), frame=float(f_c)))
    return out
