"""Rendering one stereo pair of the simulated rig.

The laser sheet contains the turntable axis and the midpoint of the two
camera centres (the projector sits between the cameras, so its own specular
reflection returns to the projector and into neither camera). Frame k sees
the drum turned by theta_k and, optionally, shaken by a small translation.

Images are formed as: ambient steel (a soft-edged drum region with a static
brushed texture), camera-fixed highlights (the reflections of room lights,
which stay put while a body of revolution turns), the laser line integrated
over each pixel's area (4 sub-rows per row, the Gaussian integrated exactly
across columns), then shot and read noise and quantisation.

Ground truth per image row: the laser centre (px, stored-image columns) where
the whole row is covered by the line, the special cases that touch the row,
and for the left camera the true 3D point in the turntable frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.special import ndtr

from schemas.calibration import Camera, StereoCalibration, Turntable
from stages.camera import project
from stages.geometry import rot_z, turntable_frame, world_to_camera
from stages.render.drum import DrumSpec

# Special-case flags per row (thesis chapter 4), a bit each.
CASE_BESIDE = 1      # (1) a highlight beside the line
CASE_MERGED = 2      # (2) a highlight merged with the line in this camera
CASE_HOLE = 4        # (3) a hole: no line
CASE_JUMP = 8        # (4) a height jump
CASE_BROAD = 16      # (5) a broad brighter highlight beside a sharp peak
CASE_DOUBLE = 32     # (6) a diffused line with two close peaks
CASE_PSEUDO = 64     # a faint secondary (pseudo) stripe
CASE_DIM = 128       # low contrast: the line nearly merges with the background
CASE_NAMES = {CASE_BESIDE: "beside", CASE_MERGED: "merged", CASE_HOLE: "hole",
              CASE_JUMP: "jump", CASE_BROAD: "broad", CASE_DOUBLE: "double",
              CASE_PSEUDO: "pseudo", CASE_DIM: "dim"}

_SUBROWS = np.array([-0.375, -0.125, 0.125, 0.375])
#: The thesis camera's focal length in px; highlight sizes scale from it.
THESIS_FOCAL_PX = 16.0 / 3.45e-3


@dataclass(frozen=True)
class RigSpec:
    """A simulated rig. Lengths in mm, angles in degrees, sizes in px."""

    name: str
    image_size: tuple[int, int]          # full sensor (width, height)
    focal_px: float
    dist: tuple[float, ...] = (-0.08, 0.1, 0.0, 0.0, 0.0)
    baseline_mm: float = 130.0
    axis_distance_mm: float = 697.5      # camera midpoint to turntable axis
    table_below_mm: float = 135.0        # table-top below the cameras
    right_rotation_deg: tuple[float, float, float] = (0.15, -0.4, 0.1)
    principal_offset_px: tuple[float, float] = (3.0, -2.0)
    window_width_px: int = 480           # 0: store the full sensor width
    pulses_per_rev: int = 2500
    frames: int = 2500
    bit_depth: int = 8
    blur_px: float = 0.5                 # optics blur, 1 sigma
    laser_fwhm_mm: float = 0.3


@dataclass(frozen=True)
class Highlight:
    """A camera-fixed highlight: a Gaussian stripe along the columns.

    ``offset_px`` is from the nominal laser column and ``sigma_px`` its
    width, both at the thesis camera's scale; ``rows`` the band of rows as
    fractions of the image height; ``peak`` in grey levels (8-bit scale).
    """

    camera: str
    case: int
    offset_px: float
    sigma_px: float
    peak: float
    rows: tuple[float, float]
    #: Each end ramps up over this fraction of the image height (a tapered
    #: end); 0 keeps the soft 5-row edge of the thesis layout.
    taper: float = 0.0


@dataclass(frozen=True)
class LineShape:
    """The laser line's amplitude and width along the rows of one camera:
    knot values spread evenly over the image height and interpolated
    linearly between them (factors on ``Ambient.laser_peak`` and on the
    optical line width)."""

    camera: str
    gain: tuple[float, ...] = ()
    width: tuple[float, ...] = ()


@dataclass(frozen=True)
class LineEffect:
    """A change of the laser line itself over a band of rows in one camera:
    ``double`` splits it into two peaks ``param`` px apart (thesis scale),
    ``pseudo`` adds a faint copy ``param`` px away, ``dim`` scales it."""

    camera: str
    kind: str
    rows: tuple[float, float]
    param: float
    gain: float = 1.0


def thesis_highlights() -> tuple[tuple[Highlight, ...], tuple[LineEffect, ...]]:
    """The default ambient layout: every special case of the thesis, each in
    its own band of rows, so that each can be measured."""
    highlights = (
        Highlight("left", CASE_BESIDE, 32.0, 3.0, 255.0, (0.20, 0.26)),
        Highlight("right", CASE_BESIDE, -40.0, 4.0, 240.0, (0.27, 0.31)),
        Highlight("right", CASE_MERGED, 0.0, 6.0, 235.0, (0.36, 0.40)),
        Highlight("left", CASE_BROAD, 14.0, 14.0, 215.0, (0.55, 0.61)),
    )
    effects = (
        LineEffect("right", "pseudo", (0.45, 0.51), -45.0, 0.3),
        LineEffect("left", "double", (0.69, 0.74), 3.0, 1.0),
        LineEffect("right", "dim", (0.80, 0.83), 0.0, 0.3),
    )
    return highlights, effects


def varied_highlights(seed: int) -> tuple[tuple[Highlight, ...], tuple[LineEffect, ...]]:
    """The thesis layout with every band moved (up to 8 % of the image
    height), each highlight's offset, width and brightness changed and its
    side possibly swapped: the same special cases in places and shapes a
    model trained on the default layout has not seen."""
    rng = np.random.default_rng([seed, 77])
    highlights, effects = thesis_highlights()

    def move(rows: tuple[float, float]) -> tuple[float, float]:
        d = float(rng.uniform(-0.08, 0.08))
        return (min(max(rows[0] + d, 0.02), 0.9), min(max(rows[1] + d, 0.06), 0.95))

    hs = tuple(replace(h, rows=move(h.rows),
                       offset_px=h.offset_px * float(rng.uniform(0.7, 1.3))
                       * (1.0 if h.case != CASE_BESIDE or rng.random() < 0.5 else -1.0),
                       sigma_px=h.sigma_px * float(rng.uniform(0.8, 1.25)),
                       peak=min(255.0, h.peak * float(rng.uniform(0.9, 1.05))))
               for h in highlights)
    es = tuple(replace(e, rows=move(e.rows), param=e.param * float(rng.uniform(0.8, 1.2)))
               for e in effects)
    return hs, es


#: The ranges of a random layout (``random_layout``), fixed before any
#: detector was run on one: per camera, sizes at the thesis camera's scale
#: (px) and extents in rows of the thesis sensor's 3008.
RANDOM_RANGES = {
    "highlights": (0, 6),            # per camera
    "offset_px": (-40.0, 40.0),      # from the nominal line column
    "merged_share": 0.25,            # of highlights drawn within +-4 px of the line
    "fwhm_px": (2.0, 60.0),          # log-uniform
    "peak_ratio": (0.2, 3.0),        # of the line's peak (above ~1.6 saturates)
    "extent_rows": (20.0, 1200.0),   # log-uniform
    "tapered_share": 0.5,            # ends ramped over 10-50 % of the extent, else abrupt
    "glints": (0, 10),               # per camera
    "glint_rows": (1.0, 6.0),
    "glint_fwhm_px": (1.0, 4.0),
    "glint_peak_ratio": (0.5, 3.0),
    "line_gain": (0.2, 1.0),         # knots along the line
    "line_width": (0.5, 1.5),
    "knots": 12,
    "double_share": 0.5,             # cameras with a diffused double band
    "double_rows": (0.02, 0.15),     # of the image height
    "double_split_px": (2.0, 4.0),
    "pseudo_share": 0.3,
    "pseudo_offset_px": (-45.0, 45.0),
    "pseudo_gain": (0.1, 0.4),
    "read_noise": (0.8, 2.5),
    "steel_grey": (20.0, 45.0),
}


def random_layout(seed: int) -> dict:
    """A random ambient layout (``RANDOM_RANGES``): highlights anywhere
    along the line, merged or beside it, narrow or broad, dim or saturating,
    short or long with tapered or abrupt ends; glints; the line's amplitude
    and width varying along its length; a double band anywhere. Returns the
    fields of :class:`Ambient` it sets (``Ambient.random`` builds one)."""
    R = RANDOM_RANGES
    rng = np.random.default_rng([seed, 1515])
    full = 3008.0
    highlights: list[Highlight] = []
    effects: list[LineEffect] = []
    shapes: list[LineShape] = []
    laser_peak = 150.0

    def loguni(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    def band(extent: float) -> tuple[float, float]:
        start = float(rng.uniform(-extent / 2, 1.0 - extent / 2))
        return (start, start + extent)

    for camera in ("left", "right"):
        for _ in range(int(rng.integers(R["highlights"][0], R["highlights"][1] + 1))):
            merged = rng.random() < R["merged_share"]
            offset = float(rng.uniform(-4.0, 4.0) if merged else rng.uniform(*R["offset_px"]))
            fwhm = loguni(*R["fwhm_px"])
            peak = laser_peak * float(rng.uniform(*R["peak_ratio"]))
            extent = loguni(*R["extent_rows"]) / full
            taper = float(rng.uniform(0.1, 0.5)) * extent if rng.random() < R["tapered_share"] \
                else 0.5 / full
            case = CASE_MERGED if abs(offset) < 0.5 * fwhm + 4.0 else \
                (CASE_BROAD if fwhm > 8.0 else CASE_BESIDE)
            highlights.append(Highlight(camera, case, offset, fwhm / 2.3548, peak, band(extent),
                                        taper))
        for _ in range(int(rng.integers(R["glints"][0], R["glints"][1] + 1))):
            extent = float(rng.uniform(*R["glint_rows"])) / full
            fwhm = float(rng.uniform(*R["glint_fwhm_px"]))
            offset = float(rng.uniform(*R["offset_px"]))
            highlights.append(Highlight(camera, CASE_BESIDE, offset, fwhm / 2.3548,
                                        laser_peak * float(rng.uniform(*R["glint_peak_ratio"])),
                                        band(extent), 0.5 / full))
        shapes.append(LineShape(camera,
                                tuple(float(g) for g in rng.uniform(*R["line_gain"], R["knots"])),
                                tuple(float(w) for w in rng.uniform(*R["line_width"], R["knots"]))))
        if rng.random() < R["double_share"]:
            effects.append(LineEffect(camera, "double", band(float(rng.uniform(*R["double_rows"]))),
                                      float(rng.uniform(*R["double_split_px"]))))
        if rng.random() < R["pseudo_share"]:
            effects.append(LineEffect(camera, "pseudo", band(loguni(*R["extent_rows"]) / full),
                                      float(rng.uniform(*R["pseudo_offset_px"])),
                                      float(rng.uniform(*R["pseudo_gain"]))))
    return {"highlights": tuple(highlights), "effects": tuple(effects), "shapes": tuple(shapes),
            "laser_peak": laser_peak, "laser_variation": 0.0,
            "read_noise": float(rng.uniform(*R["read_noise"])),
            "steel_grey": float(rng.uniform(*R["steel_grey"]))}


@dataclass(frozen=True)
class Ambient:
    """Ambient light, noise and vibration for a scan."""

    highlights: tuple[Highlight, ...] = ()
    effects: tuple[LineEffect, ...] = ()
    shapes: tuple[LineShape, ...] = ()
    steel_grey: float = 32.0
    texture_grey: float = 6.0
    background_grey: float = 6.0
    laser_peak: float = 150.0
    laser_variation: float = 0.15
    read_noise: float = 1.2
    shot_gain: float = 0.04
    vibration_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # 1 sigma per axis

    @classmethod
    def thesis(cls, **kw) -> "Ambient":
        h, e = thesis_highlights()
        return cls(highlights=h, effects=e, **kw)

    @classmethod
    def clean(cls, **kw) -> "Ambient":
        return cls(**kw)

    @classmethod
    def random(cls, layout_seed: int, **kw) -> "Ambient":
        """A random layout (:func:`random_layout`); ``kw`` overrides fields."""
        return cls(**{**random_layout(layout_seed), **kw})


def rig_calibration(rig: RigSpec) -> StereoCalibration:
    """The rig's true calibration (``stereolaser.calibration/1``)."""
    w, h = rig.image_size
    k = np.array([[rig.focal_px, 0, (w - 1) / 2 + rig.principal_offset_px[0]],
                  [0, rig.focal_px, (h - 1) / 2 + rig.principal_offset_px[1]],
                  [0, 0, 1.0]])
    kr = k.copy()
    kr[0, 2] -= 2 * rig.principal_offset_px[0]
    rx, ry, rz = np.radians(rig.right_rotation_deg)
    rot = _rotation_xyz(rx, ry, rz)
    centre_right = np.array([rig.baseline_mm, 0.0, 0.0])
    return StereoCalibration(
        image_size=(w, h),
        left=Camera(k, np.asarray(rig.dist, float)),
        right=Camera(kr, np.asarray(rig.dist, float)),
        R=rot, T=-rot @ centre_right,
        turntable=Turntable(
            origin=np.array([rig.baseline_mm / 2, rig.table_below_mm, rig.axis_distance_mm]),
            axis=np.array([0.0, -1.0, 0.0])),
        reprojection_error_px=0.0,
    )


def _rotation_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return mz @ my @ mx


@dataclass
class Renderer:
    """Everything about a scan that does not change from frame to frame.

    Build it once per scan with :func:`make_renderer`; ``render(k)`` is then
    a pure function of the frame index (its noise is seeded by ``seed, k``).
    """

    rig: RigSpec
    drum: DrumSpec
    ambient: Ambient
    calib: StereoCalibration
    seed: int
    windows: dict[str, tuple[int, int]]
    shape: tuple[int, int]                     # stored image (rows, cols)
    vibration: np.ndarray                      # (frames, 3) mm, turntable frame
    _static: dict[str, np.ndarray] = field(default_factory=dict)
    _texture: dict[str, np.ndarray] = field(default_factory=dict)

    # -- geometry -------------------------------------------------------------
    def _cam(self, camera: str):
        r_cw, t_cw = turntable_frame(self.calib)
        cam = self.calib.left if camera == "left" else self.calib.right
        if camera == "right":
            r_cw, t_cw = self.calib.R @ r_cw, self.calib.R @ t_cw + self.calib.T
        return cam, r_cw, t_cw

    def project_world(self, camera: str, points: np.ndarray) -> np.ndarray:
        """Turntable-frame points (mm) -> stored-image pixels (px)."""
        cam, r_cw, t_cw = self._cam(camera)
        uv = project(world_to_camera(points, r_cw, t_cw), cam.K, cam.dist)
        return uv - np.asarray(self.windows[camera], float)

    def laser_curve(self, k: int, step_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 3) in the turntable frame where the laser sheet meets the
        drum at frame k, sampled every ``step_mm`` of height, and whether each
        is on the surface (False in holes and off the drum)."""
        theta = 2 * np.pi * k / self.rig.pulses_per_rev
        top = self.drum.height_mm + abs(self.drum.placement.shift_mm[2]) + 2.0
        z = np.arange(-1.0, top, step_mm)
        rho = np.full_like(z, self.drum.radius_mm)
        back = rot_z(-theta)
        vib = self.vibration[k]
        for _ in range(8):
            p = np.stack([rho, np.zeros_like(z), z], axis=-1)
            q = self.drum.placement.to_design((p - vib) @ back.T)
            r = self.drum.radius(np.arctan2(q[:, 1], q[:, 0]), q[:, 2], holes=False)
            rho = rho + (r - np.hypot(q[:, 0], q[:, 1]))
        on = np.isfinite(self.drum.radius(np.arctan2(q[:, 1], q[:, 0]), q[:, 2]))
        return np.stack([rho, np.zeros_like(z), z], axis=-1), on

    # -- images ---------------------------------------------------------------
    def _ambient(self, camera: str, k: int) -> np.ndarray:
        rows, cols = self.shape
        theta = 2 * np.pi * k / self.rig.pulses_per_rev
        # The drum's top rim and its foot, seen near the laser sheet.
        # Rim points facing the cameras: the part is turned by theta.
        phi = np.linspace(-0.6, 0.6, 241) - theta
        edges = []
        for zz, rr in ((self.drum.height_mm, self.drum.radius_mm + self.drum.flange_step_mm),
                       (0.0, self.drum.radius_mm)):
            ring = np.stack([rr * np.cos(phi), rr * np.sin(phi), np.full_like(phi, zz)], -1)
            ring = self.drum.placement.to_part(ring) @ rot_z(theta).T + self.vibration[k]
            uv = self.project_world(camera, ring)
            order = np.argsort(uv[:, 0])
            edges.append(np.interp(np.arange(cols), uv[order, 0], uv[order, 1]))
        v = np.arange(rows)[:, None]
        cover = np.clip(v - edges[0][None, :] + 0.5, 0, 1) * np.clip(edges[1][None, :] - v + 0.5, 0, 1)
        a = self.ambient
        steel = a.steel_grey + a.texture_grey * self._texture[camera]
        return a.background_grey + cover * (steel - a.background_grey) + self._static[camera]

    def _laser_sigma(self, depth_mm: np.ndarray) -> np.ndarray:
        sigma_mm = self.rig.laser_fwhm_mm / 2.3548
        return np.hypot(sigma_mm * self.rig.focal_px / depth_mm, self.rig.blur_px)

    def render(self, k: int, extra: bool = False
               ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Render frame ``k``.

        ``extra`` adds, per camera, ``peak_<cam>`` (the line's peak grey in
        each row, 0 where none), ``noise_<cam>`` (the noise's 1 sigma of the
        background under the line, grey) and ``clipped_<cam>`` (the line's
        top saturates), for benchmarks that judge how crisp the line is.

        Returns
        -------
        images:
            ``{"left": (rows, cols), "right": ...}`` uint8 or uint16.
        truth:
            ``centre_<cam>`` (rows,) px, NaN where the row is not wholly lit;
            ``cases_<cam>`` (rows,) uint8 flags; ``points_left`` (rows, 3) mm
            in the turntable frame, NaN where there is no true centre.
        """
        rows, cols = self.shape
        rng = np.random.default_rng([self.seed, 7, k])
        mm_per_row = (self.rig.axis_distance_mm - self.drum.radius_mm) / self.rig.focal_px
        curve, on = self.laser_curve(k, step_mm=0.2 * mm_per_row)
        images, truth = {}, {}
        amp_rng = np.random.default_rng([self.seed, 11])
        knots = amp_rng.uniform(-1, 1, 33)
        for camera in ("left", "right"):
            uv = self.project_world(camera, curve)
            _, r_cw, t_cw = self._cam(camera)
            depth = world_to_camera(curve, r_cw, t_cw)[:, 2]
            valid = on & np.isfinite(uv[:, 0])
            # Samples sorted by image row; holes stay as gaps between samples.
            vs_all = uv[:, 1]
            order = np.argsort(vs_all)
            vs_s, us_s, ok_s, dep_s = vs_all[order], uv[order, 0], valid[order], depth[order]
            fill_u = np.where(ok_s, us_s, 0.0)
            sub_v = np.arange(rows)[:, None] + _SUBROWS[None, :]
            sub_u = np.interp(sub_v, vs_s, fill_u)
            sub_ok = np.interp(sub_v, vs_s, ok_s.astype(float), left=0, right=0) > 0.999
            sub_depth = np.interp(sub_v, vs_s, np.where(ok_s, dep_s, np.nanmedian(dep_s)))
            sigma = self._laser_sigma(sub_depth)
            frac = np.arange(rows) / rows
            gain = 1 + self.ambient.laser_variation * np.interp(
                frac, np.linspace(0, 1, knots.size), knots)
            for shape in self.ambient.shapes:
                if shape.camera != camera:
                    continue
                if shape.gain:
                    gain = gain * np.interp(frac, np.linspace(0, 1, len(shape.gain)), shape.gain)
                if shape.width:
                    sub_frac = (np.arange(rows)[:, None] + _SUBROWS[None, :]) / rows
                    sigma = sigma * np.interp(sub_frac, np.linspace(0, 1, len(shape.width)),
                                              shape.width)
            amp = self.ambient.laser_peak * gain
            cases = np.zeros(rows, np.uint8)
            scale = self.rig.focal_px / THESIS_FOCAL_PX
            double = np.zeros(rows)
            pseudo = np.zeros(rows)
            pseudo_gain = np.zeros(rows)
            for eff in self.ambient.effects:
                if eff.camera != camera:
                    continue
                band = (frac >= eff.rows[0]) & (frac < eff.rows[1])
                if eff.kind == "double":
                    double[band] = eff.param * scale
                    cases[band] |= CASE_DOUBLE
                elif eff.kind == "pseudo":
                    pseudo[band] = eff.param * scale
                    pseudo_gain[band] = eff.gain
                    cases[band] |= CASE_PSEUDO
                elif eff.kind == "dim":
                    amp = np.where(band, amp * eff.gain, amp)
                    cases[band] |= CASE_DIM
            for hl in self.ambient.highlights:
                if hl.camera == camera:
                    cases[_highlight_band(frac, hl.rows, hl.taper) > 0] |= hl.case
            img = self._ambient(camera, k)
            centre = np.where(sub_ok.all(axis=1), sub_u.mean(axis=1), np.nan)
            half = int(np.ceil(6 * sigma.max() + max(np.abs(double).max(), np.abs(pseudo).max())
                               + 2))
            lit = sub_ok.any(axis=1)
            base = np.full(rows, -1e6)
            base[lit] = np.rint((sub_u * sub_ok).sum(axis=1)[lit] / sub_ok.sum(axis=1)[lit])
            cols_idx = base[:, None] + np.arange(-half, half + 1)[None, :]      # (rows, n)
            prof = np.zeros(cols_idx.shape)
            split = np.flatnonzero(double > 0)
            ghost = np.flatnonzero(pseudo_gain > 0)
            for j in range(_SUBROWS.size):
                c = sub_u[:, j:j + 1]
                s = sigma[:, j:j + 1]
                g = _pixel_gauss(cols_idx, c, s)
                if split.size:
                    d = double[split, None] / 2
                    g[split] = 0.5 * (_pixel_gauss(cols_idx[split], c[split] - d, s[split])
                                      + _pixel_gauss(cols_idx[split], c[split] + d, s[split]))
                if ghost.size:
                    g[ghost] += pseudo_gain[ghost, None] * _pixel_gauss(
                        cols_idx[ghost], c[ghost] + pseudo[ghost, None], s[ghost])
                prof += np.where(sub_ok[:, j:j + 1], g, 0.0)
            prof /= _SUBROWS.size
            prof *= amp[:, None]
            inside = (cols_idx >= 0) & (cols_idx < cols)
            rr = np.broadcast_to(np.arange(rows)[:, None], cols_idx.shape)
            if extra:
                at = np.clip(np.where(lit, base, 0), 0, cols - 1).astype(int)
                under = img[np.arange(rows), at].copy()
            np.add.at(img, (rr[inside], cols_idx[inside].astype(int)), prof[inside])
            if extra:
                line_peak = np.where(lit, np.where(inside, prof, 0.0).max(axis=1), 0.0)
                a = self.ambient
                truth[f"peak_{camera}"] = line_peak.astype(np.float32)
                truth[f"noise_{camera}"] = np.sqrt(a.read_noise ** 2 + a.shot_gain
                                                   * np.maximum(under, 0)).astype(np.float32)
                full_scale = 255.0
                # clipped anywhere within 4 px of the line (a saturated
                # highlight merged with it hides it as well)
                near = np.clip(at[:, None] + np.arange(-4, 5)[None, :], 0, cols - 1)
                rr9 = np.broadcast_to(np.arange(rows)[:, None], near.shape)
                truth[f"clipped_{camera}"] = img[rr9, near].max(axis=1) \
                    >= full_scale - 3 * a.read_noise
            # Rows whose centre jumps by more than a laser width across the row.
            jump = np.zeros(rows, bool)
            du = np.abs(np.diff(np.where(sub_ok, sub_u, np.nan), axis=1))
            jump |= np.nanmax(np.where(np.isfinite(du), du, 0), axis=1) > 1.0
            # Rows reached only by interpolating across a gap between surface
            # samples (the flange's step face): the line jumps there.
            gap = (np.diff(vs_s) > 1.0) & ok_s[:-1] & ok_s[1:]
            gi = np.clip(np.searchsorted(vs_s, sub_v) - 1, 0, vs_s.size - 2)
            jump |= (gap[gi] & sub_ok).any(axis=1)
            dcen = np.abs(np.diff(centre))
            big = np.zeros(rows, bool)
            big[1:] |= dcen > 3.0
            big[:-1] |= dcen > 3.0
            cases[jump | big] |= CASE_JUMP
            partial = sub_ok.any(axis=1) & ~sub_ok.all(axis=1)
            hole_rows = _hole_rows(sub_ok)
            full = sub_ok.all(axis=1)
            inner = np.zeros(rows, bool)
            if full.any():
                inner[np.argmax(full): rows - np.argmax(full[::-1])] = True
            cases[hole_rows | (partial & inner)] |= CASE_HOLE
            images[camera] = self._expose(img, rng)
            truth[f"centre_{camera}"] = centre.astype(np.float32)
            truth[f"cases_{camera}"] = cases
            if camera == "left":
                pts = np.stack([np.interp(np.arange(rows), vs_s, np.where(ok_s, curve[order, i], 0.0))
                                for i in range(3)], axis=-1)
                truth["points_left"] = np.where(np.isfinite(centre)[:, None], pts,
                                                np.nan).astype(np.float32)
        return images, truth

    def _expose(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        a = self.ambient
        img = img.astype(np.float32)
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        noise *= np.sqrt(np.float32(a.read_noise ** 2) + np.float32(a.shot_gain) * np.maximum(img, 0))
        out = img + noise
        if self.rig.bit_depth == 16:
            return np.clip(np.rint(out * 256.0), 0, 65535).astype(np.uint16)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _pixel_gauss(cols: np.ndarray, centre: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """A unit-peak Gaussian line integrated over each pixel's width."""
    return (ndtr((cols + 0.5 - centre) / sigma) - ndtr((cols - 0.5 - centre) / sigma)) \
        * (sigma * np.sqrt(2 * np.pi))


def _highlight_band(frac: np.ndarray, rows: tuple[float, float], taper: float = 0.0
                    ) -> np.ndarray:
    """A highlight's weight per image row: its band of rows with soft edges
    (``taper`` 0), or ramping up over ``taper`` (fraction of the height) at
    each end."""
    if taper > 0:
        return np.clip(np.minimum(frac - rows[0], rows[1] - frac) / taper, 0.0, 1.0)
    band = ((frac >= rows[0]) & (frac < rows[1])).astype(float)
    return np.convolve(band, np.ones(5) / 5, mode="same")


def _hole_rows(sub_ok: np.ndarray) -> np.ndarray:
    """Rows with no line that lie between lit rows (a hole, not off the drum)."""
    lit = sub_ok.any(axis=1)
    if not lit.any():
        return np.zeros_like(lit)
    first, last = np.argmax(lit), len(lit) - 1 - np.argmax(lit[::-1])
    out = ~lit
    out[:first] = False
    out[last + 1:] = False
    return out


def make_renderer(rig: RigSpec, drum: DrumSpec, ambient: Ambient, seed: int) -> Renderer:
    """Prepare a scan's renderer: calibration, sensor windows around the
    nominal laser line, static texture and highlights, vibration."""
    calib = rig_calibration(rig)
    w, h = rig.image_size
    rows = h
    cols = rig.window_width_px or w
    rng = np.random.default_rng([seed, 3])
    vib = rng.standard_normal((rig.frames, 3)) * np.asarray(ambient.vibration_mm)
    ren = Renderer(rig, drum, ambient, calib, seed, {"left": (0, 0), "right": (0, 0)},
                   (rows, cols), vib)
    nominal = np.array([[drum.radius_mm, 0.0, drum.height_mm / 2]])
    windows, line_col = {}, {}
    for camera in ("left", "right"):
        u = ren.project_world(camera, nominal)[0, 0]
        x0 = int(np.clip(round(u - cols / 2), 0, w - cols))
        windows[camera] = (x0, 0)
        line_col[camera] = u - x0
    ren.windows = windows
    scale = rig.focal_px / THESIS_FOCAL_PX
    for camera in ("left", "right"):
        tex = np.random.default_rng([seed, 5, camera == "left"]).standard_normal(cols)
        kernel = np.exp(-0.5 * (np.arange(-15, 16) / 5.0) ** 2)
        tex = np.convolve(tex, kernel / kernel.sum() * 3, mode="same")
        ren._texture[camera] = np.broadcast_to(tex[None, :], (rows, cols))
        static = np.zeros((rows, cols))
        frac = np.arange(rows) / rows
        c = np.arange(cols)
        for hl in ambient.highlights:
            if hl.camera != camera:
                continue
            band = _highlight_band(frac, hl.rows, hl.taper)
            centre = line_col[camera] + hl.offset_px * scale
            prof = hl.peak * np.exp(-0.5 * ((c - centre) / max(hl.sigma_px * scale, 0.7)) ** 2)
            static += band[:, None] * prof[None, :]
        ren._static[camera] = static
    return ren
