"""A part's frames as a Dask graph: one task per frame, one per block.

First the scan's laser plane: a task per sample frame (a few dozen spread
over the scan, ``ProfileParams.scan_plane_frames``) fits each one's own
plane, and ``stages.frame.laserplane.scan_plane`` chooses the one they
share (the sheet is fixed to the rig), the prior of every frame. Each frame
task then reads its own frame from the scan (no pixels in the graph;
the frame's checksum is the one its reader verified), runs
``stages.frame.profile.frame_profile`` with that prior and returns the
frame's small profile. A block task per ``FRAMES_PER_CHUNK`` frames gathers them and
writes that block's chunk of each per-frame array of the part's profile
store (one writer per chunk), and hands back the points and the per-frame
scalars. The vibration correction (a part-level stage on the per-frame
references) then moves each frame's points back, and each block's points
are written once, corrected; then the store is committed.
"""
from __future__ import annotations

import hashlib
import threading
import uuid
from concurrent.futures import Future, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from dask.delayed import Delayed

from schemas.scan import ScanManifest
from schemas.canonical import canonical_json
from schemas.formats import FRAME_INFO_CHECKSUMS, FRAME_INFO_REFERENCE, SCAN_PLANE_ATTR
from schemas.version import code_version
from stages.frame.detect.registry import DetectorSpec
from stages.geometry import turntable_frame
from stages.frame.laserplane import ScanPlane, sample_frames, scan_plane
from stages.frame.profile import (FrameGeometry, ProfileParams, camera_centres, frame_geometry,
                                  frame_profile, plane_sample)
from stages.frame.rectify import Rectification, stereo_rectification
from stages.frame.vibration import confirm_shifts, estimate_shifts, steady_window_frames
from storage.profiles import ProfileWriter, blank_array, open_profiles, profile_path

from flows.schedulers import compute, scheduler_context

#: Blocks per wave: bounds the graph and the profiles held, moves the
#: progress bar, and lets one block's write overlap the next one's frames.
WAVE_BLOCKS = 2


@dataclass(frozen=True)
class FrameSetup:
    """What every frame task of a part shares (small; no pixels)."""

    rect: Rectification
    world: tuple[np.ndarray, np.ndarray]
    detector: DetectorSpec
    params: ProfileParams
    geometry: FrameGeometry
    #: The scan's laser plane (4,), every frame's prior; None: each its own.
    prior: np.ndarray | None = None


def frame_setup(manifest: ScanManifest, detector: DetectorSpec,
                params: ProfileParams = ProfileParams()) -> FrameSetup:
    rect = stereo_rectification(manifest.calibration, manifest.window)
    world = turntable_frame(manifest.calibration)
    return FrameSetup(rect, world, detector, params, frame_geometry(rect, world))


def frame_arrays(prof, crc_left: int, crc_right: int) -> dict[str, np.ndarray]:
    """A frame's profile as the store's per-frame arrays (the two frame
    checksums are those the reader verified or computed)."""
    return {
        "xyz": prof.xyz, "flags": prof.flags,
        "u_rect": np.stack([prof.u_left, prof.u_right], axis=-1),
        "frame_info": np.concatenate([prof.plane, prof.reference, [crc_left, crc_right]]),
        "edge_rows": prof.edge,
    }


def _frame_task(reader, setup: FrameSetup, k: int) -> dict[str, np.ndarray]:
    left, crc_left, _ = reader.read_checked("left", k)
    right, crc_right, _ = reader.read_checked("right", k)
    prof = frame_profile(left, right, setup.rect, setup.world, setup.detector.build(),
                         setup.params, setup.geometry, setup.prior)
    return frame_arrays(prof, crc_left, crc_right)


def _sample_task(reader, setup: FrameSetup, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A sample frame's own plane (no prior) and its stereo points."""
    left, _, _ = reader.read_checked("left", k)
    right, _, _ = reader.read_checked("right", k)
    prof = frame_profile(left, right, setup.rect, setup.world, setup.detector.build(),
                         setup.params, setup.geometry)
    return prof.plane, plane_sample(prof, setup.rect)


def _scan_plane_task(setup: FrameSetup,
                     samples: list[tuple[np.ndarray, np.ndarray]]) -> ScanPlane | None:
    return scan_plane(np.array([s[0] for s in samples]).reshape(-1, 4), [s[1] for s in samples],
                      cameras=camera_centres(setup.rect), view_share=setup.params.view_share)


def scan_prior(reader, setup: FrameSetup, frames, kw: dict) -> ScanPlane | None:
    """The scan's laser plane from its sample frames (``scan_plane``), one
    task per frame and one that chooses; None where the parameters ask for
    none or too few frames have a plane."""
    picks = sample_frames(len(frames), setup.params.scan_plane_frames)
    if not picks:
        return None
    token = uuid.uuid4().hex
    dsk = {f"reader-{token}": reader, f"setup-{token}": setup}
    keys = []
    for i in picks:
        key = (f"sample-{token}", int(frames[i]))
        dsk[key] = (_sample_task, f"reader-{token}", f"setup-{token}", int(frames[i]))
        keys.append(key)
    dsk[f"scan-plane-{token}"] = (_scan_plane_task, f"setup-{token}", keys)
    return compute([Delayed(f"scan-plane-{token}", dsk)], **kw)[0]


def _block_task(writer: ProfileWriter, start: int, frames: list[dict]) -> dict[str, np.ndarray]:
    """Write one block's chunk of every per-frame array but the points
    (which wait for the vibration correction); hand back the points, the
    per-frame scalars and the edge rows (the part stages' inputs)."""
    block = {name: np.stack([f[name] for f in frames]) for name in frames[0]}
    writer.write_block(start, {name: v for name, v in block.items() if name != "xyz"})
    return {"xyz": block["xyz"], "frame_info": block["frame_info"],
            "edge_rows": block["edge_rows"]}


def _points_task(writer: ProfileWriter, start: int, xyz: np.ndarray) -> int:
    writer.write_block(start, {"xyz": xyz})
    return xyz.shape[0]


class _FrameGraph:
    """A part's tasks as a plain Dask graph, one task per frame, one per
    block: ``dask.delayed`` per frame would merge a graph layer per task
    (most of a second of the caller's time for each wave of 512 frames, with
    the workers idle); the tasks and what they compute are the same. Keys
    are the part's own (a token per graph), so that graphs of several parts
    on one distributed scheduler never share one."""

    def __init__(self, reader, setup: "FrameSetup", writer: ProfileWriter):
        self.token = uuid.uuid4().hex
        self.reader, self.setup, self.writer = (f"{name}-{self.token}"
                                                for name in ("reader", "setup", "writer"))
        self.data = {self.reader: reader, self.setup: setup, self.writer: writer}

    def block(self, start: int, frames) -> Delayed:
        """The block task of frames ``frames`` (stored from ``start`` on)
        over one task per frame."""
        dsk = dict(self.data)
        keys = []
        for k in frames:
            key = (f"frame-{self.token}", int(k))
            dsk[key] = (_frame_task, self.reader, self.setup, int(k))
            keys.append(key)
        key = (f"block-{self.token}", int(start))
        dsk[key] = (_block_task, self.writer, int(start), keys)
        return Delayed(key, dsk)

    def points(self, start: int, xyz: np.ndarray) -> Delayed:
        """The task that writes a block's corrected points."""
        key = (f"points-{self.token}", int(start))
        return Delayed(key, {self.writer: self.data[self.writer],
                             key: (_points_task, self.writer, int(start), xyz)})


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


@dataclass(frozen=True)
class PartProfiles:
    """A part's profile store and, when this run wrote it, its ``xyz`` and
    ``edge_rows`` as the store holds them and the attributes this run gave
    it, so that the part stages need not read it back; None where the
    store was current (made before) and is to be read.

    With ``profile_part(..., defer_commit=True)`` the corrected points are
    still being written and the store committed on a thread of its own
    (``pending``): ``committed`` waits for that and raises what it raised.
    """

    store: Path
    xyz: np.ndarray | None = None
    edge_rows: np.ndarray | None = None
    attrs: dict | None = None
    pending: Future | None = None

    def committed(self) -> Path:
        """The store, once committed (at once unless the commit was deferred)."""
        if self.pending is not None:
            self.pending.result()
        return self.store

    def settle(self) -> None:
        """Wait for a deferred commit, whatever its outcome (a failed one
        left nothing staged): for a caller that is failing anyway."""
        if self.pending is not None:
            wait([self.pending])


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
    return profile_part(reader, results, detector, scheduler, params, progress,
                        fingerprint).store


def profile_part(reader, results: str | Path, detector: DetectorSpec,
                 scheduler: str = "threads", params: ProfileParams = ProfileParams(),
                 progress: Callable[[int], None] | None = None,
                 fingerprint: str | None = None, defer_commit: bool = False,
                 after_first_wave: Callable[[], None] | None = None) -> PartProfiles:
    """``process_part``, and with the store it made its ``xyz``,
    ``edge_rows`` and attributes (``PartProfiles``).

    With ``defer_commit`` (and a local scheduler) it returns once the
    points are corrected: their write and the commit go on on a thread of
    their own, beside whatever the caller does with them next (the part
    stages), and ``PartProfiles.committed()`` waits for them. A failed write
    leaves nothing staged, as it does here. ``after_first_wave`` is called
    once the first wave of frames is done (work to start beside the rest).
    """
    manifest = reader.manifest
    fingerprint = fingerprint or reader.fingerprint()
    current = current_profiles(results, manifest, detector, params, fingerprint)
    if current is not None:
        if progress:
            progress(len(reader.frames))
        return PartProfiles(current)
    setup = frame_setup(manifest, detector, params)
    frames = reader.frames
    writer = ProfileWriter(results, detector.key, manifest.lot_id, manifest.part_id,
                           manifest.frames, setup.rect.rows)
    try:
        opened = {
            "part_id": manifest.part_id, "lot_id": manifest.lot_id, "product": manifest.product,
            "detector": detector.key,
            "detector_params": detector.params.to_dict(),
            "profile_params": params.to_dict(),
            "code_version": code_version(),
            "source": reader.source,
            "scan_fingerprint": fingerprint,
            "frame_checksum": reader.checksum,
            "manifest_sha256": hashlib.sha256(
                canonical_json(manifest.to_dict()).encode()).hexdigest(),
            "angles_rad": [manifest.angle_rad(k) for k in range(manifest.frames)],
        }
        writer.open(opened)
        with scheduler_context(scheduler) as kw:
            plane = scan_prior(reader, setup, frames, kw)
            if plane is not None:
                setup = replace(setup, prior=plane.plane)
            graph = _FrameGraph(reader, setup, writer)
            starts = list(range(0, len(frames), writer.block))
            done: list[dict] = []
            for i in range(0, len(starts), WAVE_BLOCKS):
                wave = [graph.block(b, frames[b:b + writer.block])
                        for b in starts[i:i + WAVE_BLOCKS]]
                got = compute(wave, **kw)
                if i == 0 and after_first_wave is not None:
                    after_first_wave()
                done += got
                if progress:
                    progress(int(sum(g["xyz"].shape[0] for g in got)))
            counts = [g["xyz"].shape[0] for g in done]
            info = np.concatenate([g["frame_info"] for g in done])
            full_turn = manifest.frames == manifest.encoder.pulses_per_rev
            k_left = manifest.calibration.left.K
            shifts = estimate_shifts(
                info[:, FRAME_INFO_REFERENCE], k_left[0, 0], k_left[1, 2], circular=full_turn,
                half_window=steady_window_frames(manifest.encoder.pulses_per_rev))
            # Only the shifts the frames' own points bear out are taken off.
            shifts = confirm_shifts(shifts, [g["xyz"] for g in done], circular=full_turn)
            # The corrected points, and the edge rows, as the store holds
            # them: handed to the part stages, which need not read them back.
            xyz_all = blank_array("xyz", manifest.frames, setup.rect.rows)
            edge_rows = blank_array("edge_rows", manifest.frames, setup.rect.rows)
            for b, g in zip(starts, done):
                n = g["xyz"].shape[0]
                xyz_all[b:b + n] = g["xyz"] - shifts[b:b + n, None, :]
                edge_rows[b:b + n] = g["edge_rows"]
                g.clear()  # the uncorrected points are not needed any more
            checks = info[:, FRAME_INFO_CHECKSUMS].astype(np.uint32)
            valid = int(np.isfinite(xyz_all[..., 0]).any(axis=1).sum()) / len(frames)
            committed = {"inputs_sha256": hashlib.sha256(checks.tobytes()).hexdigest(),
                         "valid_fraction": float(valid),
                         SCAN_PLANE_ATTR: None if plane is None else plane.to_dict()}
            points = [graph.points(b, xyz_all[b:b + g_n]) for b, g_n in zip(starts, counts)]

            def finish() -> Path | str:
                compute(points, **kw)
                writer.add_array("vibration_mm", shifts.astype(np.float64))
                # A store another run made from the same inputs meanwhile is
                # kept (its arrays are these: the same inputs, detector, code).
                return writer.commit(committed, same_as=("scan_fingerprint", "detector",
                                                         "profile_params", "code_version"))

            if defer_commit and scheduler in LOCAL_DEFERRABLE:
                pending = Future()
                threading.Thread(target=_settle, args=(pending, finish, writer.abort),
                                 daemon=True, name=f"commit-{manifest.part_id}").start()
                return PartProfiles(writer.final, xyz_all, edge_rows, {**opened, **committed},
                                    pending)
            store = finish()
        return PartProfiles(store, xyz_all, edge_rows, {**opened, **committed})
    except BaseException:
        writer.abort()
        raise


#: Schedulers whose points write may go on after ``profile_part`` returns
#: (a distributed Client is closed when it does).
LOCAL_DEFERRABLE = ("threads", "synchronous")


def _settle(future: Future, fn: Callable, abort: Callable[[], None]) -> None:
    """``fn()`` into ``future``; on failure ``abort()`` first (nothing is
    left staged)."""
    try:
        future.set_result(fn())
    except BaseException as exc:
        try:
            abort()
        finally:
            future.set_exception(exc)
