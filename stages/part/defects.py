"""Dents, bumps and scratches on a part's unwrapped deviation map.

Dents and bumps are hysteresis components of the smoothed, detrended map
(seed at ``k_high`` sigma, grow at ``k_low`` sigma, each with an absolute
floor in mm) that persist over at least ``min_frames`` consecutive profiles
(the thesis's rule, L1353) and have a minimum size. Scratches come first,
from their own line detector (:mod:`stages.part.scratches`). Map conventions
as in :mod:`stages.part.segmentation`; for a full revolution components
crossing the seam are one defect (``frame_start > frame_end`` then).
"""
from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass, replace

import numpy as np


from stages.part.segmentation import (Defect, as_defect, band_noise_scale, check_grid, check_map,
                                      components, describe_component, detrend_map, hysteresis,
                                      noise_sigma, smooth_map, smoothing_gain)
from stages.part.scratches import ScratchParams, find_scratches


@dataclass(frozen=True)
class DefectParams:
    """Segmentation of dents and bumps.

    Attributes
    ----------
    smooth_mm:
        Gaussian sigma (mm, on both axes) of the smoothing before
        thresholding; 0 for none.
    k_high, k_low:
        Seed and grow thresholds in units of the smoothed map's noise sigma.
    seed_floor_mm, grow_floor_mm:
        Absolute floors (mm) of the seed and grow thresholds, so that a very
        clean map does not report sub-micron texture.
    min_frames:
        Least number of consecutive profiles a defect spans (thesis: 10).
    min_length_mm, min_width_mm:
        Least extent along the circumference and along z (mm).
    min_coverage:
        Least weight of valid samples under the smoothing kernel for a
        smoothed value to count (0..1).
    detrend:
        Subtract each z bin's median over the frames, then each frame's
        median over z, so that elevation offsets and a leftover form
        (eccentricity, taper) are not flagged (thesis L1323); a dent must
        then cover less than half of a frame's height and of a bin's turn.
    per_height_noise:
        Raise the thresholds of height bins noisier than the typical one by
        their ratio (``band_noise_scale``).
    """

    smooth_mm: float = 0.5
    k_high: float = 5.0
    k_low: float = 2.5
    seed_floor_mm: float = 0.015
    grow_floor_mm: float = 0.0075
    min_frames: int = 10
    min_length_mm: float = 1.0
    min_width_mm: float = 1.0
    min_coverage: float = 0.5
    detrend: bool = True
    per_height_noise: bool = True


def find_dents_bumps(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                     arc_mm_per_frame: float, z_step_mm: float,
                     params: DefectParams = DefectParams(), wrap: bool = True,
                     exclude: np.ndarray | None = None) -> tuple[list[Defect], np.ndarray]:
    """Dents (negative) and bumps (positive) by hysteresis on the smoothed map.

    Parameters
    ----------
    dev:
        (frames, n_z) signed deviation (mm), NaN where no data.
    z_mm:
        (n_z,) bin centres (mm).
    angle_deg:
        (frames,) part-frame angles (deg).
    arc_mm_per_frame, z_step_mm:
        Grid steps (mm).
    params:
        Thresholds and minimum sizes.
    wrap:
        Whether the map is a full revolution.
    exclude:
        Optional (frames, n_z) bool of pixels already explained (scratches);
        a component lying mostly on them is dropped.

    Returns
    -------
    tuple
        The defects (labels 1..n) and their (frames, n_z) int32 label image.
    """
    dev = check_map(dev)
    z_mm, angle_deg = check_grid(dev, z_mm, angle_deg, arc_mm_per_frame, z_step_mm)
    return _blob_defects(_blob_labels(dev, arc_mm_per_frame, z_step_mm, params, wrap), z_mm,
                         angle_deg, arc_mm_per_frame, z_step_mm, params, wrap, exclude)


def _blob_labels(dev: np.ndarray, arc_mm_per_frame: float, z_step_mm: float,
                 params: DefectParams, wrap: bool
                 ) -> tuple[np.ndarray, list[tuple[str, np.ndarray]]]:
    """The smoothed map and, per kind (dent, then bump), the labels of its
    hysteresis components: the part of ``find_dents_bumps`` that does not
    depend on the scratches (so it may run beside them)."""
    if params.detrend:
        dev = detrend_map(dev)
    sigma_px = (params.smooth_mm / arc_mm_per_frame, params.smooth_mm / z_step_mm)
    smooth = smooth_map(dev, sigma_px, wrap, params.min_coverage)
    sigma = noise_sigma(dev) * smoothing_gain(sigma_px)
    high = max(params.k_high * sigma, params.seed_floor_mm)
    low = max(params.k_low * sigma, params.grow_floor_mm)
    scale = band_noise_scale(smooth) if params.per_height_noise else 1.0
    return smooth, [(kind, hysteresis(sign * smooth / scale, high, low, wrap))
                    for kind, sign in (("dent", -1.0), ("bump", 1.0))]


def _blob_defects(blobs: tuple[np.ndarray, list[tuple[str, np.ndarray]]], z_mm: np.ndarray,
                  angle_deg: np.ndarray, arc_mm_per_frame: float, z_step_mm: float,
                  params: DefectParams, wrap: bool, exclude: np.ndarray | None
                  ) -> tuple[list[Defect], np.ndarray]:
    """``_blob_labels``' components that persist long enough, are large
    enough and do not lie mostly on ``exclude``: the defects and their
    label image."""
    smooth, kinds = blobs
    out_labels = np.zeros(smooth.shape, dtype=np.int32)
    found: list[Defect] = []
    for kind, labels in kinds:
        for _, fi, zi in components(labels):
            if exclude is not None and np.count_nonzero(exclude[fi, zi]) * 2 > fi.size:
                continue
            d = describe_component(fi, zi, smooth, smooth, z_mm, angle_deg, arc_mm_per_frame,
                          z_step_mm, wrap)
            if (d["frames"] < params.min_frames or d["length_mm"] < params.min_length_mm
                    or d["width_mm"] < params.min_width_mm):
                continue
            new = len(found) + 1
            free = out_labels[fi, zi] == 0
            out_labels[fi[free], zi[free]] = new
            found.append(as_defect(new, kind, d))
    return found, out_labels


def find_defects(dev: np.ndarray, z_mm: np.ndarray, angle_deg: np.ndarray,
                 arc_mm_per_frame: float, z_step_mm: float,
                 params: DefectParams = DefectParams(),
                 scratch: ScratchParams | None = ScratchParams(),
                 wrap: bool = True, pool: Executor | None = None
                 ) -> tuple[list[Defect], np.ndarray]:
    """All defects of a part: scratches first, then dents and bumps.

    Parameters
    ----------
    dev:
        (frames, n_z) signed deviation (mm, positive outward), NaN where no data.
    z_mm:
        (n_z,) bin centres (mm).
    angle_deg:
        (frames,) part-frame angles (deg).
    arc_mm_per_frame, z_step_mm:
        Grid steps (mm).
    params:
        Dent and bump segmentation.
    scratch:
        The scratch detector's parameters, or ``None`` to skip it.
    wrap:
        Whether the map is a full revolution (frame 0 follows frame N-1).
    pool:
        Threads for the independent work (the scratch filters' lengths, the
        dents' and bumps' smoothing), or None for none: the result is the
        same either way.

    Returns
    -------
    tuple
        The defects, labels 1..n in list order (scratches first), and the
        (frames, n_z) int32 label image (0: no defect).
    """
    dev = check_map(dev)
    z_mm, angle_deg = check_grid(dev, z_mm, angle_deg, arc_mm_per_frame, z_step_mm)
    # Both detectors detrend the same map: done once, and each handed it.
    detrended = detrend_map(dev) if (params.detrend or (scratch is not None
                                                        and scratch.detrend)) else None
    blob_map = detrended if params.detrend else dev
    blob_params = replace(params, detrend=False)
    # The dents' and bumps' smoothing and hysteresis do not depend on the
    # scratches: on a pool they run beside the scratch filters.
    blobs = (pool.submit(_blob_labels, blob_map, arc_mm_per_frame, z_step_mm, blob_params, wrap)
             if pool is not None else None)
    scratches: list[Defect] = []
    s_labels = np.zeros(dev.shape, dtype=np.int32)
    if scratch is not None:
        scratches, s_labels = find_scratches(detrended if scratch.detrend else dev, z_mm,
                                             angle_deg, arc_mm_per_frame, z_step_mm,
                                             replace(scratch, detrend=False), wrap, pool=pool)
    blob_labels = (blobs.result() if blobs is not None
                   else _blob_labels(blob_map, arc_mm_per_frame, z_step_mm, blob_params, wrap))
    found, b_labels = _blob_defects(blob_labels, z_mm, angle_deg, arc_mm_per_frame, z_step_mm,
                                    blob_params, wrap, exclude=s_labels > 0)
    offset = len(scratches)
    labels = s_labels.copy()
    put = (b_labels > 0) & (labels == 0)
    labels[put] = b_labels[put] + offset
    return scratches + [replace(b, label=b.label + offset) for b in found], labels
