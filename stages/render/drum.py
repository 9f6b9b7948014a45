"""A washing-machine drum as a surface of revolution with its features.

The drum is described in its own *design frame* (axis +Z, bottom at z = 0);
``Placement`` puts it on the turntable (the part frame of the contract). The
radius ``r(phi, z)`` (mm) is the sum of a base cylinder with a flange step at
the top, an optional oval, a staggered pattern of embossed dimples, drain
holes at the centres of some dimples (no surface there) and injected defects.
Every function is vectorised over arrays of angles (rad) and heights (mm).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

DEFECT_KINDS = ("dent", "bump", "scratch")


@dataclass(frozen=True)
class Defect:
    """An injected surface defect, in the design frame.

    ``depth_mm`` is signed (negative into the surface). ``length_mm`` is the
    extent along the circumference (for a scratch, along its direction),
    ``width_mm`` across it (along z for dents and bumps). ``orientation_deg``
    turns a scratch away from circumferential (0) toward axial (90).
    """

    kind: str
    angle_deg: float
    z_mm: float
    depth_mm: float
    length_mm: float
    width_mm: float
    orientation_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in DEFECT_KINDS:
            raise ValueError(f"defect kind must be one of {DEFECT_KINDS}, got {self.kind!r}")
        if self.length_mm <= 0 or self.width_mm <= 0:
            raise ValueError("defect length and width must be positive")


@dataclass(frozen=True)
class Placement:
    """Design frame -> part frame: tilt about X then Y (rad), then shift (mm)."""

    shift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_x_rad: float = 0.0
    tilt_y_rad: float = 0.0

    def rotation(self) -> np.ndarray:
        cx, sx = np.cos(self.tilt_x_rad), np.sin(self.tilt_x_rad)
        cy, sy = np.cos(self.tilt_y_rad), np.sin(self.tilt_y_rad)
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        return ry @ rx

    def to_part(self, q: np.ndarray) -> np.ndarray:
        return q @ self.rotation().T + np.asarray(self.shift_mm)

    def to_design(self, p: np.ndarray) -> np.ndarray:
        return (p - np.asarray(self.shift_mm)) @ self.rotation()


@dataclass(frozen=True)
class DrumSpec:
    """Nominal drum geometry (mm, rad). See the module docstring."""

    radius_mm: float = 247.5
    height_mm: float = 250.0
    flange_height_mm: float = 12.0
    flange_step_mm: float = 8.0
    ovality_mm: float = 0.0
    oval_phase_rad: float = 0.0
    dimple_depth_mm: float = -0.6
    dimple_radius_mm: float = 5.0
    dimple_pitch_mm: float = 16.0
    dimple_rows_z_mm: tuple[float, float] = (20.0, 220.0)
    hole_diameter_mm: float = 5.0
    hole_every_row: int = 3
    hole_every_col: int = 4
    defects: tuple[Defect, ...] = ()
    placement: Placement = field(default_factory=Placement)

    # -- the dimple lattice -------------------------------------------------
    @property
    def n_cols(self) -> int:
        return max(1, int(round(2 * np.pi * self.radius_mm / self.dimple_pitch_mm)))

    @property
    def n_rows(self) -> int:
        z0, z1 = self.dimple_rows_z_mm
        return int(np.floor((z1 - z0) / self.dimple_pitch_mm)) + 1

    def _nearest_dimple(self, phi: np.ndarray, z: np.ndarray):
        """Index (row, col) of the nearest dimple centre and the offsets (mm)
        along the circumference and along z."""
        z0 = self.dimple_rows_z_mm[0]
        dphi = 2 * np.pi / self.n_cols
        # NaN (a ray that misses the part) maps to dimple 0; its result is
        # NaN anyway through ``ds`` and ``dz``.
        row = np.clip(np.nan_to_num(np.rint((z - z0) / self.dimple_pitch_mm)), 0,
                      self.n_rows - 1).astype(int)
        stagger = 0.5 * (row % 2)
        col = np.nan_to_num(np.rint(phi / dphi - stagger)).astype(int) % self.n_cols
        centre_phi = (col + stagger) * dphi
        ds = _wrap(phi - centre_phi) * self.radius_mm
        dz = z - (z0 + row * self.dimple_pitch_mm)
        return row, col, ds, dz

    def holes(self) -> list[dict]:
        """The drain holes: centre angle (deg), height (mm), diameter (mm)."""
        out = []
        dphi = 2 * np.pi / self.n_cols
        for row in range(0, self.n_rows, self.hole_every_row):
            for col in range(0, self.n_cols, self.hole_every_col):
                phi = (col + 0.5 * (row % 2)) * dphi
                out.append({"angle_deg": float(np.degrees(phi)),
                            "z_mm": float(self.dimple_rows_z_mm[0] + row * self.dimple_pitch_mm),
                            "diameter_mm": self.hole_diameter_mm})
        return out

    # -- the surface ----------------------------------------------------------
    def radius(self, phi: np.ndarray, z: np.ndarray, holes: bool = True) -> np.ndarray:
        """Radius (mm) at design-frame angle ``phi`` (rad) and height ``z``
        (mm); NaN in a hole or off the drum unless ``holes`` is False (then the
        surface is continued across them, for finding where a ray would be)."""
        phi = np.asarray(phi, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        r = np.full(np.broadcast(phi, z).shape, self.radius_mm)
        r = r + np.where(z >= self.height_mm - self.flange_height_mm, self.flange_step_mm, 0.0)
        r = r + 0.5 * self.ovality_mm * np.cos(2 * (phi - self.oval_phase_rad))
        row, col, ds, dz = self._nearest_dimple(phi, z)
        rho2 = (ds * ds + dz * dz) / self.dimple_radius_mm ** 2
        r = r + np.where(rho2 < 1, self.dimple_depth_mm * (1 - rho2) ** 2, 0.0)
        for d in self.defects:
            r = r + defect_height(d, phi, z, self.radius_mm)
        is_hole = ((row % self.hole_every_row == 0) & (col % self.hole_every_col == 0)
                   & (rho2 * self.dimple_radius_mm ** 2 < (0.5 * self.hole_diameter_mm) ** 2))
        off = (z < 0) | (z > self.height_mm)
        return np.where((is_hole | off) & holes, np.nan, r)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["defects"] = [asdict(d) for d in self.defects]
        return out

    @classmethod
    def from_dict(cls, obj: dict) -> "DrumSpec":
        obj = dict(obj)
        obj["defects"] = tuple(Defect(**d) for d in obj.get("defects", ()))
        obj["placement"] = Placement(**{k: tuple(v) if k == "shift_mm" else v
                                        for k, v in obj.get("placement", {}).items()})
        obj["dimple_rows_z_mm"] = tuple(obj.get("dimple_rows_z_mm", (20.0, 220.0)))
        return cls(**obj)


def defect_height(d: Defect, phi: np.ndarray, z: np.ndarray, radius_mm: float) -> np.ndarray:
    """Signed radial height (mm) of one defect at (phi rad, z mm).

    Dents and bumps are smooth elliptical caps ``depth (1 - rho^2)^2``;
    a scratch is a groove of parabolic cross-section with rounded ends.
    """
    ds = _wrap(phi - np.radians(d.angle_deg)) * radius_mm
    dz = z - d.z_mm
    if d.kind == "scratch":
        a = np.radians(d.orientation_deg)
        along = ds * np.cos(a) + dz * np.sin(a)
        across = -ds * np.sin(a) + dz * np.cos(a)
        u = np.abs(across) / (0.5 * d.width_mm)
        half = 0.5 * d.length_mm
        end = np.clip((half - np.abs(along)) / max(d.width_mm, 1e-9), 0.0, 1.0)
        return np.where(u < 1, d.depth_mm * (1 - u * u) * end, 0.0)
    rho2 = (ds / (0.5 * d.length_mm)) ** 2 + (dz / (0.5 * d.width_mm)) ** 2
    return np.where(rho2 < 1, d.depth_mm * (1 - rho2) ** 2, 0.0)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def surface_radius_part(spec: DrumSpec, points_part: np.ndarray) -> np.ndarray:
    """Radial deviation helper for truth: given points in the part frame
    (..., 3), return the drum's radius (mm) at each point's design-frame
    angle and height, NaN in holes."""
    q = spec.placement.to_design(points_part)
    return spec.radius(np.arctan2(q[..., 1], q[..., 0]), q[..., 2])
