"""A part's frames as a Dask graph: one task per frame.

Each task reads its own frame from the scan (no pixels in the graph), runs
``stages.frame.profile.frame_profile`` and writes its own chunk of the part's
profile store. After the frames, the vibration correction (a part-level
stage on the per-frame references) moves each frame's points back, in blocks
of frames that again own their chunks; then the store is committed.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import dask
import numpy as np

from schemas.scan import ScanManifest
from stages.frame.detect.registry import DetectorSpec, canonical_json
from stages.geometry import turntable_frame
from stages.frame.profile import ProfileParams, frame_profile
from stages.frame.rectify import Rectification, stereo_rectification
from stages.frame.vibration import estimate_shifts, steady_window_frames
from storage.profiles import ProfileWriter, open_profiles, profile_path
from storage.scans import frame_checksum

from flows.schedulers import compute, scheduler_context

#: Frames per wave: bounds the graph and moves the progress bar.
WAVE = 256
CORRECTION_BLOCK = 64


def code_version() -> str:
    try:
        return importlib.metadata.version("stereolaser")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass(frozen=True)
class FrameSetup:
    """What every frame task of a part shares (small; no pixels)."""

    rect: Rectification
    world: tuple[np.ndarray, np.ndarray]
    detector: DetectorSpec
    params: ProfileParams


def frame_setup(manifest: ScanManifest, detector: DetectorSpec,
                params: ProfileParams = ProfileParams()) -> FrameSetup:
    rect = stereo_rectification(manifest.calibration, manifest.window)
    return FrameSetup(rect, turntable_frame(manifest.calibration), detector, params)


def frame_arrays(prof, left: np.ndarray, right: np.ndarray) -> dict[str, np.ndarray]:
    """A frame's profile as the store's per-frame arrays."""
    return {
        "xyz": prof.xyz, "flags": prof.flags,
        "u_rect": np.stack([prof.u_left, prof.u_right], axis=-1),
        "frame_info": np.concatenate([prof.plane, prof.reference,
                                      [frame_checksum(left), frame_checksum(right)]]),
        "edge_rows": prof.edge,
    }


def _frame_task(reader, writer: ProfileWriter, setup: FrameSetup, k: int) -> int:
    left = reader.read("left", k)
    right = reader.read("right", k)
    prof = frame_profile(left, right, setup.rect, setup.world, setup.detector.build(),
                         setup.params)
    writer.write_frame(k, frame_arrays(prof, left, right))
    return 1


def _correct_block(writer: ProfileWriter, start: int, shifts: np.ndarray) -> int:
    sel = slice(start, start + shifts.shape[0])
    xyz = writer.read("xyz", sel)
    writer.write("xyz", sel, (xyz - shifts[:, None, :]).astype(np.float32))
    return shifts.shape[0]


def current_profiles(results: str | Path, manifest: ScanManifest, detector: DetectorSpec,
                     params: ProfileParams, fingerprint: str) -> Path | None:
    """The part's complete profile store if it was made from these very
    inputs with this detector, these parameters and this code version."""
    path = profile_path(results, detector.key, manifest.lot_id, manifest.part_id)
    try:
        attrs = open_profiles(path).attrs
    except Exception:  # absent, staged, partial or foreign: make it again
        return None
    same = (attrs.get("scan_fingerprint") == fingerprint
            and attrs.get("detector") == detector.key
            and canonical_json(attrs.get("profile_params")) == canonical_json(params.to_dict())
            and attrs.get("code_version") == code_version())
    return path if same else None


def process_part(reader, results: str | Path, detector: DetectorSpec,
                 scheduler: str = "threads", params: ProfileParams = ProfileParams(),
                 progress: Callable[[int], None] | None = None,
                 fingerprint: str | None = None) -> Path:
    """Profiles of one scan into ``RESULTS/profiles/<detector>/<lot>/<part>.zarr``.

    A complete store made from the same inputs (``reader.fingerprint()``),
    detector, parameters and code version is returned as it is: no frame is
    read. ``fingerprint`` is ``reader.fingerprint()`` when the caller has it.

    Raises whatever a frame raised (a ``FrameError`` names the file); the
    staged store is removed and nothing is left under the final name.
    """
    manifest = reader.manifest
    fingerprint = fingerprint or reader.fingerprint()
    current = current_profiles(results, manifest, detector, params, fingerprint)
    if current is not None:
        if progress:
            progress(len(reader.frames))
        return current
    setup = frame_setup(manifest, detector, params)
    frames = reader.frames
    writer = ProfileWriter(results, detector.key, manifest.lot_id, manifest.part_id,
                           manifest.frames, setup.rect.rows)
    writer.open({
        "part_id": manifest.part_id, "lot_id": manifest.lot_id, "product": manifest.product,
        "detector": detector.key,
        "detector_params": detector.params.to_dict(),
        "profile_params": params.to_dict(),
        "code_version": code_version(),
        "source": reader.source,
        "scan_fingerprint": fingerprint,
        "manifest_sha256": hashlib.sha256(
            canonical_json(manifest.to_dict()).encode()).hexdigest(),
        "angles_rad": [manifest.angle_rad(k) for k in range(manifest.frames)],
    })
    try:
        with scheduler_context(scheduler) as kw:
            r, w, s = dask.delayed(reader), dask.delayed(writer), dask.delayed(setup)
            for start in range(0, len(frames), WAVE):
                wave = [dask.delayed(_frame_task)(r, w, s, k)
                        for k in frames[start:start + WAVE]]
                done = compute(wave, **kw)
                if progress:
                    progress(int(sum(done)))
            refs = writer.read("frame_info")[:, 4:7]
            full_turn = manifest.frames == manifest.encoder.pulses_per_rev
            k_left = manifest.calibration.left.K
            shifts = estimate_shifts(
                refs, k_left[0, 0], k_left[1, 2], circular=full_turn,
                half_window=steady_window_frames(manifest.encoder.pulses_per_rev))
            blocks = [dask.delayed(_correct_block)(w, b, shifts[b:b + CORRECTION_BLOCK])
                      for b in range(0, manifest.frames, CORRECTION_BLOCK)]
            compute(blocks, **kw)
        writer.add_array("vibration_mm", shifts.astype(np.float64))
        checks = writer.read("frame_info")[:, 7:9].astype(np.uint32)
        return writer.commit({
            "inputs_sha256": hashlib.sha256(checks.tobytes()).hexdigest(),
            "valid_fraction": float(np.isfinite(writer.read("xyz")[..., 0]).any(axis=1).mean()),
        })
    except BaseException:
        writer.abort()
        raise
