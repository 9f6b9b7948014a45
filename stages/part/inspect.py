"""A part's inspection, from its profiles to its verdict (thesis chapter 5).

to the part frame (encoder angles) -> register against the golden (tilt and
shift; the encoder fixes the turn) -> deviation and radius on the golden's
(angle, height) grid -> defects (noise-aware, 10-profile persistence,
scratches) -> holes matched to the golden's -> form per height band ->
verdict against the product spec. A pure function of arrays.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import warnings

import numpy as np

from schemas.product import ProductSpec
from stages.part.defects import DefectParams, find_defects
from stages.part.scratches import ScratchParams, refine_scratch
from stages.part.segmentation import Defect, dilate_line, label_periodic, noise_sigma
from stages.part.deviation import GridPoints, finite_rows, grid_points, maps_from_points
from stages.filters import nanmedian_axis
from stages.part.form import FormParams, FormResult, measure_form, profile_height_mm
from stages.part.holes import (Hole, HoleMatch, HoleParams, MatchParams, NominalHole,
                               SurfaceParams, find_holes, match_holes, mm_per_deg,
                               refine_holes, settle_by_surface)
from stages.part.merge import part_points
from stages.part.register import GoldenReference, Registration, RegisterParams, register
from stages.part.unwrap import row_spacing_mm
from stages.part.verdict import Verdict, diameter_spread_mm, judge


@dataclass(frozen=True)
class InspectParams:
    register: RegisterParams = field(default_factory=RegisterParams)
    defects: DefectParams = field(default_factory=DefectParams)
    scratches: ScratchParams = field(default_factory=ScratchParams)
    holes: HoleParams = field(default_factory=HoleParams)
    surface: SurfaceParams = field(default_factory=SurfaceParams)
    match: MatchParams = field(default_factory=MatchParams)
    form: FormParams = field(default_factory=FormParams)
    #: Where the golden's radius changes faster than this along z (a step
    #: face, the flange's underside) a radial deviation means nothing.
    max_surface_slope: float = 0.5
    #: Height either side of such a place also left out (mm).
    steep_guard_mm: float = 1.0
    #: Distance from the golden's empty regions of a hole's size or more
    #: (drain holes, the part's ends; ``inspectable``) also left out (mm):
    #: on a hole's rim the line falls off the edge and the part's and the
    #: golden's rims, a few hundredths of a mm apart, differ by 0.05 mm
    #: over the first 0.5 mm (a "dent" around every hole).
    hole_guard_mm: float = 1.0
    #: A bin this far (mm) from the golden is a stray point (a mismatch in a
    #: nearly empty profile: -20 mm seen at the demo's sampling), not a
    #: defect: it is not judged.
    gross_mm: float = 2.0
    #: Height bins whose own noise exceeds this many times the median bin's
    #: (rows a highlight blinds in one camera every turn) are not judged.
    noisy_band_factor: float = 2.5
    #: A found empty region counts as a hole when its equivalent diameter is
    #: within this band of the golden's typical hole diameter.
    hole_size_band: tuple[float, float] = (0.6, 1.5)
    #: Share of the golden's surface, on the angles the scan covered, that a
    #: part may lack (no points: the line lost in every frame there) before
    #: its verdict notes where it was not measured. A pass says nothing of
    #: such a region, and the note says so.
    unmeasured_note_share: float = 0.02
    #: A height bin counts as unmeasured in the note's ranges when the part
    #: lacks at least this share of the golden's surface in it.
    unmeasured_band_share: float = 0.5
    #: Threads for the stages that do not wait on one another (holes and
    #: form beside the defects; the scratch filters' lengths; the dents'
    #: smoothing): 1 runs all on the caller's thread. The result is the same.
    threads: int = 2


@dataclass
class PartInspection:
    registration: Registration
    dev_mm: np.ndarray          # (n_angle, n_z) part minus golden, mm, + outward
    radius_mm: np.ndarray       # (n_angle, n_z) part radius, mm
    labels: np.ndarray          # (n_angle, n_z) defect labels
    defects: list[Defect]
    holes: list[HoleMatch]
    form: FormResult
    verdict: Verdict
    noise_mm: float
    arc_mm_per_frame: float
    z_step_mm: float
    inspected_fraction: float   # share of the measured map judged for defects
    #: Share of the golden's surface, on the angles the scan covered, that
    #: the part's map has no point on (``unmeasured_surface``).
    unmeasured_fraction: float = 0.0


def inspectable(dev: np.ndarray, golden: GoldenReference, params: InspectParams,
                min_rim_diameter_mm: float | None = None,
                golden_judged: np.ndarray | None = None) -> np.ndarray:
    """Where the map can be judged for defects: not at a step of the golden
    surface, not in a height band much noisier than the rest, not on the rim
    of a hole or of the part's ends (bool, like ``dev``).

    A rim is where the surface ends: around the golden's empty regions that
    reach the map's top or bottom (off the part) or are at least
    ``min_rim_diameter_mm`` across (equal area; default
    ``params.holes.min_diameter_mm``), the size of a hole. A smaller empty
    patch is a dropout (rows where the golden's line was lost in a few
    frames), with surface all round it: guarded, a strip of such patches
    became a band twice the guard wide where nothing was judged, and cut a
    dent or bump across it in two.

    ``golden_judged`` is ``golden_inspectable(golden, params,
    min_rim_diameter_mm)`` when made beforehand (it depends on the golden
    alone: ``inspect_part`` makes it beside the registration)."""
    if golden_judged is None:
        golden_judged = golden_inspectable(golden, params, min_rim_diameter_mm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        resid = dev - nanmedian_axis(dev, 0, keepdims=True)
        sigma_z = 1.4826 * nanmedian_axis(np.abs(resid), 0)
        typical = np.nanmedian(sigma_z)
    noisy = np.nan_to_num(sigma_z, nan=np.inf) > params.noisy_band_factor * typical
    with np.errstate(invalid="ignore"):
        gross = np.abs(dev) > params.gross_mm
    return golden_judged & ~noisy[None, :] & ~gross


def golden_inspectable(golden: GoldenReference, params: InspectParams,
                       min_rim_diameter_mm: float | None = None) -> np.ndarray:
    """The part of ``inspectable`` that depends on the golden alone: not at
    a step of its surface, not on the rim of a hole or of the part's ends
    (bool, the golden's grid)."""
    with np.errstate(invalid="ignore"):
        slope = np.abs(np.gradient(golden.radius.astype(np.float64), golden.z_step_mm, axis=1))
    steep = np.nan_to_num(slope, nan=0.0) > params.max_surface_slope
    guard = max(int(round(params.steep_guard_mm / golden.z_step_mm)), 0)
    if guard:
        steep = dilate_line(steep, guard, axis=1)
    rim = np.zeros(golden.radius.shape, bool)
    if params.hole_guard_mm > 0:
        ga = max(int(round(params.hole_guard_mm / golden.arc_mm)), 0)
        gz = max(int(round(params.hole_guard_mm / golden.z_step_mm)), 0)
        empty = _rims(~np.isfinite(golden.radius), golden,
                      params.holes.min_diameter_mm if min_rim_diameter_mm is None
                      else min_rim_diameter_mm)
        # Dilate along each axis (a cross-shaped, axis-aligned guard), the
        # angle axis wrapping around the turn.
        rim = dilate_line(empty, gz, axis=1) if gz else empty
        if ga:
            padded = np.concatenate([rim[-ga:], rim, rim[:ga]])
            rim = dilate_line(padded, ga, axis=0)[ga:-ga]
        rim &= np.isfinite(golden.radius)
    return ~steep & ~rim


def _rims(empty: np.ndarray, golden: GoldenReference, min_diameter_mm: float) -> np.ndarray:
    """The golden's empty regions that are edges of its surface (see
    ``inspectable``): those touching the map's first or last height bin and
    those of at least ``min_diameter_mm`` equal-area diameter."""
    labels = label_periodic(empty, True)
    if labels.max() == 0:
        return empty
    area = np.bincount(labels.ravel()) * golden.arc_mm * golden.z_step_mm
    keep = 2.0 * np.sqrt(area / np.pi) >= min_diameter_mm
    keep[np.unique(np.concatenate([labels[:, 0], labels[:, -1]]))] = True
    keep[0] = False
    return keep[labels]


def golden_holes(golden: GoldenReference, params: HoleParams = HoleParams(),
                 size_band: tuple[float, float] = (0.6, 1.5)) -> list[NominalHole]:
    """The golden part's holes, as nominal places: those measured on its
    points when it was made (``GoldenReference.holes``), else those of its
    radius map."""
    if golden.holes is not None:
        found = [Hole(float(a), float(z), float(d), float(np.pi * d * d / 4), 0.0)
                 for a, z, d in np.asarray(golden.holes).reshape(-1, 3)]
    else:
        found, _ = find_holes(golden.radius, golden.z_mm, np.degrees(golden.angle_rad),
                              golden.arc_mm, golden.z_step_mm, params, wrap=True)
    if not found:
        return []
    # Keep the holes of the pattern's own size: an empty region of another
    # size on the golden (a hole merged with a gap) is no nominal place, and
    # a part's search (which uses the same band) could never match it.
    typical = float(np.median([h.diameter_mm for h in found]))
    lo, hi = size_band
    return [NominalHole(h.angle_deg, h.z_mm, h.diameter_mm) for h in found
            if lo * typical <= h.diameter_mm <= hi * typical]


def _per_point(per_row: np.ndarray | None, xyz: np.ndarray) -> np.ndarray | None:
    """A (frames, rows) array's values at the points ``part_points`` keeps
    (the finite ones, in frame then row order); None if there is none."""
    if per_row is None or np.shape(per_row) != np.shape(xyz)[:2]:
        return None
    xyz = np.asarray(xyz)
    return np.asarray(per_row)[finite_rows(xyz.reshape(-1, 3)).reshape(xyz.shape[:2])]


def _empty_on_covered(radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where a radius map (angle bins, heights) has no data on the angles
    a scan covered, and which angles those are (any data)."""
    covered = np.isfinite(radius).any(axis=1)
    empty = ~np.isfinite(radius)
    empty[~covered] = False
    return empty, covered


def unmeasured_surface(dev: np.ndarray, golden_radius: np.ndarray,
                       band_share: float = 0.5) -> tuple[float, np.ndarray]:
    """Where a part was not measured that its golden was: the share of the
    golden's surface bins, on the angles the part's scan covered, where the
    part's deviation map is empty, and the height bins (bool, one per z bin)
    where it lacks at least ``band_share`` of them.

    ``dev`` (angle bins, heights) is finite where both had data; the golden's
    holes are empty in the golden too and so are no loss."""
    covered = np.isfinite(dev).any(axis=1)
    surface = np.isfinite(golden_radius) & covered[:, None]
    lost = surface & ~np.isfinite(dev)
    n = int(surface.sum())
    per_z = surface.sum(axis=0)
    bands = (per_z > 0) & (lost.sum(axis=0) >= band_share * np.maximum(per_z, 1))
    # heights where the golden has no surface either (a step's face, a
    # groove) do not cut a band in two
    idx = np.flatnonzero(bands)
    for a, b in zip(idx[:-1], idx[1:]):
        if b - a > 1 and not per_z[a + 1:b].any():
            bands[a + 1:b] = True
    return (float(lost.sum() / n) if n else 0.0), bands


def _unmeasured_note(share: float, bands: np.ndarray, z_mm: np.ndarray) -> str:
    """The verdict's note on a part's unmeasured surface, with its height
    ranges (mm), the largest first, at most three."""
    runs = []
    idx = np.flatnonzero(bands)
    if idx.size:
        cuts = np.flatnonzero(np.diff(idx) > 1)
        for a, b in zip(np.r_[idx[0], idx[cuts + 1]], np.r_[idx[cuts], idx[-1]]):
            runs.append((b - a + 1, a, b))
    runs.sort(reverse=True)
    where = ", ".join(f"z {z_mm[a]:.0f}-{z_mm[b]:.0f} mm" for _, a, b in runs[:3])
    return (f"{100 * share:.1f} % of the golden's surface not measured on this part"
            + (f" (most at {where})" if where else "") + ": not judged there")


def measure_holes(xyz: np.ndarray, angles_rad: np.ndarray, golden: GoldenReference,
                  edge_rows: np.ndarray | None = None,
                  params: HoleParams = HoleParams()) -> np.ndarray:
    """A golden's own holes measured on one of its scans' profiles (its first:
    the golden's frame), as ``inspect_part`` measures a part's: (n, 3)
    part-frame angle (deg), height (mm), diameter (mm)."""
    pts, frame_ids = part_points(xyz, angles_rad)
    gp = grid_points(pts, golden, None, frame_ids, _per_point(edge_rows, xyz))
    angle_deg = np.degrees(golden.angle_rad)
    # As a part's: a hole is an empty region on the frames the scan covered,
    # and one cut by a partial scan's first or last frame is none.
    empty, covered = _empty_on_covered(golden.radius)
    found, _ = find_holes(empty, golden.z_mm, angle_deg, golden.arc_mm,
                          golden.z_step_mm, params, wrap=True, covered=covered)
    order, starts = gp.by_angle(golden.radius.shape[0])
    args = (gp.z_mm, order, starts, angle_deg, golden.arc_mm, row_spacing_mm(xyz), params)
    # The golden's holes are the places every part is held to. Where the
    # scan resolves holes' edges (some are measured on them), a candidate
    # it cannot measure so (crossed by too few profiles: a gap of a few
    # rows in one or two frames where the line was lost) is no verified
    # hole and is not recorded; it made up half the candidates of a layout
    # whose highlights blinded a row of dimples, and the pattern's size
    # (``golden_holes``) became the mean of the two. At a sampling that
    # resolves no hole's edge (a coarse encoder) the candidates are kept.
    measured = refine_holes(found, *args, wrap=True, point_edge_rows=gp.carried,
                            keep_unmeasured=False)
    found = measured or refine_holes(found, *args, wrap=True, point_edge_rows=gp.carried)
    return np.array([[h.angle_deg, h.z_mm, h.diameter_mm] for h in found],
                    np.float64).reshape(-1, 3)


def scan_sector_deg(angles_rad: np.ndarray) -> float:
    """The turn a scan's frames cover (deg): its frames times their step, 360
    for a full turn (a scan may hold fewer frames than pulses, contract
    section 1)."""
    a = np.asarray(angles_rad, dtype=np.float64)
    if a.size < 2:
        return 0.0
    step = float(np.median(np.abs(np.diff(a))))
    return float(min(np.degrees(step) * a.size, 360.0))


def _drop(defects: list[Defect], labels: np.ndarray, drop: list[bool]
          ) -> tuple[list[Defect], np.ndarray]:
    """The defects without those flagged in ``drop``, labels renumbered 1..n."""
    lut = np.zeros(len(defects) + 1, dtype=labels.dtype)
    kept = []
    for d, gone in zip(defects, drop):
        if not gone:
            kept.append(replace(d, label=len(kept) + 1))
            lut[d.label] = len(kept)
    return kept, lut[labels]


def _pattern_hole_params(nominal: list[NominalHole], params: InspectParams) -> HoleParams:
    """The hole search sized to the golden's pattern (``hole_size_band``
    times its median diameter): an empty region far from the golden's hole
    size is missing data (a blinded stretch, a hole merged with one), not a
    hole; an empty patch of the golden smaller than the band's least is a
    dropout, no rim (``inspectable``)."""
    sizes = [h.diameter_mm for h in nominal if h.diameter_mm]
    if not sizes:
        return params.holes
    typical = float(np.median(sizes))
    return replace(params.holes, min_diameter_mm=params.hole_size_band[0] * typical,
                   max_diameter_mm=params.hole_size_band[1] * typical)


def _holes_and_form(radius: np.ndarray, gp: GridPoints, order: np.ndarray, starts: np.ndarray,
                    golden: GoldenReference, spec: ProductSpec, nominal: list[NominalHole],
                    hole_params: HoleParams, params: InspectParams, row_mm: float,
                    height_mm: float, partial: bool):
    """``inspect_part``'s holes (matched to the golden's expected ones,
    ``nominal``, looked for with ``hole_params``: ``_pattern_hole_params``)
    and form, from the radius map and the grid points alone: (holes,
    expected, the nominal diameters, form)."""
    angle_deg = np.degrees(golden.angle_rad)
    arc = golden.arc_mm
    # A hole is where the part has no data, on the frames the scan covered
    # (regions that reach the map's top or bottom are off the part).
    empty, covered = _empty_on_covered(radius)
    sizes = [h.diameter_mm for h in nominal if h.diameter_mm]
    # The golden's grid is a whole turn whatever the scan covered: its last
    # angle bin neighbours its first, so a partial scan across 0 deg has one
    # region per hole, and a hole its first or last frame cuts touches an
    # uncovered bin (``covered``) on whichever side of 0 deg it lies.
    found, _ = find_holes(empty, golden.z_mm, angle_deg, arc, golden.z_step_mm, hole_params,
                          wrap=True, covered=covered)
    found = refine_holes(found, gp.z_mm, order, starts, angle_deg, arc, row_mm, hole_params,
                         wrap=True, point_edge_rows=gp.carried)
    # Only the golden's holes on the angles this scan covered are expected.
    frame_of = np.rint(np.array([h.angle_deg for h in nominal]) / np.degrees(golden.angle_step_rad)
                       ).astype(int) % covered.size if nominal else np.zeros(0, int)
    # A hole the scan's first or last frame cuts is neither expected nor
    # found (``find_holes`` leaves it out): only those it covers whole.
    reach = [int(np.ceil((h.diameter_mm or 0.0) / 2 / arc)) + 1 for h in nominal]
    expected = [h for h, f, n in zip(nominal, frame_of, reach)
                if covered[np.arange(f - n, f + n + 1) % covered.size].all()]
    holes = match_holes(found, expected, mm_per_deg(angle_deg, arc), params.match)
    # What is left unmatched is judged on whether there is surface or a
    # hole at its place, on the part and on the golden, not on a gap's shape.
    holes = settle_by_surface(holes, empty, ~np.isfinite(golden.radius), covered,
                              np.degrees(golden.angle_step_rad), golden.z_mm,
                              mm_per_deg(angle_deg, arc),
                              float(np.median(sizes)) if sizes else 0.0, params.surface)
    form_params = replace(params.form, band_z_mm=tuple(spec.band_z_mm),
                          band_width_mm=spec.band_width_mm) if spec.band_z_mm else params.form
    # Diameter, height and roundness are properties of the whole turn.
    form = (FormResult(*(float("nan"),) * 5, ()) if partial
            else replace(measure_form(radius, angle_deg, golden.z_mm, form_params),
                         height_mm=height_mm))
    return holes, expected, sizes, form


def _rows_side(xyz: np.ndarray, edge_rows: np.ndarray | None
               ) -> tuple[float, np.ndarray | None]:
    """The profiles' row step (``row_spacing_mm``) and the edge rows of the
    points ``part_points`` keeps (``_per_point``)."""
    return row_spacing_mm(xyz), _per_point(edge_rows, xyz)


def _golden_side(golden: GoldenReference, nominal_holes: list[NominalHole] | None,
                 params: InspectParams
                 ) -> tuple[list[NominalHole], HoleParams, np.ndarray]:
    """``inspect_part``'s work on the golden alone: its expected holes (the
    ones given, else ``golden_holes``), the hole search sized to them
    (``_pattern_hole_params``) and ``golden_inspectable`` with that search's
    least diameter."""
    if nominal_holes is None:
        nominal_holes = golden_holes(golden, params.holes, params.hole_size_band)
    hole_params = _pattern_hole_params(nominal_holes, params)
    return (nominal_holes, hole_params,
            golden_inspectable(golden, params, hole_params.min_diameter_mm))


def inspect_part(xyz: np.ndarray, angles_rad: np.ndarray, golden: GoldenReference,
                 spec: ProductSpec, nominal_holes: list[NominalHole] | None = None,
                 params: InspectParams = InspectParams(),
                 edge_rows: np.ndarray | None = None) -> PartInspection:
    """Inspect one part.

    Parameters
    ----------
    xyz:
        (frames, rows, 3) profile points in the turntable frame (mm).
    angles_rad:
        (frames,) turntable angle of each frame (rad).
    golden:
        The product's golden reference for the same detector.
    spec:
        The product's limits.
    nominal_holes:
        The golden's holes (default: found on the golden itself).
    params:
        The stages' parameters.
    edge_rows:
        (frames, rows) the profiles' ``edge_rows`` (how far each point before
        a gap has surface beyond it, in rows), or None: hole edges then
        follow the row grid's error model alone.

    Raises
    ------
    RegistrationError
        When the part cannot be registered reliably (the reason is given).
    """
    # What depends on the golden alone (its expected holes, the hole search
    # sized to them, where its surface can be judged) is made on a pool
    # thread beside the registration; holes and form need the radius map
    # and the points only, and run beside the defects. The results are the
    # same on any number of threads.
    pool = ThreadPoolExecutor(params.threads) if params.threads > 1 else None
    try:
        side = (pool.submit(_golden_side, golden, nominal_holes, params)
                if pool is not None else None)
        # The profiles' row step and the edge rows of their points do not
        # depend on the registration either.
        rows = (pool.submit(_rows_side, xyz, edge_rows) if pool is not None else None)
        pts, frame_ids = part_points(xyz, angles_rad)
        reg = register(pts, golden, params.register)
        row_mm, point_edge_rows = (rows.result() if rows is not None
                                   else _rows_side(xyz, edge_rows))
        gp = grid_points(pts, golden, reg.transform, frame_ids, point_edge_rows)
        del point_edge_rows
        # the height from the points themselves (only z of the registered part)
        height_mm = profile_height_mm(pts @ reg.transform[2, :3] + reg.transform[2, 3],
                                      frame_ids, row_mm)
        del pts, frame_ids
        dev_map, radius = maps_from_points(gp, golden, pool=pool)
        dev = dev_map.dev_mm
        angle_deg = np.degrees(golden.angle_rad)
        arc = golden.arc_mm
        sector_deg = scan_sector_deg(angles_rad)
        partial = sector_deg < 360.0 - 0.5 * np.degrees(golden.angle_step_rad)
        full = not partial and np.isfinite(radius).any(axis=1).mean() > 0.98
        order, starts = gp.by_angle(radius.shape[0])
        nominal_holes, hole_params, golden_judged = (
            side.result() if side is not None else _golden_side(golden, nominal_holes, params))
        holes_args = (radius, gp, order, starts, golden, spec, nominal_holes, hole_params,
                      params, row_mm, height_mm, partial)
        holes_form = pool.submit(_holes_and_form, *holes_args) if pool is not None else None
        judged = inspectable(dev, golden, params, hole_params.min_diameter_mm, golden_judged)
        dev_judged = np.where(judged, dev, np.nan)
        defects, labels = find_defects(dev_judged, golden.z_mm, angle_deg, arc, golden.z_step_mm,
                                       params.defects, params.scratches, wrap=full, pool=pool)
        holes, expected, sizes, form = (holes_form.result() if holes_form is not None
                                        else _holes_and_form(*holes_args))
    finally:
        if pool is not None:
            pool.shutdown()
    # A scratch narrower than a bin: measured again on its points, at row step.
    defects = [refine_scratch(d, gp.z_mm, gp.dev_mm, order, starts, angle_deg, arc, row_mm,
                              params.scratches, wrap=full) if d.kind == "scratch" else d
               for d in defects]
    # One the points show shorter than a scratch is not one.
    sp = params.scratches
    short = [d.kind == "scratch" and (d.length_mm < sp.min_length_mm
                                      or d.length_mm < sp.min_frames * arc - 1e-9)
             for d in defects]
    if any(short):
        defects, labels = _drop(defects, labels, short)
    # The product spec says what size of feature is a defect: one smaller
    # than its rule (the demo's 40 mm over 10 profiles) is not reported.
    small = [d.kind in spec.defects and (d.length_mm < spec.defects[d.kind].min_length_mm
                                          or d.width_mm < spec.defects[d.kind].min_width_mm)
             for d in defects]
    if any(small):
        defects, labels = _drop(defects, labels, small)
    devs = [h.diameter_mm - expected[h.nominal].diameter_mm for h in holes
            if h.status == "ok" and h.nominal is not None
            and expected[h.nominal].diameter_mm is not None]
    verdict = judge(spec, form.diameter_mm, form.height_mm, form.roundness_mm, defects, holes,
                    hole_spread_mm=diameter_spread_mm(devs),
                    sampling_note=f" at this sampling ({arc:.2f} mm per frame along the "
                                  f"circumference, {golden.z_step_mm:.2f} mm in height)",
                    partial_turn_deg=sector_deg if partial else None)
    covered_bins = np.isfinite(dev)
    share = float((judged & covered_bins).sum() / max(covered_bins.sum(), 1))
    lost, bands = unmeasured_surface(dev, golden.radius, params.unmeasured_band_share)
    if lost > params.unmeasured_note_share:
        verdict = replace(verdict, notes=verdict.notes + (
            _unmeasured_note(lost, bands, golden.z_mm),))
    return PartInspection(reg, dev, radius, labels, defects, holes, form, verdict,
                          float(noise_sigma(dev_judged)), arc, golden.z_step_mm, share, lost)
