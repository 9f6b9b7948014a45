"""Plain PNG frames are decoded past OpenCV (``storage.images._plain_png``):
the same samples as OpenCV's, and every other PNG left to OpenCV."""
from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np

from storage.images import _plain_png, read_image


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _png(image: np.ndarray, filters: np.ndarray, extra: list[tuple[bytes, bytes]] = (),
         level: int = 6, cut: int = 0) -> bytes:
    """A grayscale PNG of ``image`` with each row's filter type ``filters``
    (0 None, 1 Sub, 2 Up, 3 Average, 4 Paeth), written here."""
    h, w = image.shape
    bpp = image.dtype.itemsize
    raw = image.astype(">u2").view(np.uint8).reshape(h, w * bpp) if bpp == 2 else image
    raw = raw.astype(np.int64)
    rows = []
    for r in range(h):
        x = raw[r]
        a = np.concatenate([np.zeros(bpp, np.int64), x[:-bpp]])
        b = raw[r - 1] if r else np.zeros_like(x)
        c = np.concatenate([np.zeros(bpp, np.int64), b[:-bpp]])
        f = int(filters[r])
        if f == 0:
            y = x
        elif f == 1:
            y = x - a
        elif f == 2:
            y = x - b
        elif f == 3:
            y = x - (a + b) // 2
        else:
            p = a + b - c
            pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
            pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
            y = x - pred
        rows.append(bytes([f]) + (y % 256).astype(np.uint8).tobytes())
    data = zlib.compress(b"".join(rows), level)
    if cut:
        data = zlib.compress(b"".join(rows)[:-cut], level)
    ihdr = struct.pack(">IIBBBBB", w, h, 8 * bpp, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
            + b"".join(_chunk(k, v) for k, v in extra)
            + _chunk(b"IDAT", data[: len(data) // 2]) + _chunk(b"IDAT", data[len(data) // 2:])
            + _chunk(b"IEND", b""))


def _opencv(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _scene(rng) -> np.ndarray:
    """Random sizes (1 to 70 rows and columns), 8 or 16 bits, noise or
    smooth ramps with steps (ranges fixed before looking)."""
    h, w = int(rng.integers(1, 71)), int(rng.integers(1, 71))
    dtype = (np.uint8, np.uint16)[int(rng.integers(0, 2))]
    top = np.iinfo(dtype).max
    if rng.random() < 0.5:
        return rng.integers(0, top + 1, (h, w)).astype(dtype)
    ramp = np.add.outer(np.arange(h) * rng.uniform(0, 9), np.arange(w) * rng.uniform(0, 9))
    return (np.floor(ramp) % (top + 1)).astype(dtype)


def test_frames_opencv_writes_decode_to_its_samples(tmp_path):
    for seed in range(30):
        rng = np.random.default_rng([seed, 3])
        image = _scene(rng)
        level = int(rng.integers(0, 10))
        ok, enc = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level])
        assert ok
        data = enc.tobytes()
        path = tmp_path / f"{seed}.png"
        path.write_bytes(data)
        got = read_image(path)
        ref = _opencv(data)
        assert got.dtype == ref.dtype and got.shape == ref.shape, seed
        np.testing.assert_array_equal(got, ref)


def test_none_and_sub_rows_are_decoded_here_to_opencvs_samples():
    for seed in range(30):
        rng = np.random.default_rng([seed, 4])
        image = _scene(rng)
        data = _png(image, rng.integers(0, 2, image.shape[0]), level=int(rng.integers(0, 10)))
        got = _plain_png(data)
        assert got is not None, seed
        assert got.dtype == image.dtype and got.flags.writeable
        np.testing.assert_array_equal(got, image)
        np.testing.assert_array_equal(got, _opencv(data))


def test_other_filters_and_chunks_are_left_to_opencv(tmp_path):
    for seed in range(12):
        rng = np.random.default_rng([seed, 5])
        image = _scene(rng)
        filters = rng.integers(0, 5, image.shape[0])
        filters[int(rng.integers(0, image.shape[0]))] = int(rng.integers(2, 5))
        data = _png(image, filters)
        assert _plain_png(data) is None
        path = tmp_path / f"{seed}.png"
        path.write_bytes(data)
        np.testing.assert_array_equal(read_image(path), image)
    image = np.arange(48, dtype=np.uint8).reshape(6, 8)
    # A significant-bits chunk (a decoder may scale by it): OpenCV's.
    assert _plain_png(_png(image, np.ones(6), extra=[(b"sBIT", b"\x05")])) is None
    # Text and a time stamp change no sample: decoded here.
    text = _png(image, np.ones(6), extra=[(b"tEXt", b"k\x00v"), (b"tIME", bytes(7))])
    np.testing.assert_array_equal(_plain_png(text), image)


def test_data_that_does_not_inflate_to_the_rows_is_left_to_opencv():
    image = np.arange(48, dtype=np.uint8).reshape(6, 8)
    assert _plain_png(_png(image, np.ones(6), cut=3)) is None
    longer = _png(np.arange(56, dtype=np.uint8).reshape(7, 8), np.ones(7))
    header = struct.pack(">IIBBBBB", 8, 6, 8, 0, 0, 0, 0)
    fake = longer[:8] + _chunk(b"IHDR", header) + longer[33:]
    assert _plain_png(fake) is None
