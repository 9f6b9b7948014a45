"""Planning a simulated lot: which drum each part is, deterministic by seed."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from stages.render.drum import Defect, DrumSpec
from stages.render.rig import Ambient


@dataclass(frozen=True)
class PartPlan:
    part_id: str
    drum: DrumSpec
    ambient: Ambient
    seed: int
    golden: bool = False


@dataclass(frozen=True)
class DefectRates:
    """How a simulated lot's parts go wrong (per part, expected counts)."""

    dents: float = 0.6
    bumps: float = 0.3
    scratches: float = 0.3
    dent_depth_mm: tuple[float, float] = (-0.12, -0.03)
    bump_height_mm: tuple[float, float] = (0.07, 0.2)
    size_mm: tuple[float, float] = (8.0, 16.0)
    scratch_depth_mm: tuple[float, float] = (-0.06, -0.03)
    scratch_length_mm: tuple[float, float] = (15.0, 35.0)
    scratch_width_mm: float = 0.3
    #: Scratches turn up to this far from circumferential (deg).
    scratch_turn_deg: float = 20.0


def random_defects(rng: np.random.Generator, drum: DrumSpec,
                   rates: DefectRates) -> tuple[Defect, ...]:
    """Draw defects on the drum body (below the flange, away from the ends)."""
    z_lo = 15.0
    z_hi = drum.height_mm - drum.flange_height_mm - 15.0
    out = []
    for kind, rate in (("dent", rates.dents), ("bump", rates.bumps),
                       ("scratch", rates.scratches)):
        for _ in range(rng.poisson(rate)):
            angle = float(rng.uniform(0, 360))
            z = float(rng.uniform(z_lo, z_hi))
            if kind == "scratch":
                out.append(Defect("scratch", angle, z, float(rng.uniform(*rates.scratch_depth_mm)),
                                  float(rng.uniform(*rates.scratch_length_mm)),
                                  rates.scratch_width_mm,
                                  float(rng.uniform(-rates.scratch_turn_deg,
                                                    rates.scratch_turn_deg))))
            else:
                depth = rates.dent_depth_mm if kind == "dent" else rates.bump_height_mm
                size = float(rng.uniform(*rates.size_mm))
                out.append(Defect(kind, angle, z, float(rng.uniform(*depth)), size,
                                  size * float(rng.uniform(0.7, 1.0))))
    return tuple(out)


def plan_lot(parts: int, seed: int, drum: DrumSpec, ambient: Ambient,
             rates: DefectRates | None = None, golden: bool = True,
             prefix: str = "D") -> list[PartPlan]:
    """A lot of ``parts`` drums, plus (``golden``) one defect-free golden part.

    Each part gets its own seed, a small random placement on the table
    (shift up to 0.2 mm, tilt up to 0.02 deg) and its drawn defects.
    """
    rates = rates or DefectRates()
    rng = np.random.default_rng([seed, 101])
    plans = []
    if golden:
        plans.append(PartPlan(f"G-{seed:06d}", drum, ambient, int(rng.integers(2**31)), True))
    for i in range(parts):
        part_seed = int(rng.integers(2**31))
        prng = np.random.default_rng(part_seed)
        placement = replace(drum.placement,
                            shift_mm=tuple(float(v) for v in prng.uniform(-0.2, 0.2, 3)),
                            tilt_x_rad=float(np.radians(prng.uniform(-0.02, 0.02))),
                            tilt_y_rad=float(np.radians(prng.uniform(-0.02, 0.02))))
        part = replace(drum, defects=drum.defects + random_defects(prng, drum, rates),
                       placement=placement)
        plans.append(PartPlan(f"{prefix}-{seed:03d}{i:03d}", part, ambient, part_seed))
    return plans
