"""Form of a part from its radius map: diameter, roundness and height.

Per height band the profile r(theta) (the mean radius per frame over the
band's z bins) gets the least-squares reference circle (ISO 12181 LSCI: the
geometric circle fit in the plane) and the minimum-zone circles (MZCI: the
two concentric circles of least radial separation holding the profile),
found by linear programming on the limacon model ``r_i = R + a cos theta_i +
b sin theta_i + e_i`` about the LSCI centre, exact to first order in the
small remaining offset. Lengths in mm, angles in deg unless said otherwise.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, linprog

from stages.jit import njit  # numba's, compiled on first call


@dataclass(frozen=True)
class FormParams:
    """Bands and coverage.

    Attributes
    ----------
    band_z_mm:
        Centres of the height bands (mm); empty for ``n_bands`` bands spread
        evenly over the part's height.
    band_width_mm:
        Height of each band (mm).
    n_bands:
        Bands when ``band_z_mm`` is empty.
    min_frames:
        Least frames with data for a band to be measured.
    min_row_coverage:
        Least fraction of frames with data for a z bin to count as part of
        the part (for its height).
    gross_mm:
        A band point farther than this from the least-squares circle is not
        the surface (a stray point at a hole's edge, a mismatch) and is left
        out of the circle fits; the minimum zone takes every point it is
        given, so one such point would be the roundness. Real form errors
        that large are defects, which the defect map reports.
    filter_upr:
        Cutoff of the ISO 12181-2 Gaussian profile filter (undulations per
        revolution; 50% transmission there), applied to each band's radius
        profile before the circles are fitted; 0 for none. Unfiltered, the
        minimum zone of a finely sampled turn is its noise's extreme pair
        (it grows with the number of pulses); filtered at 50 UPR an ovality
        (2 UPR) passes whole. Used when the band's frames cover the turn on
        a regular grid; otherwise the profile is taken as it is.
    """

    band_z_mm: tuple[float, ...] = ()
    band_width_mm: float = 2.0
    n_bands: int = 3
    min_frames: int = 8
    min_row_coverage: float = 0.5
    gross_mm: float = 1.0
    filter_upr: float = 50.0


@dataclass(frozen=True)
class BandForm:
    """The form of one height band.

    Attributes
    ----------
    z_mm:
        Band centre (mm).
    frames:
        Frames with data.
    centre_x_mm, centre_y_mm:
        LSCI centre in the part frame (mm).
    diameter_mm:
        LSCI diameter (mm).
    roundness_lsci_mm:
        Peak-to-valley of the radial deviations from the LSCI (mm).
    roundness_mm:
        Minimum-zone roundness, MZCI (mm); <= the LSCI value.
    """

    z_mm: float
    frames: int
    centre_x_mm: float
    centre_y_mm: float
    diameter_mm: float
    roundness_lsci_mm: float
    roundness_mm: float


@dataclass(frozen=True)
class FormResult:
    """A part's form: summary and bands.

    ``diameter_mm`` is the mean of the bands' LSCI diameters,
    ``roundness_mm`` the largest MZCI roundness of a band, ``height_mm``
    the extent in z of the bins with data (from the lowest bin's centre
    minus half a bin to the highest's plus half: a whole number of bins;
    ``inspect_part`` reports ``profile_height_mm`` instead). NaN where
    unmeasured.
    """

    diameter_mm: float
    height_mm: float
    roundness_mm: float
    z_min_mm: float
    z_max_mm: float
    bands: tuple[BandForm, ...]


def lsci(theta_rad: np.ndarray, r_mm: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle of a polar profile (ISO 12181 LSCI).

    Parameters
    ----------
    theta_rad:
        (n,) angles (rad).
    r_mm:
        (n,) radii (mm).

    Returns
    -------
    tuple of float
        Centre x, centre y and radius (mm).
    """
    x, y = r_mm * np.cos(theta_rad), r_mm * np.sin(theta_rad)
    # algebraic (Kasa) start, then the geometric fit
    A = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r0 = np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
    fit = least_squares(lambda p: np.hypot(x - p[0], y - p[1]) - p[2], [cx, cy, r0],
                        xtol=1e-12, ftol=1e-12)
    return float(fit.x[0]), float(fit.x[1]), float(fit.x[2])


def mzci_roundness(theta_rad: np.ndarray, r_mm: np.ndarray) -> tuple[float, float, float]:
    """Minimum-zone roundness of a polar profile (mm), by linear programming.

    Minimises ``u - l`` subject to ``l <= r_i - a cos theta_i - b sin
    theta_i <= u``: the limacon approximation, accurate when the centre
    offset ``(a, b)`` is small against the radius (profile centred first,
    e.g. on its LSCI).

    Parameters
    ----------
    theta_rad:
        (n,) angles (rad).
    r_mm:
        (n,) radii (mm) about a nearby centre.

    Returns
    -------
    tuple of float
        Roundness (mm) and the centre shift ``(a, b)`` (mm).
    """
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    n = r_mm.size
    r0 = float(np.mean(r_mm))
    rr = r_mm - r0  # conditioning
    # variables: a, b, u, l ; minimise u - l
    cost = np.array([0.0, 0.0, 1.0, -1.0])
    # rr - a c - b s <= u  ->  -a c - b s - u <= -rr
    upper = np.column_stack([-c, -s, -np.ones(n), np.zeros(n)])
    # rr - a c - b s >= l  ->   a c + b s + l <= rr
    lower = np.column_stack([c, s, np.zeros(n), np.ones(n)])
    res = linprog(cost, A_ub=np.vstack([upper, lower]), b_ub=np.concatenate([-rr, rr]),
                  bounds=[(None, None)] * 4, method="highs")
    if not res.success:
        raise RuntimeError(f"minimum-zone fit failed: {res.message}")
    return float(res.x[2] - res.x[3]), float(res.x[0]), float(res.x[1])


def gaussian_upr_filter(r_mm: np.ndarray, cutoff_upr: float) -> np.ndarray:
    """The ISO 12181-2 / ISO 16610-21 Gaussian filter of a closed profile
    sampled evenly over one turn: transmission ``exp(-pi (alpha f / fc)^2)``
    at ``f`` undulations per revolution, ``alpha = sqrt(ln 2 / pi)`` (half
    the amplitude passes at the cutoff ``fc``)."""
    r = np.asarray(r_mm, dtype=np.float64)
    if cutoff_upr <= 0 or r.size < 4:
        return r.copy()
    f = np.fft.rfftfreq(r.size, d=1.0 / r.size)  # undulations per revolution
    alpha = np.sqrt(np.log(2.0) / np.pi)
    h = np.exp(-np.pi * (alpha * f / cutoff_upr) ** 2)
    return np.fft.irfft(np.fft.rfft(r) * h, n=r.size)


def _filtered_turn(r: np.ndarray, ok: np.ndarray, cutoff_upr: float) -> np.ndarray | None:
    """A band's radius per frame (``r``, NaN where ``~ok``) filtered over the
    turn, short gaps (holes, held rows) bridged by linear interpolation along
    the circle first; None if too little of the turn has data."""
    n = r.size
    if cutoff_upr <= 0 or ok.sum() < max(8, 0.8 * n):
        return None
    idx = np.flatnonzero(ok)
    ext = np.concatenate([idx - n, idx, idx + n])
    filled = np.interp(np.arange(n), ext, np.tile(r[idx], 3))
    return gaussian_upr_filter(filled, cutoff_upr)


def _near_circle(theta_rad: np.ndarray, r_mm: np.ndarray, gross_mm: float) -> np.ndarray:
    """Which points lie within ``gross_mm`` of their least-squares circle."""
    cx, cy, R = lsci(theta_rad, r_mm)
    x, y = r_mm * np.cos(theta_rad) - cx, r_mm * np.sin(theta_rad) - cy
    return np.abs(np.hypot(x, y) - R) <= gross_mm


def band_form(theta_rad: np.ndarray, r_mm: np.ndarray, z_mm: float,
              gross_mm: float = float("inf")) -> BandForm:
    """LSCI and MZCI of one band's profile.

    Parameters
    ----------
    theta_rad:
        (n,) angles (rad) of frames with data.
    r_mm:
        (n,) radii (mm).
    z_mm:
        The band's centre (mm), recorded.
    gross_mm:
        Points farther than this from a first least-squares circle are left
        out (``FormParams.gross_mm``).
    """
    if np.isfinite(gross_mm):
        keep = _near_circle(theta_rad, r_mm, gross_mm)
        if 3 <= keep.sum() < keep.size:
            theta_rad, r_mm = theta_rad[keep], r_mm[keep]
    cx, cy, R = lsci(theta_rad, r_mm)
    x, y = r_mm * np.cos(theta_rad) - cx, r_mm * np.sin(theta_rad) - cy
    rho, phi = np.hypot(x, y), np.arctan2(y, x)
    dev = rho - R
    mz, _, _ = mzci_roundness(phi, rho)
    return BandForm(z_mm=float(z_mm), frames=int(r_mm.size), centre_x_mm=cx, centre_y_mm=cy,
                    diameter_mm=2.0 * R, roundness_lsci_mm=float(dev.max() - dev.min()),
                    roundness_mm=min(mz, float(dev.max() - dev.min())))


def measure_form(radius: np.ndarray, angle_deg: np.ndarray, z_mm: np.ndarray,
                 params: FormParams = FormParams()) -> FormResult:
    """Diameter, roundness and height of a part from its radius map.

    Parameters
    ----------
    radius:
        (frames, n_z) radius from the part's axis (mm), NaN where no data.
    angle_deg:
        (frames,) part-frame angles (deg).
    z_mm:
        (n_z,) bin centres (mm), increasing.
    params:
        Bands and coverage.

    Returns
    -------
    FormResult
        Summary and per-band results; bands with too few frames are left out.
    """
    radius = np.asarray(radius, dtype=np.float64)
    angle_deg = np.asarray(angle_deg, dtype=np.float64)
    z_mm = np.asarray(z_mm, dtype=np.float64)
    if radius.ndim != 2 or radius.shape != (angle_deg.size, z_mm.size):
        raise ValueError(f"radius has shape {radius.shape}, expected "
                         f"({angle_deg.size}, {z_mm.size}) from angle_deg and z_mm")
    valid = np.isfinite(radius)
    rows = np.nonzero(valid.mean(axis=0) >= params.min_row_coverage)[0]
    nan = float("nan")
    if rows.size == 0:
        return FormResult(nan, nan, nan, nan, nan, ())
    dz = float(np.median(np.diff(z_mm))) if z_mm.size > 1 else 0.0
    z_lo, z_hi = float(z_mm[rows[0]]), float(z_mm[rows[-1]])
    height = z_hi - z_lo + abs(dz)
    centres = params.band_z_mm
    if not centres:
        inner_lo = z_lo + params.band_width_mm / 2
        inner_hi = z_hi - params.band_width_mm / 2
        centres = tuple(np.linspace(inner_lo, inner_hi, params.n_bands)) \
            if inner_hi > inner_lo else ((z_lo + z_hi) / 2,)
    bands = []
    theta_all = np.deg2rad(angle_deg)
    # The filter needs the turn on its regular grid: a full map of one
    # angle bin per frame (not a partial scan).
    full_turn = angle_deg.size >= 8 and np.isclose(
        (angle_deg[-1] - angle_deg[0]) * angle_deg.size / (angle_deg.size - 1), 360.0,
        atol=1e-6 * 360.0)
    filtered = full_turn and params.filter_upr > 0
    for zc in centres:
        cols = np.abs(z_mm - zc) <= params.band_width_mm / 2 + 1e-9
        if not cols.any():
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # frames without data
            r = np.nanmean(radius[:, cols], axis=1)
        ok = np.isfinite(r)
        if ok.sum() < params.min_frames:
            continue
        if filtered:
            if np.isfinite(params.gross_mm):
                # Stray points out before the filter, which would smear them.
                ok[ok] = _near_circle(theta_all[ok], r[ok], params.gross_mm)
            smooth = _filtered_turn(r, ok, params.filter_upr)
            if smooth is not None:
                r = np.where(ok, smooth, np.nan)  # measured where there was data
        bands.append(band_form(theta_all[ok], r[ok], zc, params.gross_mm))
    if not bands:
        return FormResult(nan, height, nan, z_lo, z_hi, ())
    return FormResult(diameter_mm=float(np.mean([b.diameter_mm for b in bands])),
                      height_mm=height,
                      roundness_mm=float(max(b.roundness_mm for b in bands)),
                      z_min_mm=z_lo, z_max_mm=z_hi, bands=tuple(bands))


@njit(cache=True, nogil=True)
def _frame_extremes(z, ids, top, bottom):
    # Each profile's highest and lowest finite point, in one pass.
    for i in range(z.shape[0]):
        v = z[i]
        if np.isfinite(v):
            k = ids[i]
            if v > top[k]:
                top[k] = v
            if v < bottom[k]:
                bottom[k] = v


def profile_height_mm(z_mm: np.ndarray, frame_ids: np.ndarray, row_mm: float,
                      min_frames: int = 8) -> float:
    """A part's height from its profiles (mm), not from its map's bins.

    Per profile the highest and the lowest point; the height is the median
    of the highest minus the median of the lowest, plus one row spacing:
    each end's outermost row lies on average half a row inside the part's
    edge. Measured on the map's bins instead, the height is a whole number
    of bins (0.8 mm at the demo's sampling) that registration to the same
    golden makes identical for every part.

    Parameters
    ----------
    z_mm:
        (n,) heights of the part's points in the golden's frame (mm).
    frame_ids:
        (n,) the profile each point belongs to.
    row_mm:
        The profiles' row spacing along z (mm).
    min_frames:
        Fewest profiles with points for a height (NaN otherwise).
    """
    z = np.ascontiguousarray(z_mm, np.float64)
    ids = np.ascontiguousarray(frame_ids, np.int64)
    if z.size == 0:
        return float("nan")
    n = int(ids.max()) + 1
    top = np.full(n, -np.inf)
    bottom = np.full(n, np.inf)
    _frame_extremes(z, ids, top, bottom)
    has = np.isfinite(top)
    if not has.any():
        return float("nan")
    if has.sum() < min_frames or not np.isfinite(row_mm):
        return float("nan")
    return float(np.median(top[has]) - np.median(bottom[has]) + row_mm)
