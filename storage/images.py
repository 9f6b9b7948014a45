"""Single-channel frame images on disk: PNG (8/16-bit) and TIFF.

Pixels are decoded by OpenCV (TIFF headers are read with tifffile, which needs
no codec for that), except the plain PNG frames a rig or ``simulate`` writes
(``_plain_png``): libdeflate and a numba kernel decode those to the same
samples in about 60 % of OpenCV's time. A PNG's chunk structure (every CRC, ``IEND`` present) is verified before it is
decoded, because a decoder may silently return a truncated file's pixels.
"""
from __future__ import annotations

import os
import struct
import zlib

import cv2
import deflate
import numpy as np
import tifffile

from stages.jit import njit  # numba's, compiled on first call
from storage.atomic import write_bytes_atomic
from storage.errors import ImageError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIFF_SIGNATURES = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
#: Sample types a frame may hold.
FRAME_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16))
#: Samples per pixel of each PNG colour type (a palette decodes to colour).
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}
_IHDR_END = 33  # signature (8) + length (4) + type (4) + IHDR data (13) + CRC (4)


def _kind(head: bytes, path: str) -> str:
    if not head:
        raise ImageError(path, "empty file (0 bytes)")
    if head.startswith(PNG_SIGNATURE):
        return "png"
    if head[:4] in TIFF_SIGNATURES:
        return "tiff"
    raise ImageError(path, f"not a PNG or TIFF file (starts with {head[:8]!r})")


def _png_ihdr(data: bytes, path: str) -> tuple[int, int, int, int]:
    """(width, height, bit depth, channels) from a PNG's IHDR chunk."""
    if len(data) < _IHDR_END or data[12:16] != b"IHDR":
        raise ImageError(path, "truncated or corrupt PNG (no IHDR chunk)")
    if zlib.crc32(data[12:29]) != struct.unpack(">I", data[29:33])[0]:
        raise ImageError(path, "corrupt PNG: CRC mismatch in IHDR chunk")
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    if colour not in _PNG_CHANNELS:
        raise ImageError(path, f"corrupt PNG: unknown colour type {colour}")
    return width, height, depth, _PNG_CHANNELS[colour]


def _verify_png(data: bytes, path: str) -> None:
    """Walk every chunk, checking its CRC, up to ``IEND``."""
    view = memoryview(data)
    pos = len(PNG_SIGNATURE)
    while True:
        if pos + 8 > len(data):
            raise ImageError(path, "truncated PNG (no IEND chunk)")
        length, ctype = struct.unpack(">I4s", view[pos:pos + 8])
        end = pos + 12 + length
        name = ctype.decode("latin-1")
        if end > len(data):
            raise ImageError(path, f"truncated PNG ({name} chunk at byte {pos} cut short, "
                                   "no IEND chunk)")
        if zlib.crc32(view[pos + 4:end - 4]) != struct.unpack(">I", view[end - 4:end])[0]:
            raise ImageError(path, f"corrupt PNG: CRC mismatch in {name} chunk at byte {pos}")
        if ctype == b"IEND":
            return
        pos = end


#: Chunks a PNG decoded by ``_plain_png`` may hold: none of them changes the
#: samples a decoder returns (transparency, gamma, significant bits, a
#: palette or colour profile send it to OpenCV).
_PLAIN_CHUNKS = frozenset({b"IHDR", b"IDAT", b"IEND", b"tEXt", b"zTXt", b"iTXt", b"tIME",
                           b"pHYs"})


def _plain_png(data: bytes) -> np.ndarray | None:
    """The samples of a verified (``_verify_png``) grayscale, 8- or 16-bit,
    non-interlaced PNG whose rows are all filtered ``None`` or ``Sub`` (what
    OpenCV and the rig write), as (rows, cols) uint8 or native uint16; None
    for any other PNG (OpenCV decodes it), including one whose data does not
    inflate to exactly its rows.

    ``Sub`` stores each byte less the byte one pixel before it, modulo 256:
    undone row by row in numba (numpy's running sum along rows takes as
    long as the inflate).
    """
    width, height, depth, colour, method, filtering, interlace = struct.unpack(
        ">IIBBBBB", data[16:29])
    if colour != 0 or depth not in (8, 16) or method or filtering or interlace:
        return None
    idat = []
    view = memoryview(data)
    pos = len(PNG_SIGNATURE)
    while True:
        length, ctype = struct.unpack(">I4s", view[pos:pos + 8])
        if ctype not in _PLAIN_CHUNKS:
            return None
        if ctype == b"IDAT":
            idat.append(view[pos + 8:pos + 8 + length])
        elif ctype == b"IEND":
            break
        pos += 12 + length
    bpp = depth // 8
    stride = 1 + width * bpp
    size = height * stride
    try:  # one byte more: a stream that inflates to more than the rows is seen
        raw = deflate.zlib_decompress(b"".join(idat), size + 1)
    except deflate.DeflateError:
        return None
    if len(raw) != size:
        return None
    rows = np.frombuffer(raw, np.uint8).reshape(height, stride)
    if np.any(rows[:, 0] > 1):
        return None
    pix = np.empty((height, width * bpp), np.uint8)
    _unfilter_sub(rows, bpp, pix)
    if depth == 8:
        return pix
    return pix.view(">u2").astype(np.uint16)


@njit(cache=True, nogil=True)
def _unfilter_sub(rows, bpp, out):
    # Each row: its filter byte (0 None, 1 Sub), then its bytes; a Sub byte
    # is the difference to the byte ``bpp`` before it, modulo 256.
    for r in range(rows.shape[0]):
        if rows[r, 0] == 0:
            for c in range(out.shape[1]):
                out[r, c] = rows[r, c + 1]
            continue
        for c in range(min(bpp, out.shape[1])):
            out[r, c] = rows[r, c + 1]
        for c in range(bpp, out.shape[1]):
            out[r, c] = (rows[r, c + 1] + out[r, c - bpp]) & 0xFF


def _check_header(width: int, height: int, depth: int, channels: int, path: str) -> None:
    if width == 0 or height == 0:
        raise ImageError(path, f"empty image ({width}x{height} px)")
    if channels != 1:
        raise ImageError(path, f"colour image ({channels} channels); expected single-channel "
                               "grayscale")
    if depth not in (8, 16):
        raise ImageError(path, f"bit depth {depth}; expected 8 or 16")


def _check_array(image: np.ndarray, path: str) -> np.ndarray:
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise ImageError(path, f"expected one single-channel image, got shape {image.shape}"
                               + (" (colour image)" if image.ndim == 3 else ""))
    if image.size == 0:
        raise ImageError(path, f"empty image (shape {image.shape})")
    if image.dtype not in FRAME_DTYPES:
        raise ImageError(path, f"sample type {image.dtype}; expected 8- or 16-bit unsigned")
    return image


def image_header(path: str | os.PathLike) -> tuple[int, int, int, int]:
    """Read only an image's header.

    Parameters
    ----------
    path:
        A PNG or TIFF file.

    Returns
    -------
    (width, height, bit_depth, channels)
        Width and height in px, bits per sample, samples per pixel.

    Raises
    ------
    ImageError
        The file is missing, empty, or not a readable PNG/TIFF header.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(_IHDR_END)
    except OSError as exc:
        raise ImageError(path, f"cannot read: {exc.strerror or exc}") from exc
    if _kind(head, path) == "png":
        return _png_ihdr(head, path)
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            return (int(page.imagewidth), int(page.imagelength), int(page.bitspersample),
                    int(page.samplesperpixel))
    except Exception as exc:  # tifffile raises many types for a bad file
        raise ImageError(path, f"unreadable TIFF header: {exc}") from exc


def frame_header(path: str | os.PathLike) -> tuple[tuple[int, int], np.dtype]:
    """A frame's shape (rows, cols) and sample type from its header alone.

    Raises
    ------
    ImageError
        As ``read_image`` would for the header: missing, unreadable, empty,
        colour, or a bit depth other than 8 or 16.
    """
    path = os.fspath(path)
    width, height, depth, channels = image_header(path)
    _check_header(width, height, depth, channels, path)
    return (height, width), np.dtype(np.uint8 if depth == 8 else np.uint16)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a single-channel 8- or 16-bit PNG or TIFF.

    Parameters
    ----------
    path:
        The image file; its format is told by its first bytes, not its name.

    Returns
    -------
    numpy.ndarray
        2D ``uint8`` or ``uint16`` array (rows, cols), in px.

    Raises
    ------
    ImageError
        Missing, unreadable, truncated or corrupt, colour, empty, or of another
        sample type.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ImageError(path, f"cannot read: {exc.strerror or exc}") from exc
    kind = _kind(data[:8], path)
    if kind == "tiff":
        width, height, depth, channels = image_header(path)
        _check_header(width, height, depth, channels, path)
    else:
        width, height, depth, channels = _png_ihdr(data, path)
        _check_header(width, height, depth, channels, path)
        _verify_png(data, path)
    image = _plain_png(data) if kind == "png" else None
    if image is None:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(path, f"corrupt or truncated {kind.upper()}: pixel data cannot be decoded")
    image = _check_array(image, path)
    if image.shape != (height, width):
        raise ImageError(path, f"decoded {image.shape[1]}x{image.shape[0]} px, header says "
                               f"{width}x{height}")
    return image


def write_image(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write a frame atomically (a temporary file beside it, then a rename).

    Parameters
    ----------
    path:
        Destination; ``.tif``/``.tiff`` writes a (LZW) TIFF, anything else a PNG.
    array:
        2D ``uint8`` or ``uint16`` array (rows, cols).
    """
    path = os.fspath(path)
    image = _check_array(np.asarray(array), path)
    suffix = ".tif" if path.lower().endswith((".tif", ".tiff")) else ".png"
    ok, encoded = cv2.imencode(suffix, image)
    if not ok:
        raise ImageError(path, f"{suffix} encoding failed")
    write_bytes_atomic(path, encoded.tobytes())


def read_channel(path: str | os.PathLike, channel: str = "gray") -> np.ndarray:
    """One channel of any image OpenCV reads (for tuning on photographs):
    ``r``, ``g``, ``b`` or ``gray`` (luma of a colour image)."""
    path = os.fspath(path)
    image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageError(path, "not an image OpenCV can read")
    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        image = image[:, :, :3]
    if channel == "gray":
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    index = {"b": 0, "g": 1, "r": 2}.get(channel)
    if index is None:
        raise ValueError(f"channel must be r, g, b or gray, not {channel!r}")
    return np.ascontiguousarray(image[:, :, index])
