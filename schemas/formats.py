"""The versions of the product's two Zarr layouts, and what each version means.

``stereolaser.archive``: a Zarr v3 scan archive (``storage.archive``).

- ``/1``: one chunk per frame, each frame's CRC-32 (zlib) of its samples
  recorded at ingest.
- ``/2``: the same layout; the recorded checksum is CRC-32C (Castagnoli,
  computed in hardware by ``google-crc32c``), which the scan's attributes
  also name (``"checksum": "crc32c"``). Frames are stored with zstd at
  level 1 (the codec is each array's own metadata, so any level reads).

``stereolaser.profiles``: a part's profile store (``storage.profiles``).

- ``/1``: every array chunked one frame per chunk.
- ``/2``: chunked ``block`` frames per chunk (the attribute
  ``frames_per_chunk``): a part is tens of objects, written by one block
  task each. The arrays, their shapes, dtypes and meanings are unchanged.

Readers accept every version listed in ``*_READ``; writers write the first.
"""
from __future__ import annotations

ARCHIVE_FORMAT = "stereolaser.archive/2"
ARCHIVE_FORMATS_READ = ("stereolaser.archive/2", "stereolaser.archive/1")
#: The frame checksum each archive version records (an older archive keeps
#: its own when scans are added to it).
ARCHIVE_CHECKSUM = {"stereolaser.archive/1": "crc32", "stereolaser.archive/2": "crc32c"}
#: What a scan folder's frames are checksummed with when read.
FRAME_CHECKSUM = "crc32c"

PROFILES_FORMAT = "stereolaser.profiles/2"
PROFILES_FORMATS_READ = ("stereolaser.profiles/2", "stereolaser.profiles/1")
