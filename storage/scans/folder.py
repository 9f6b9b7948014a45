"""A rig's scan folder (``stereolaser.scan/1``): reading it, and writing one.

``<scan_dir>/scan.json`` is the manifest; ``left/`` and ``right/`` hold the
frames as ``%06d.png``, ``.tif`` or ``.tiff``. ``ScanFolder`` reads one;
``ScanFolderWriter`` assembles one in a staging folder beside its
destination and renames it into place when every frame is on disk, so a
reader never finds a half-written scan under its final name (frames may be
written from many tasks at once). A simulated scan also carries its ground
truth (``read_truth``).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zarr

from schemas.calibration import StereoCalibration
from schemas.errors import SchemaError
from schemas.scan import CAMERAS, ScanManifest, parse_manifest, readable_ids
from storage.atomic import interrupts_deferred
from storage.errors import FrameError, ImageError, ScanError
from storage.images import frame_header, read_image, write_image
from storage.scans.check import DEFAULT_THREADS, Problem, _Reader, _runs, _schema_error

_FRAME_FILE = re.compile(r"^(\d{6,})\.(png|tif|tiff)$", re.IGNORECASE)
_IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


def _read_json(path: str, scan: str, what: str) -> object:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise ScanError(scan, f"{what} not found", path) from None
    except OSError as exc:
        raise ScanError(scan, f"cannot read {what}: {exc.strerror or exc}", path) from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScanError(scan, f"{what} is not valid JSON: {exc}", path) from exc


def load_manifest(scan_dir: str | os.PathLike) -> ScanManifest:
    """Parse ``<scan_dir>/scan.json``, reading ``calibration_file`` (relative to
    ``scan_dir``) when the calibration is not inline.

    Raises
    ------
    ScanError
        Naming ``scan.json`` or the calibration file, and what is wrong.
    """
    scan_dir = os.path.normpath(os.fspath(scan_dir))
    path = os.path.join(scan_dir, "scan.json")
    obj = _read_json(path, scan_dir, "scan.json")
    calibration = None
    if isinstance(obj, dict) and "calibration" not in obj and obj.get("calibration_file"):
        name = obj["calibration_file"]
        if not isinstance(name, str):
            raise ScanError(scan_dir, "calibration_file: expected a path string", path)
        cal_path = os.path.normpath(os.path.join(scan_dir, name))
        cal_obj = _read_json(cal_path, scan_dir, f"calibration_file {name!r}")
        try:
            calibration = StereoCalibration.from_dict(cal_obj, cal_path)
        except SchemaError as exc:
            raise _schema_error(scan_dir, cal_path, exc) from exc
    try:
        return parse_manifest(obj, path, calibration)
    except SchemaError as exc:
        raise _schema_error(scan_dir, path, exc) from exc


class ScanFolder(_Reader):
    """A rig's scan folder: ``scan.json``, ``left/%06d.png|.tif|.tiff``, ``right/...``.

    The manifest is read on first use (a bad one raises ``ScanError`` then, so
    a folder can always be opened and its problems listed); the frame listing
    is taken once.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = os.path.normpath(os.fspath(path))
        self.source = self.path
        self._manifest: ScanManifest | None = None
        self._listing: dict[str, tuple[dict[int, list[str]], list[str]] | None] | None = None

    def __repr__(self) -> str:
        return f"ScanFolder({self.path!r})"

    @property
    def manifest(self) -> ScanManifest:
        if self._manifest is None:
            self._manifest = load_manifest(self.path)
        return self._manifest

    def ids(self) -> dict[str, str]:
        try:
            return {"part_id": self.manifest.part_id, "lot_id": self.manifest.lot_id}
        except ScanError:
            pass
        try:
            return readable_ids(_read_json(os.path.join(self.path, "scan.json"), self.path,
                                           "scan.json"))
        except ScanError:
            return {}

    def _files(self, camera: str) -> tuple[dict[int, list[str]], list[str]] | None:
        """Frame files by index and misnamed image files, or None without a folder."""
        if self._listing is None:
            listing = {}
            for cam in CAMERAS:
                try:
                    names = sorted(os.listdir(os.path.join(self.path, cam)))
                except (FileNotFoundError, NotADirectoryError):
                    listing[cam] = None
                    continue
                files: dict[int, list[str]] = {}
                misnamed = []
                for name in names:
                    match = _FRAME_FILE.match(name)
                    if match and match.group(1) == f"{int(match.group(1)):06d}":
                        files.setdefault(int(match.group(1)), []).append(name)
                    elif name.lower().endswith(_IMAGE_SUFFIXES) and not name.startswith("."):
                        misnamed.append(name)
                listing[cam] = (files, misnamed)
            self._listing = listing
        return self._listing[camera]

    def frame_path(self, camera: str, k: int) -> str:
        """The file holding frame ``k`` (the expected ``%06d.png`` if none does)."""
        entry = self._files(camera)
        if entry is not None and k in entry[0]:
            return os.path.join(self.path, camera, entry[0][k][0])
        return os.path.join(self.path, camera, f"{k:06d}.png")

    def available(self, camera: str) -> list[int]:
        entry = self._files(camera)
        return [] if entry is None else sorted(k for k in entry[0] if k < self.manifest.frames)

    def fingerprint(self) -> str:
        """What the scan is, cheaply: a hash of ``scan.json`` (and its
        calibration file) and every frame file's name, size and mtime. A
        rerun that finds the same fingerprint has the same inputs; a frame
        rewritten in place changes its mtime and so the fingerprint."""
        h = hashlib.sha256()
        names = ["scan.json"]
        cal = self.manifest.calibration_file
        if cal:
            names.append(cal)
        for name in names:
            with open(os.path.join(self.path, name), "rb") as fh:
                h.update(name.encode() + b"\0" + fh.read() + b"\0")
        for cam in CAMERAS:
            entry = self._files(cam)
            for k, files in sorted((entry[0] if entry else {}).items()):
                for name in files:
                    st = os.stat(os.path.join(self.path, cam, name))
                    h.update(f"{cam}/{name}:{st.st_size}:{st.st_mtime_ns}\n".encode())
        return h.hexdigest()

    def read(self, camera: str, k: int) -> np.ndarray:
        """Frame ``k`` of ``camera`` as a 2D uint8/uint16 array; ``FrameError``
        names the file when it is missing or cannot be used."""
        self._check_index(camera, k)
        path = self.frame_path(camera, k)
        try:
            return read_image(path)
        except ImageError as exc:
            raise FrameError(self.source, camera, k, path, exc.message) from exc

    def frame_headers(self, threads: int = DEFAULT_THREADS
                      ) -> tuple[dict[str, dict[int, tuple]], list[Problem]]:
        """Each available frame's (shape, dtype) as its file's header gives
        it, by camera, and the frames whose header cannot be read (no pixel
        is decoded)."""
        seen: dict[str, dict[int, tuple]] = {cam: {} for cam in CAMERAS}
        failed: list[Problem] = []

        def one(cam: str, k: int) -> None:
            try:
                seen[cam][k] = frame_header(self.frame_path(cam, k))
            except ImageError as exc:
                failed.append(Problem(self.source, cam, k, exc.path, exc.message))

        with ThreadPoolExecutor(max(1, threads)) as pool:
            list(pool.map(lambda job: one(*job),
                          [(cam, k) for cam in CAMERAS for k in self.available(cam)]))
        failed.sort(key=lambda p: (CAMERAS.index(p.camera), p.frame))
        return seen, failed

    def check_structure(self) -> list[Problem]:
        """Manifest, camera folders, missing, extra and misnamed frame files
        (no image is opened)."""
        try:
            n = self.manifest.frames
        except ScanError as exc:
            return [Problem.from_error(exc)]
        problems = []
        for cam in CAMERAS:
            folder = os.path.join(self.path, cam)
            entry = self._files(cam)
            if entry is None:
                problems.append(Problem(self.source, cam, None, folder, "missing camera folder"))
                continue
            files, misnamed = entry
            problems += [Problem(self.source, cam, None, os.path.join(folder, name),
                                 "image file not named as a frame (%06d.png, .tif or .tiff)")
                         for name in misnamed]
            problems += [Problem(self.source, cam, k, os.path.join(folder, names[0]),
                                 f"{len(names)} files for one frame: {', '.join(names)}")
                         for k, names in sorted(files.items()) if len(names) > 1]
            for first, last in _runs([k for k in range(n) if k not in files]):
                what = ("missing file" if first == last else
                        f"missing files for frames {first} to {last} ({last - first + 1} frames)")
                problems.append(Problem(self.source, cam, first, self.frame_path(cam, first), what))
            for first, last in _runs(sorted(k for k in files if k >= n)):
                what = "extra frame" if first == last else f"extra frames {first} to {last}"
                problems.append(Problem(self.source, cam, first, self.frame_path(cam, first),
                                        f"{what}: the manifest has {n} frames (0..{n - 1})"))
        return problems


#: Folder inside a simulated scan holding its ground truth.
TRUTH_DIR = "truth"


class ScanFolderWriter:
    """Stage a scan folder under ``parent`` and commit it as ``parent/name``.

    Parameters
    ----------
    parent:
        Folder that will hold the scan folder.
    name:
        The scan folder's name (usually the part id).
    manifest:
        What ``scan.json`` will say.
    ext:
        Frame file extension, ``.png`` or ``.tif``.
    """

    def __init__(self, parent: str | os.PathLike, name: str, manifest: ScanManifest,
                 ext: str = ".png"):
        self.parent = Path(parent)
        self.final = self.parent / name
        self.staging = self.parent / f".staging-{name}-{uuid.uuid4().hex[:8]}"
        self.manifest = manifest
        self.ext = ext

    def open(self) -> "ScanFolderWriter":
        if self.final.exists():
            raise FileExistsError(f"{self.final}: a scan is already there")
        for cam in CAMERAS:
            (self.staging / cam).mkdir(parents=True, exist_ok=False)
        return self

    def frame_path(self, camera: str, k: int) -> Path:
        return self.staging / camera / f"{k:06d}{self.ext}"

    def write_frame(self, camera: str, k: int, image: np.ndarray) -> None:
        write_image(self.frame_path(camera, k), image)

    # -- ground truth (simulated scans only) ----------------------------------
    def create_truth(self, description: dict, arrays: dict[str, tuple[tuple, str]]) -> None:
        """Create ``truth/truth.json`` and ``truth/rows.zarr`` with one chunk
        per frame for each ``name: (shape, dtype)``."""
        folder = self.staging / TRUTH_DIR
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "truth.json").write_text(json.dumps(description, indent=1, sort_keys=True))
        with interrupts_deferred():  # see storage.atomic
            root = zarr.open_group(str(folder / "rows.zarr"), mode="w")
            for name, (shape, dtype) in arrays.items():
                fill = np.nan if np.dtype(dtype).kind == "f" else 0
                root.create_array(name, shape=shape, chunks=(1,) + tuple(shape[1:]),
                                  dtype=dtype, fill_value=fill)

    def write_truth(self, k: int, rows: dict[str, np.ndarray]) -> None:
        root = zarr.open_group(str(self.staging / TRUTH_DIR / "rows.zarr"), mode="r+")
        for name, value in rows.items():
            root[name][k] = value

    def commit(self) -> Path:
        """Write ``scan.json`` last and move the scan into place."""
        text = json.dumps(self.manifest.to_dict(), indent=1)
        (self.staging / "scan.json").write_text(text)
        os.replace(self.staging, self.final)
        return self.final

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)


def read_truth(scan_dir: str | os.PathLike) -> tuple[dict, zarr.Group]:
    """The simulator's ground truth beside a scan: its description and the
    per-row arrays (``centre_left`` ... ``points_left``)."""
    folder = Path(scan_dir) / TRUTH_DIR
    path = folder / "truth.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: this scan has no ground truth (not simulated?)")
    return json.loads(path.read_text()), zarr.open_group(str(folder / "rows.zarr"), mode="r")
