"""The versions of the product's two Zarr layouts, and what each version means.

``stereolaser.archive``: a Zarr v3 scan archive (``storage.scans.archive``).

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

The store's attribute ``scan_plane`` (``SCAN_PLANE_ATTR``; absent in
stores made before it, which read as they are) is the laser plane the
scan's frames shared as their prior (``stages.frame.laserplane.ScanPlane``:
``plane`` the unit normal and offset in the rectified left frame as in
``frame_info``, ``frames`` the sample frames with a plane, ``agree`` those
whose own plane agreed with it, ``held`` the median share of a sample
frame's points within the tolerance), or null where there was none.

Readers accept every version listed in ``*_READ``; writers write the first.

The other stores are one version each: ``stereolaser.golden/1`` (a product's
golden part, ``storage.golden``), ``stereolaser.model/1`` and
``stereolaser.trainset/1`` (learned detectors and their training sets,
``storage.models``). A model's ``window`` (``model.json``) may lack the
fields ``frame``, ``mirror``, ``apply_flags`` and ``min_correction_px``:
such an artifact predates them and is read as trained, on grid windows
over every row
(``stages.frame.detect.learned.LEGACY_WINDOW``), so the version stays.
``frame_info`` is the profile store's per-frame scalars
in one array, its columns named by ``FRAME_INFO_FIELDS`` (also written to the
store's ``frame_info_fields`` attribute).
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

#: The profile store's attribute holding the scan's laser plane.
SCAN_PLANE_ATTR = "scan_plane"

GOLDEN_FORMAT = "stereolaser.golden/1"
MODEL_FORMAT = "stereolaser.model/1"
TRAINSET_FORMAT = "stereolaser.trainset/1"

#: The per-frame scalars of a profile store, packed in one array (each array
#: written costs a chunk write per block): the laser plane (unit normal and
#: offset in the rectified left frame), the vibration reference (radial x of
#: the top band, the top edge's row, its depth) and the two input frames'
#: checksums.
FRAME_INFO_FIELDS = ("plane_nx", "plane_ny", "plane_nz", "plane_d_mm",
                     "ref_x_mm", "ref_edge_row_px", "ref_depth_mm", "crc_left", "crc_right")


def _columns(first: str, last: str) -> slice:
    return slice(FRAME_INFO_FIELDS.index(first), FRAME_INFO_FIELDS.index(last) + 1)


#: Column ranges of ``frame_info`` by meaning.
FRAME_INFO_PLANE = _columns("plane_nx", "plane_d_mm")
FRAME_INFO_REFERENCE = _columns("ref_x_mm", "ref_depth_mm")
FRAME_INFO_CHECKSUMS = _columns("crc_left", "crc_right")
