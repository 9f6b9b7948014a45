"""Whole-chunk reads and writes of frame-block chunks, past Zarr's machinery.

The frame flow reads two image chunks per frame and writes the profile
store a block of frames at a time. Through Zarr 3's synchronous API each
chunk goes through one event-loop thread shared by every thread of the
process, which serialises the frame tasks of the threaded scheduler and
costs a few milliseconds a chunk. For arrays chunked along the frame axis
only (``(block, *shape[1:])``: one frame per chunk in a scan archive, a block
of frames in a profile store), a chunk is one object at a known key:
``FrameChunks`` reads and writes those objects itself, with the array's own
codecs (numcodecs' zstd and blosc, which release the GIL). The stored bytes stay a valid Zarr v3 array: Zarr
reads what is written here and the other way round (tests hold both ways).

Arrays of any other layout (sharded, filtered, other codecs or key encodings)
are not handled: ``FrameChunks.for_array`` returns ``None`` and callers keep
using Zarr.
"""
from __future__ import annotations

import errno
import os

import numpy as np
from numcodecs import Blosc, Zstd

from storage.fs import Root

_SHUFFLE = {"noshuffle": Blosc.NOSHUFFLE, "shuffle": Blosc.SHUFFLE,
            "bitshuffle": Blosc.BITSHUFFLE}


def _name(value) -> str:
    return str(getattr(value, "value", value))


class FrameChunks:
    """The one-frame chunks of a Zarr v3 array in a ``Root`` folder.

    Parameters
    ----------
    root:
        The root the array's folder is under.
    parts:
        The array's folder below ``root``.
    shape, dtype:
        The array's shape ``(frames, ...)`` and data type.
    block:
        Frames per chunk (the last chunk is stored whole, padded with
        ``fill`` past the last frame, as Zarr does).
    codec:
        A numcodecs codec (``Zstd`` or ``Blosc``) equal to the array's.
    fill:
        The array's fill value (what Zarr returns for a missing chunk).
    """

    def __init__(self, root: Root, parts: tuple[str, ...], shape: tuple[int, ...],
                 dtype: np.dtype, codec, fill, block: int = 1):
        self.root = root
        self.parts = tuple(parts)
        self.frame_shape = tuple(int(n) for n in shape[1:])
        self.frames = int(shape[0])
        self.dtype = np.dtype(dtype).newbyteorder("<")
        self.codec = codec
        self.fill = fill
        self.block = int(block)
        self._tail = ("0",) * len(self.frame_shape)
        self._dirs: set[str] = set()

    @classmethod
    def for_array(cls, root: Root, parts: tuple[str, ...], array) -> "FrameChunks | None":
        """``FrameChunks`` for ``array`` (a ``zarr.Array`` at ``root/parts``),
        or ``None`` when its layout is not the plain one handled here."""
        try:
            meta = array.metadata
            if meta.zarr_format != 3:
                return None
            enc = meta.chunk_key_encoding
            if type(enc).__name__ != "DefaultChunkKeyEncoding" or enc.separator != "/":
                return None
            chunks = tuple(meta.chunk_grid.chunk_shape)
            if chunks[1:] != tuple(array.shape[1:]) or chunks[0] < 1:
                return None
            codecs = list(meta.codecs)
            if len(codecs) != 2 or type(codecs[0]).__name__ != "BytesCodec":
                return None
            endian = codecs[0].endian
            if endian is not None and _name(endian) != "little":
                return None
            comp = codecs[1]
            kind = type(comp).__name__
            if kind == "ZstdCodec":
                codec = Zstd(level=comp.level, checksum=comp.checksum)
            elif kind == "BloscCodec":
                codec = Blosc(cname=_name(comp.cname), clevel=comp.clevel,
                              shuffle=_SHUFFLE[_name(comp.shuffle)],
                              blocksize=comp.blocksize or 0)
            else:
                return None
            return cls(root, parts, array.shape, array.dtype, codec, meta.fill_value,
                       block=chunks[0])
        except (AttributeError, KeyError, TypeError, ValueError):
            return None

    @property
    def chunks(self) -> int:
        """How many chunks the array has."""
        return -(-self.frames // self.block)

    def key(self, j: int) -> tuple[str, ...]:
        """The object of chunk ``j`` (frames ``j * block`` on), below ``root``."""
        return self.parts + ("c", str(int(j))) + self._tail

    def read_chunk(self, j: int) -> np.ndarray | None:
        """Chunk ``j`` (``(block, ...)``, padding included), or ``None`` when
        it is not there. Raises ``ValueError`` for a chunk that does not
        decode to the chunk's size."""
        data = self._get(self.key(j))
        if data is None:
            return None
        raw = self.codec.decode(data)
        flat = np.frombuffer(raw, dtype=self.dtype)
        shape = (self.block,) + self.frame_shape
        n = int(np.prod(shape))
        if flat.size != n:
            raise ValueError(f"chunk holds {flat.size} samples, a chunk has {n}")
        return flat.reshape(shape).astype(self.dtype.newbyteorder("="), copy=False)

    def read(self, k: int) -> np.ndarray | None:
        """Frame ``k`` (one-frame chunks), or ``None`` when its chunk is not
        there; see ``read_chunk``."""
        if self.block != 1:
            raise ValueError(f"read(k) needs one-frame chunks; these hold {self.block}")
        chunk = self.read_chunk(k)
        return None if chunk is None else chunk[0]

    def write_chunk(self, j: int, value: np.ndarray) -> None:
        """Chunk ``j``, whole: ``value`` holds its frames (the last chunk's
        may be fewer: it is padded with ``fill``). No partial write is ever
        visible: a staged store is committed as a whole (``storage.fs``)."""
        n = min(self.block, self.frames - j * self.block)
        value = np.asarray(value)
        arr = np.empty((self.block,) + self.frame_shape, dtype=self.dtype)
        arr[:n] = np.broadcast_to(value, (n,) + self.frame_shape)
        if n < self.block:
            arr[n:] = self.fill
        self._put(self.key(j), self.codec.encode(arr))

    def write(self, k: int, value: np.ndarray) -> None:
        """Frame ``k``'s chunk (one-frame chunks), whole; see ``write_chunk``."""
        if self.block != 1:
            raise ValueError(f"write(k) needs one-frame chunks; these hold {self.block}")
        self.write_chunk(k, np.asarray(value)[None])

    # -- bytes ----------------------------------------------------------------
    def _get(self, parts: tuple[str, ...]) -> bytes | None:
        if self.root.local:
            try:
                with open(self.root.path(*parts), "rb") as f:
                    return f.read()
            except FileNotFoundError:
                return None
        return self.root.read_bytes(*parts)

    def _put(self, parts: tuple[str, ...], data: bytes) -> None:
        if not self.root.local:
            self.root.fs.pipe_file(self.root.path(*parts), data)
            return
        path = self.root.path(*parts)
        folder = os.path.dirname(path)
        if folder not in self._dirs:
            os.makedirs(folder, exist_ok=True)
            self._dirs.add(folder)
        try:
            with open(path, "wb") as f:
                f.write(data)
        except OSError as exc:
            if exc.errno == errno.ENOENT:  # the folder went away: make it again
                self._dirs.discard(folder)
                os.makedirs(folder, exist_ok=True)
                with open(path, "wb") as f:
                    f.write(data)
            else:
                raise
