"""A lot's parts: frames -> profiles -> inspection -> tables, each part on
its own so that one failing part becomes a row with verdict "error" and the
others finish.

Route of a part: ``flows.frames.profile_part`` (one Dask task per frame) ->
``storage.profiles`` (and the points, in memory) ->
``stages.part.inspect.inspect_part`` against the golden of its product and detector (``storage.golden``) -> rows for ``parts``,
``defects`` and ``holes`` (``storage.tables``) and a defect map PNG
(``storage.maps``). After the parts, the lot's row in ``lots``.
"""
from __future__ import annotations

import gc
import hashlib
import importlib
import math
import sys
import threading
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from schemas.product import default_product
from stages.part.defect_map import render_defect_map
from schemas.canonical import canonical_json
from schemas.version import code_version
from stages.frame.detect.registry import DetectorSpec
from stages.lot.lotstats import lot_row, product_limits
from stages.part.merge import to_part_frame
from stages.part.unwrap import golden_z_step, row_spacing_mm
from storage.golden import golden_attrs, read_golden, write_golden
from storage.maps import map_exists, write_map
from storage.profiles import open_profiles, read_whole
from storage.scans.check import FrameCheck, check_frames
from storage.tables import (prune_part_rows, read_committed, read_partition, replace_partition,
                            upsert_part_rows)

from flows.frames import PartProfiles, profile_part


#: The part stages that import scipy (most of a second): the frame route
#: needs none of them, so they are imported beside a part's frames once its
#: first wave is done (``import_part_stages_beside``; by then the frame
#: tasks have made whatever imports they make), where the import costs the
#: run little.
PART_STAGES = ("stages.part.register", "stages.part.inspect")

_importing: list[threading.Thread] = []


def _import_part_stages() -> None:
    # The imports make some 50 000 objects: the collector's full collection
    # they would set off walks every object of the process holding the GIL
    # (a fifth of a second, with the frame tasks waiting), and the next
    # step freezes them anyway. So none runs meanwhile.
    enabled = gc.isenabled()
    gc.disable()
    try:
        for name in PART_STAGES:
            try:
                importlib.import_module(name)
            except Exception:  # imported again where used, and raised there
                return
        _freeze_once()
    finally:
        if enabled:
            gc.enable()


def _freeze_once() -> None:
    """Once a process, when the part stages are imported, freeze what the
    collector tracks by then (``gc.freeze``): the modules of the frames and
    of the part stages (numba, scipy, zarr, dask, the stages: a hundred
    thousand objects and more) live as long as the process, and every full
    collection of the rest of the run would walk them all again."""
    global _frozen
    with _freeze_lock:
        if not _frozen and all(name in sys.modules for name in PART_STAGES):
            _frozen = True
            gc.freeze()


#: Whether ``_freeze_once`` froze the collector's objects.
_frozen = False
_freeze_lock = threading.Lock()


def import_part_stages_beside() -> None:
    """Start importing ``PART_STAGES`` on a thread of its own (a no-op once
    they are imported or being imported). ``part_stages_imported`` waits
    for it: no other thread may import them (or scipy) meanwhile, since
    two threads importing one package at once can see it half made."""
    if _importing or all(name in sys.modules for name in PART_STAGES):
        return
    thread = threading.Thread(target=_import_part_stages, name="import-part-stages",
                              daemon=True)
    _importing.append(thread)
    thread.start()


def part_stages_imported() -> None:
    """Wait for ``import_part_stages_beside``'s import, if one is under way
    (and ``_freeze_once``, where they were imported otherwise)."""
    for thread in list(_importing):
        thread.join()
    _freeze_once()


@dataclass
class PartResult:
    lot_id: str
    part_id: str
    verdict: str
    error: str | None
    n_defects: int
    skipped: bool = False
    #: The first reason a failed part failed (of its parts row's ``reasons``).
    reason: str | None = None

    @property
    def detail(self) -> str:
        """What the console says after the verdict: the error, or the
        defect count and the first reason of a fail."""
        if self.error:
            return self.error
        text = f"{self.n_defects} defect(s)"
        if self.reason:
            text += f"; {self.reason}"
        return text + (" (current, skipped)" if self.skipped else "")


def _profiles(made: PartProfiles | Path, edges: bool = False
              ) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray | None]:
    """A part's ``xyz``, frame angles and attributes, and with ``edges`` its
    ``edge_rows`` (None otherwise, and for stores of 0.2, which have none):
    those the frame flow just wrote, or read from the store (a path)."""
    if isinstance(made, PartProfiles) and made.xyz is not None:
        return (made.xyz, np.asarray(made.attrs["angles_rad"]), made.attrs,
                made.edge_rows if edges else None)
    store = made.store if isinstance(made, PartProfiles) else made
    root = open_profiles(store)
    edge_rows = (read_whole(root, "edge_rows", store) if edges and "edge_rows" in root
                 else None)
    return (read_whole(root, "xyz", store), np.asarray(root.attrs["angles_rad"]),
            dict(root.attrs), edge_rows)


#: Problems of an invalid scan quoted in its error row (the rest are counted).
SHOWN_PROBLEMS = 3


class InvalidScan(ValueError):
    """A scan that ``stereolaser validate`` calls INVALID, with validate's
    messages (each names the file and the frame)."""

    def __init__(self, source: str, problems: list):
        self.source, self.problems = source, problems
        shown = "; ".join(str(p) for p in problems[:SHOWN_PROBLEMS])
        more = len(problems) - SHOWN_PROBLEMS
        super().__init__(shown + (f" (and {more} more: `stereolaser validate {source}` lists "
                                  "them)" if more > 0 else ""))


def checked(reader) -> FrameCheck:
    """``storage.scans.check.check_frames`` of a scan about to be processed;
    raises ``InvalidScan`` where validate would call it invalid."""
    check = check_frames(reader)
    if check.problems:
        raise InvalidScan(str(reader.source), check.problems)
    return check


def _frame_sizes(check: FrameCheck) -> dict[str, list[int]]:
    """Each camera's usual frame as [rows, cols, bits] (kept with a golden)."""
    return {cam: [*shape, 8 * dtype.itemsize] for cam, (shape, dtype) in check.sizes.items()}


def _size_unlike_golden(reader, check: FrameCheck, attrs: dict) -> str | None:
    """Where a scan's frames are not the size of those its golden was made
    from (None if alike, or the golden predates ``frame_sizes``).

    A smaller window sees less of the part than the golden does, so its
    form and registration would be judged on what was never scanned; the
    bit depth may differ (the detector works in 8-bit units).
    """
    theirs = attrs.get("frame_sizes") or {}
    for cam, (rows, cols, _) in sorted(_frame_sizes(check).items()):
        if cam in theirs and [rows, cols] != list(theirs[cam][:2]):
            g_rows, g_cols, g_bits = theirs[cam]
            return (f"{reader.frame_path(cam, 0)}: {cam} frames are {check.describe(cam)}; "
                    f"the golden was made from {g_cols}x{g_rows} px {g_bits}-bit frames")
    return None


def make_golden(readers: list, results: str | Path, detector: DetectorSpec,
                scheduler: str = "threads",
                warn: Callable[[str], None] | None = None) -> Path:
    """Register known-good scans (one product) as the golden for ``detector``.

    Each scan is first checked as ``stereolaser validate`` does (headers,
    names, count): an invalid one raises ``InvalidScan`` and no golden is made.
    ``warn`` is told of each scan that covers only part of the turn: the
    golden then has no surface elsewhere, so parts are inspected only there
    and their form (a property of the whole turn) cannot be judged."""
    checks = [checked(r) for r in readers]
    products = {r.manifest.product for r in readers}
    if len(products) != 1:
        raise ValueError(f"golden scans must be of one product, got {sorted(products)}")
    clouds, sources, step, row_dz, first = [], [], None, [], None
    for reader in readers:
        made = profile_part(reader, results, detector, scheduler=scheduler,
                            after_first_wave=import_part_stages_beside)
        part_stages_imported()
        from stages.part.inspect import scan_sector_deg

        xyz, angles, attrs, edge_rows = _profiles(made, edges=first is None)
        sector = scan_sector_deg(angles)
        if warn is not None and sector < 360.0 - 180.0 / reader.manifest.encoder.pulses_per_rev:
            warn(f"{reader.source}: a partial turn ({sector:.0f} deg of 360, "
                 f"{len(angles)} of {reader.manifest.encoder.pulses_per_rev} pulses): the "
                 f"golden covers only that sector")
        if first is None:
            first = (xyz, angles, edge_rows)
        clouds.append(to_part_frame(xyz, angles))  # (frames, rows, 3): binned by profile
        row_dz.append(row_spacing_mm(xyz))
        sources.append(reader.source)
        step = 2 * math.pi / reader.manifest.encoder.pulses_per_rev
    from stages.part.inspect import measure_holes
    from stages.part.register import GoldenParams, build_golden

    golden = build_golden(clouds, step, GoldenParams(z_step_mm=golden_z_step(row_dz)))
    # Its holes measured on its first scan's points, as a part's are.
    golden = replace(golden, holes=measure_holes(first[0], first[1], golden, first[2]))
    return write_golden(results, products.pop(), detector.key, golden.to_arrays(),
                        {"sources": sources, "code_version": code_version(),
                         "frame_sizes": _frame_sizes(checks[0]),
                         "fingerprints": [r.fingerprint() for r in readers]})


#: The lot of an error row whose scan names no readable lot.
UNKNOWN_LOT = "unknown"


def _error_row(manifest, reader, detector: str, message: str) -> dict:
    ids = getattr(reader, "ids", dict)() if manifest is None else {}
    return {"lot_id": manifest.lot_id if manifest else ids.get("lot_id", UNKNOWN_LOT),
            "part_id": manifest.part_id if manifest else ids.get(
                "part_id", Path(str(reader.source)).name),
            "product": manifest.product if manifest else None, "detector": detector,
            "frames": manifest.frames if manifest else None, "verdict": "error",
            "error": message, "source": str(reader.source), "code_version": code_version()}


def product_spec(name: str):
    return default_product(name)


def run_key(fingerprint: str, detector: DetectorSpec, golden_id: str, spec) -> str:
    """What a part's results are a function of: the scan's fingerprint, the
    detector key, the code version, the golden and the product's limits. A
    parts row with the same key is current; any change makes it stale."""
    doc = {"scan": fingerprint, "detector": detector.key, "code": code_version(),
           "golden": golden_id,
           "product": hashlib.sha256(repr(spec).encode()).hexdigest() if spec else None}
    return hashlib.sha256(canonical_json(doc).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PartStatus:
    """Where a scan's results for a detector stand: ``status`` is current,
    stale, new or error (its last run failed, and it is retried; or the scan
    cannot be read: ``run_key`` None); ``row`` its parts row, if any."""

    status: str
    run_key: str | None = None
    fingerprint: str | None = None
    row: dict | None = None


def part_status(results: str | Path, reader, detector: DetectorSpec) -> PartStatus:
    """The scan's ``PartStatus`` for ``detector`` (reads the golden's
    attributes and the lot's parts partition, no pixel)."""
    try:
        manifest = reader.manifest
        attrs = golden_attrs(results, manifest.product, detector.key)
        golden_id = attrs.get("golden_id", "unknown") if attrs else "none"
        fingerprint = reader.fingerprint()
        key = run_key(fingerprint, detector, golden_id, product_spec(manifest.product))
    except Exception:
        return PartStatus("error")
    rows = [r for r in read_partition(results, "parts", detector.key, manifest.lot_id).to_pylist()
            if r["part_id"] == manifest.part_id]
    row = rows[0] if rows else None
    if row is None:
        status = "new"
    elif row["verdict"] == "error":
        status = "error"
    elif row.get("run_key") != key or not map_exists(results, detector.key, manifest.lot_id,
                                                       manifest.part_id):
        status = "stale"
    else:
        status = "current"
    return PartStatus(status, key, fingerprint, row)


def run_part(reader, results: str | Path, detector: DetectorSpec, scheduler: str = "threads",
             progress: Callable[[int], None] | None = None, force: bool = False) -> PartResult:
    """One part from scan to tables; never raises for a bad part.

    A part whose results are current (``part_status``) is skipped: nothing
    is read or written. Rows are written defects, holes, then parts: the
    parts row, with its ``run_key``, is the commit point, and defect and hole
    rows count only where their ``run_key`` matches it
    (``storage.tables.read_committed``). A scan is first checked as
    ``stereolaser validate`` does (``checked``); an invalid one is an error
    row with validate's messages.
    """
    key = detector.key
    manifest = made = None
    defect_rows: list[dict] = []
    hole_rows: list[dict] = []
    state = part_status(results, reader, detector)
    rkey = state.run_key
    if state.status == "current" and not force:
        m, row = reader.manifest, state.row
        if progress:
            progress(len(reader.frames))
        return PartResult(m.lot_id, m.part_id, row["verdict"], None,
                          int(row.get("n_defects") or 0), skipped=True,
                          reason=_first_reason(row))
    try:
        manifest = reader.manifest
        check = checked(reader)
        unlike = _size_unlike_golden(reader, check, golden_attrs(results, manifest.product, key)
                                     or {})
        if unlike:
            raise InvalidScan(str(reader.source), [unlike])
        # The points' write and the store's commit go on beside the part
        # stages; the store is committed before the map and the rows.
        made = profile_part(reader, results, detector, scheduler=scheduler,
                            progress=progress, fingerprint=state.fingerprint,
                            defer_commit=True, after_first_wave=import_part_stages_beside)
        part_stages_imported()
        from stages.part.inspect import inspect_part
        from stages.part.register import GoldenReference

        xyz, angles, attrs, edge_rows = _profiles(made, edges=True)
        found = read_golden(results, manifest.product, key)
        if found is None:
            raise LookupError(f"no golden reference for product {manifest.product!r} and "
                              f"detector {key}: run `stereolaser golden SCAN --results "
                              f"{results} --detector {key}` first")
        golden = GoldenReference.from_arrays(found[0])
        golden_id = found[1].get("golden_id", "unknown")
        spec = product_spec(manifest.product)
        rkey = run_key(attrs["scan_fingerprint"], detector, golden_id, spec)
        insp = inspect_part(xyz, angles, golden, spec, edge_rows=edge_rows)
        ids = {"lot_id": manifest.lot_id, "part_id": manifest.part_id, "detector": key}
        defect_rows = [{**ids, "defect_id": i + 1, **d.to_dict(), "run_key": rkey}
                       for i, d in enumerate(insp.defects)]
        hole_rows = [{**ids, **h.to_dict(), "run_key": rkey} for h in insp.holes]
        row = {**ids, "product": manifest.product, "frames": manifest.frames,
               "valid_fraction": attrs.get("valid_fraction"),
               "diameter_mm": insp.form.diameter_mm, "height_mm": insp.form.height_mm,
               "roundness_mm": insp.form.roundness_mm, "n_defects": len(insp.defects),
               "verdict": insp.verdict.verdict, "error": None,
               "reasons": "; ".join(insp.verdict.reasons) or None,
               "notes": "; ".join(insp.verdict.notes) or None,
               "registration_fitness": insp.registration.fitness,
               "registration_rmse_mm": insp.registration.inlier_rmse_mm,
               "noise_mm": insp.noise_mm, "inspected_fraction": insp.inspected_fraction,
               "source": str(reader.source),
               "inputs_sha256": attrs.get("inputs_sha256"), "code_version": code_version(),
               "run_key": rkey, "golden_id": golden_id,
               "golden": (attrs["scan_fingerprint"] in found[1].get("fingerprints", ())
                          or str(reader.source) in found[1].get("sources", ()))}
        image = render_defect_map(insp.dev_mm, insp.labels, insp.defects, insp.arc_mm_per_frame,
                                  insp.z_step_mm, angle_deg=np.degrees(golden.angle_rad),
                                  z_mm=golden.z_mm, tolerance_mm=min(
                                      r.max_depth_mm for r in spec.defects.values()))
        made.committed()
        write_map(results, key, manifest.lot_id, manifest.part_id, image)
    except Exception as exc:  # the part is a row with its reason; the lot goes on
        if made is not None:
            made.settle()
        row = {**_error_row(manifest, reader, key, f"{type(exc).__name__}: {exc}"),
               "run_key": rkey}
        defect_rows, hole_rows = [], []
    except BaseException:  # interrupted: the store is committed or gone, not half-written
        if made is not None:
            made.settle()
        raise
    lot, part = row["lot_id"], row["part_id"]
    # The old run's rows stay until the new parts row (the commit point)
    # lands, then go: a kill between any two writes leaves the committed
    # view whole, the old run's or the new one's.
    old_key = state.row.get("run_key") if state.row else None
    keep = old_key if old_key != rkey else None
    try:
        upsert_part_rows(results, "defects", key, lot, [part], defect_rows, keep_run_key=keep)
        upsert_part_rows(results, "holes", key, lot, [part], hole_rows, keep_run_key=keep)
        upsert_part_rows(results, "parts", key, lot, [part], [row])
        for table in ("defects", "holes"):
            prune_part_rows(results, table, key, lot, part, rkey)
    except OSError as exc:  # a full or failing disk: this part's rows are not written
        first = f"; before that: {row['error']}" if row.get("error") else ""
        return PartResult(lot, part, "error", f"results not written: {exc}{first}", 0)
    return PartResult(lot, part, row["verdict"], row["error"], int(row.get("n_defects") or 0),
                      reason=_first_reason(row))


def _first_reason(row: dict) -> str | None:
    reasons = row.get("reasons") if row.get("verdict") == "fail" else None
    return reasons.split("; ")[0] if reasons else None


def lot_limits(parts: list[dict]):
    products = Counter(p["product"] for p in parts if p.get("product"))
    if len(products) != 1:  # none known, or a mixed lot: no one set of limits
        return None
    try:
        return product_limits(product_spec(next(iter(products))))
    except (FileNotFoundError, ValueError):
        return None


def update_lots(results: str | Path, detector: str, lot_ids: set[str]) -> list[str]:
    """Recompute each lot's ``lots`` row from its committed rows (written
    only where it changed). Returns the problems of lots that could not be
    summarised (an unwritable disk): their old row, if any, stays, and its
    ``parts_digest`` no longer matches."""
    problems = []
    for lot in sorted(lot_ids):
        try:
            _update_lot(results, detector, lot)
        except OSError as exc:
            problems.append(f"lot {lot}: summary not written: {exc}")
    return problems


def _update_lot(results: str | Path, detector: str, lot: str) -> None:
    parts = read_partition(results, "parts", detector, lot).to_pylist()
    defects = read_committed(results, "defects", detector, lot).to_pylist()
    holes = read_committed(results, "holes", detector, lot).to_pylist()
    row = lot_row(lot, detector, parts, defects, holes, lot_limits(parts))
    replace_partition(results, "lots", detector, lot, [row])
