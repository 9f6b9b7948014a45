"""Pass or fail of a part against its product spec, with the reasons.

Takes the measurements (mm) and the defects and hole rows as plain objects
with the fields of the ``defects`` and ``holes`` tables (``kind``,
``depth_mm``, ``length_mm``, ``width_mm``; ``status`` and optionally
``diameter_ok``), so it depends on no detector.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from schemas.product import ProductSpec


#: A characteristic is judged only if the measurement's own spread (3 sigma)
#: is within its tolerance: a gauge that cannot resolve the tolerance
#: cannot tell good parts from bad ones (measurement system analysis).
CAPABLE_SIGMAS = 3.0
#: Fewest holes whose spread says whether the diameters can be judged.
MIN_HOLES_FOR_SPREAD = 5


@dataclass(frozen=True)
class Verdict:
    """``verdict`` is ``"pass"`` or ``"fail"``; ``reasons`` says why it
    failed; ``notes`` what was not judged and why."""

    verdict: str
    reasons: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return self.verdict == "pass"


def diameter_spread_mm(deviations_mm: Iterable[float]) -> float:
    """Robust sigma (1.4826 MAD) of the holes' diameter deviations from
    their nominal (mm): on a pattern of equal holes, mostly the measurement's
    own spread. NaN with fewer than ``MIN_HOLES_FOR_SPREAD``."""
    d = np.asarray([v for v in deviations_mm if math.isfinite(v)], dtype=np.float64)
    if d.size < MIN_HOLES_FOR_SPREAD:
        return float("nan")
    return 1.4826 * float(np.median(np.abs(d - np.median(d))))


def judge(spec: ProductSpec, diameter_mm: float, height_mm: float, roundness_mm: float,
          defects: Iterable[Any] = (), holes: Iterable[Any] = (),
          hole_spread_mm: float = float("nan"), sampling_note: str = "",
          partial_turn_deg: float | None = None) -> Verdict:
    """Judge a part.

    Parameters
    ----------
    spec:
        The product's limits.
    diameter_mm, height_mm, roundness_mm:
        The part's form (mm); NaN (unmeasured) fails.
    defects:
        Its defects (``kind``, signed ``depth_mm``, ``length_mm``, ``width_mm``).
    holes:
        Its hole rows (``status`` ok|missing|extra, optional ``diameter_ok``).
    hole_spread_mm:
        ``diameter_spread_mm`` of the part's holes: where 3 of it exceed the
        diameter tolerance, hole diameters are not judged (a note says so).
    sampling_note:
        Added to that note (e.g. the map's sampling steps).
    partial_turn_deg:
        The sector a partial scan covered (deg), None for a full turn: form
        needs the whole turn, so it is not judged (a note says so).

    Returns
    -------
    Verdict
        ``"fail"`` with one reason per broken limit, else ``"pass"``.
    """
    reasons: list[str] = []
    notes: list[str] = []
    if partial_turn_deg is not None:
        notes.append(f"diameter, height, roundness not measured: partial turn "
                     f"({partial_turn_deg:.0f} deg)")
    else:
        for what, value, limit in (("diameter", diameter_mm, spec.diameter),
                                   ("height", height_mm, spec.height)):
            if not limit.holds(value):
                reasons.append(f"{what} {value:.3f} mm outside {limit.nominal_mm:g} "
                               f"± {limit.tolerance_mm:g} mm")
        if not (math.isfinite(roundness_mm) and roundness_mm <= spec.roundness_max_mm):
            reasons.append(f"roundness {roundness_mm:.4f} mm over {spec.roundness_max_mm:g} mm")
    for i, d in enumerate(defects):
        rule = spec.defects.get(d.kind)
        if rule is None:
            reasons.append(f"defect {i}: unknown kind {d.kind!r}")
            continue
        if d.length_mm < rule.min_length_mm or d.width_mm < rule.min_width_mm:
            continue
        if abs(d.depth_mm) > rule.max_depth_mm:
            reasons.append(f"{d.kind} {i}: depth {d.depth_mm:+.4f} mm over "
                           f"{rule.max_depth_mm:g} mm ({d.length_mm:.1f} x {d.width_mm:.1f} mm)")
    holes = list(holes)
    missing = sum(h.status == "missing" for h in holes)
    extra = sum(h.status == "extra" for h in holes)
    if missing > spec.holes.max_missing:
        reasons.append(f"{missing} holes missing (at most {spec.holes.max_missing})")
    if extra > spec.holes.max_extra:
        reasons.append(f"{extra} extra holes (at most {spec.holes.max_extra})")
    tol = spec.holes.diameter_tol_mm
    if not spec.holes.judge_diameter:
        notes.append("hole diameters not judged: the product spec leaves them out")
    elif math.isfinite(hole_spread_mm) and CAPABLE_SIGMAS * hole_spread_mm > tol:
        notes.append(f"hole diameters not judged: their measured spread (3 sigma "
                     f"{CAPABLE_SIGMAS * hole_spread_mm:.2f} mm) exceeds the {tol:g} mm "
                     f"tolerance{sampling_note}")
    else:
        wrong = sum(h.status == "ok" and not getattr(h, "diameter_ok", True) for h in holes)
        if wrong:
            reasons.append(f"{wrong} holes off their diameter by more than {tol:g} mm")
    return Verdict("fail" if reasons else "pass", tuple(reasons), tuple(notes))
