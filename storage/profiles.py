"""Profile stores: ``RESULTS/profiles/<detector>/<lot_id>/<part_id>.zarr``.

A part's store is built under a staging name beside its final one. Arrays
are chunked ``frames_per_chunk`` frames along axis 0 (``stereolaser.profiles/2``;
``/1`` stores, one frame per chunk, still read): one block task writes each
chunk whole, so a part is tens of objects. The store is renamed into place,
with ``complete: true`` in its attributes, only when every block and the
vibration correction are written. A reader that finds a store without
``complete`` treats it as absent.
"""
from __future__ import annotations

import fcntl
import os
import re
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Iterator
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from schemas.canonical import canonical_json
from schemas.formats import FRAME_INFO_FIELDS, PROFILES_FORMAT, PROFILES_FORMATS_READ
from storage.atomic import interrupts_deferred
from storage.chunks import FrameChunks
from storage.fs import Root, as_root

#: Frames per chunk of a new store: a 2500-frame part is 10 chunks an array
#: (50 objects), each about 9 MB of ``xyz`` before compression at the
#: thesis's 3008 rows.
FRAMES_PER_CHUNK = 256

#: Where the per-part commit locks live (``RESULTS/locks/profiles/...``), outside
#: the profile stores.
LOCKS = "locks"

#: name -> (trailing shape builder, dtype, fill)
_ARRAYS = {
    "xyz": (lambda rows: (rows, 3), "float32", np.nan),
    "flags": (lambda rows: (rows,), "uint16", 0),
    "u_rect": (lambda rows: (rows, 2), "float32", np.nan),
    "frame_info": (lambda rows: (len(FRAME_INFO_FIELDS),), "float64", np.nan),
    # rows a profile point's surface goes on past it into a gap (a hole's
    # edge, below the row step: stages.frame.profile.gap_edges); NaN elsewhere
    "edge_rows": (lambda rows: (rows,), "float32", np.nan),
}


def _profile_parts(detector: str, lot_id: str, part_id: str) -> tuple[str, ...]:
    return ("profiles", detector, lot_id, f"{part_id}.zarr")


def profile_path(results: str | os.PathLike | Root, detector: str, lot_id: str,
                 part_id: str) -> Path | str:
    """Where a part's store is: a ``Path`` under a local root, else a URL."""
    return as_root(results).show(*_profile_parts(detector, lot_id, part_id))


#: Seconds ``abort`` waits for frame writes already under way to finish.
ABORT_WAIT_S = 60.0


def _staging_name(part_id: str) -> str:
    return f".staging-{part_id}-{uuid.uuid4().hex[:8]}.zarr"


def _is_staging_of(name: str, part_id: str) -> bool:
    return re.fullmatch(rf"\.staging-{re.escape(part_id)}-[0-9a-f]{{8}}\.zarr", name) is not None


def hold_staging(path: str | os.PathLike) -> int | None:
    """Hold an exclusive lock on a local staging folder for as long as this
    process lives (or until ``release_staging``): the mark that it is being
    written, which the kernel drops when the process dies."""
    fd = os.open(path, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def release_staging(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


def remove_if_stale(root: Root, *parts: str) -> bool:
    """Remove a local staging folder that no live process holds (one a
    killed run left); one being written, by this run or another, stays.
    Nothing is removed under an object store, which has no such lock."""
    if not root.local:
        return False
    try:
        fd = os.open(root.path(*parts), os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # held: a run is writing it
        os.close(fd)
        return False
    try:
        root.remove_tree(*parts)
    finally:
        os.close(fd)
    return True


class WriterClosed(RuntimeError):
    """A write to a store that was aborted (the run was stopped)."""


class _WriteGate:
    """Counts writes under way, so that ``abort`` removes a staged store only
    after them, and refuses any write that starts later: frame tasks still
    running on other threads when a run is interrupted would otherwise make
    the staging folder again after it was removed."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._busy = 0
        self.closed = False

    @contextmanager
    def writing(self) -> Iterator[None]:
        with self._cond:
            if self.closed:
                raise WriterClosed("the profile store was aborted")
            self._busy += 1
        try:
            with interrupts_deferred():
                yield
        finally:
            with self._cond:
                self._busy -= 1
                self._cond.notify_all()

    def close(self, timeout_s: float) -> None:
        with self._cond:
            self.closed = True
            self._cond.wait_for(lambda: self._busy == 0, timeout_s)


def _compressor() -> BloscCodec:
    return BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")


class ProfileWriter:
    """Stage one part's profile store; block tasks call :meth:`write_block`."""

    def __init__(self, results: str | os.PathLike | Root, detector: str, lot_id: str,
                 part_id: str, frames: int, rows: int, block: int | None = None):
        self.root = as_root(results)
        self.final_parts = _profile_parts(detector, lot_id, part_id)
        self.final = self.root.show(*self.final_parts)
        self.part_id = part_id
        self.staging_parts = self.final_parts[:-1] + (_staging_name(part_id),)
        self.staging = self.root.show(*self.staging_parts)
        self.frames, self.rows = frames, rows
        self.block = max(1, min(int(block or FRAMES_PER_CHUNK), int(frames)))
        self._arrays: dict | None = None
        self._chunks: dict = {}
        self._gate = _WriteGate()
        self._held: int | None = None

    def __getstate__(self) -> dict:
        # Open arrays, the gate and the lock stay in the process that made them.
        return {**self.__dict__, "_arrays": None, "_chunks": {}, "_gate": None, "_held": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._gate = _WriteGate()

    def remove_stale(self) -> list[str]:
        """Remove staged stores of this part left by runs that were killed."""
        folder = self.final_parts[:-1]
        return [name for name in self.root.children(*folder)
                if _is_staging_of(name, self.part_id) and name != self.staging_parts[-1]
                and remove_if_stale(self.root, *folder, name)]

    def open(self, attrs: dict) -> "ProfileWriter":
        with interrupts_deferred():
            return self._open(attrs)

    def _open(self, attrs: dict) -> "ProfileWriter":
        self.root.makedirs(*self.final_parts[:-1])
        self.remove_stale()
        # The staging folder is held before anything goes into it: another
        # run's remove_stale takes an unheld one for a killed run's.
        if self.root.local:
            self.root.makedirs(*self.staging_parts)
            self._held = hold_staging(self.root.path(*self.staging_parts))
        root = zarr.open_group(self.root.zarr_store(*self.staging_parts), mode="w-")
        for name, (shape, dtype, fill) in _ARRAYS.items():
            tail = shape(self.rows)
            root.create_array(name, shape=(self.frames,) + tail, chunks=(self.block,) + tail,
                              dtype=dtype, fill_value=fill, compressors=[_compressor()])
        root.attrs.update({"format": PROFILES_FORMAT, "complete": False,
                           "frames_per_chunk": self.block,
                           "frame_info_fields": list(FRAME_INFO_FIELDS), **attrs})
        return self

    def _root(self, mode: str = "r+") -> zarr.Group:
        return zarr.open_group(self.root.zarr_store(*self.staging_parts,
                                                    read_only=mode == "r"), mode=mode)

    def write_block(self, start: int, values: dict[str, np.ndarray]) -> None:
        """The chunk of each array named in ``values`` that begins at frame
        ``start`` (a multiple of ``block``), whole: ``values[name]`` holds
        its frames (the last chunk's may be fewer). Each chunk has one
        writer, the block task that owns it (see ``storage.chunks``)."""
        if start % self.block:
            raise ValueError(f"a block starts at a multiple of {self.block}, not {start}")
        with self._gate.writing():
            self._write_block(start, values)

    def _write_block(self, start: int, values: dict[str, np.ndarray]) -> None:
        if self._arrays is None:
            root = self._root()
            self._arrays = {name: root[name] for name in _ARRAYS}
            self._chunks = {name: FrameChunks.for_array(self.root, self.staging_parts + (name,),
                                                        array)
                            for name, array in self._arrays.items()}
        for name, value in values.items():
            chunks = self._chunks.get(name)
            if chunks is not None:
                chunks.write_chunk(start // self.block, value)
            else:
                self._arrays[name][start:start + len(value)] = value

    def read(self, name: str, sel=slice(None)) -> np.ndarray:
        return self._root("r")[name][sel]

    def write(self, name: str, sel, value: np.ndarray) -> None:
        with self._gate.writing():
            self._root()[name][sel] = value

    def add_array(self, name: str, value: np.ndarray) -> None:
        with self._gate.writing():
            self._root().create_array(name, data=value, chunks=value.shape,
                                      compressors=[_compressor()])

    def commit(self, attrs: dict, same_as: tuple[str, ...] = ()) -> Path | str:
        """Put the staged store in place, complete, with ``attrs`` added.

        Under a lock per part, so that two runs committing the same part at
        once go one after the other; where the store already in place is
        complete and equals the staged one in every attribute named in
        ``same_as`` (another run made it from the same inputs), it is kept
        and the staged one dropped: swapping it would take the store away,
        for the moment between its two renames, from the run reading it.
        """
        with interrupts_deferred(), self.root.lock(LOCKS, *self.final_parts[:-1], self.part_id):
            root = self._root()
            if same_as and self._in_place_is(dict(root.attrs), same_as):
                self.root.remove_tree(*self.staging_parts)
            else:
                root.attrs.update({**attrs, "complete": True})
                self.root.replace_tree(self.staging_parts, self.final_parts)
        release_staging(self._held)
        self._held = None
        return self.final

    def _in_place_is(self, staged: dict, keys: tuple[str, ...]) -> bool:
        try:
            there = zarr.open_group(self.root.zarr_store(*self.final_parts, read_only=True),
                                    mode="r").attrs
        except Exception:  # absent or unreadable: replace it
            return False
        return bool(there.get("complete")) and all(
            canonical_json(there.get(k)) == canonical_json(staged.get(k)) for k in keys)

    def abort(self) -> None:
        """Remove the staged store, after the writes under way (no later
        write is taken)."""
        self._gate.close(ABORT_WAIT_S)
        self.root.remove_tree(*self.staging_parts)
        release_staging(self._held)
        self._held = None


def blank_array(name: str, frames: int, rows: int) -> np.ndarray:
    """Per-frame array ``name`` of a store of ``frames`` frames as it is
    before any write: its shape, dtype and fill value (a caller that fills
    in what it writes holds what the store holds)."""
    shape, dtype, fill = _ARRAYS[name]
    return np.full((frames, *shape(rows)), fill, dtype)


def open_store(path: str | os.PathLike):
    """A read-only Zarr store for a local path or an fsspec URL."""
    return Root(path).zarr_store(read_only=True)


def open_profiles(path: str | os.PathLike) -> zarr.Group:
    """Open a complete profile store (a path or URL), refusing a staged or
    partial one."""
    try:
        root = zarr.open_group(open_store(path), mode="r")
    except Exception as exc:  # zarr raises several types for a missing node
        raise FileNotFoundError(f"{path}: no {PROFILES_FORMAT} store ({exc})") from exc
    if root.attrs.get("format") not in PROFILES_FORMATS_READ or not root.attrs.get("complete"):
        raise FileNotFoundError(f"{path}: not a complete {PROFILES_FORMAT} store")
    return root


#: Whole-store reads decode many chunks per batch and keep more requests in
#: flight (a 2500-frame part's ``xyz`` read in about half the time).
_BULK_READ = {"codec_pipeline.batch_size": 64, "async.concurrency": 64}


def read_whole(root: zarr.Group, name: str, path: str | os.PathLike | None = None,
               threads: int = 4) -> np.ndarray:
    """All of one array of an open store.

    With the store's ``path``, chunks (blocks of frames, or single frames
    in a ``/1`` store) are read and decoded as objects on ``threads``
    threads (``storage.chunks``; numcodecs releases the GIL).
    """
    array = root[name]
    chunks = (FrameChunks.for_array(as_root(str(path)), (name,), array)
              if path is not None else None)
    if chunks is None:
        with zarr.config.set(_BULK_READ):
            return array[...]
    out = np.empty(array.shape, array.dtype)
    b = chunks.block

    def one(j: int) -> None:
        value = chunks.read_chunk(j)
        n = min(b, array.shape[0] - j * b)
        out[j * b:j * b + n] = chunks.fill if value is None else value[:n]

    with ThreadPoolExecutor(max(1, threads)) as pool:
        list(pool.map(one, range(chunks.chunks)))
    return out
