import os

import cv2
import numpy as np
import pytest
import tifffile

from storage.errors import ImageError
from storage.images import image_header, read_image, write_image


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("name", ["f.png", "f.tif", "f.tiff"])
def test_round_trip_and_header(tmp_path, dtype, name):
    image = (np.arange(12 * 7) * 997 % np.iinfo(dtype).max).astype(dtype).reshape(7, 12)
    path = tmp_path / name
    write_image(path, image)
    back = read_image(path)
    assert back.dtype == dtype and np.array_equal(back, image)
    assert image_header(path) == (12, 7, 8 * np.dtype(dtype).itemsize, 1)
    assert os.listdir(tmp_path) == [name]  # no temporary file left behind


def test_reads_what_cv2_writes(tmp_path):
    image = np.full((5, 6), 300, np.uint16)
    cv2.imwrite(str(tmp_path / "a.png"), image)
    cv2.imwrite(str(tmp_path / "a.tif"), image)
    assert np.array_equal(read_image(tmp_path / "a.png"), image)
    assert np.array_equal(read_image(tmp_path / "a.tif"), image)


@pytest.fixture
def png(tmp_path):
    path = tmp_path / "000012.png"
    write_image(path, np.arange(40 * 32, dtype=np.uint16).reshape(32, 40))
    return path


def test_truncated_png(png):
    data = png.read_bytes()
    png.write_bytes(data[:-20])
    with pytest.raises(ImageError, match=r"truncated PNG .*no IEND chunk") as info:
        read_image(png)
    assert str(info.value).startswith(f"{png}: ")


def test_truncated_exactly_before_iend(png):
    png.write_bytes(png.read_bytes()[:-12])
    with pytest.raises(ImageError, match=r"truncated PNG \(no IEND chunk\)"):
        read_image(png)


def test_png_crc_mismatch(png):
    data = bytearray(png.read_bytes())
    data[60] ^= 0xFF  # inside the IDAT chunk
    png.write_bytes(bytes(data))
    with pytest.raises(ImageError, match="CRC mismatch in IDAT"):
        read_image(png)


@pytest.mark.parametrize("content, message", [
    (b"", "empty file"),
    (b"this is not an image", "not a PNG or TIFF"),
    (b"\x89PNG\r\n\x1a\n", "no IHDR"),
])
def test_garbage(tmp_path, content, message):
    path = tmp_path / "000001.png"
    path.write_bytes(content)
    with pytest.raises(ImageError, match=message):
        read_image(path)
    with pytest.raises(ImageError, match=message):
        image_header(path)


def test_missing_file(tmp_path):
    with pytest.raises(ImageError, match="cannot read"):
        read_image(tmp_path / "nope.png")


@pytest.mark.parametrize("name", ["c.png", "c.tif"])
def test_colour_refused(tmp_path, name):
    path = tmp_path / name
    cv2.imwrite(str(path), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(ImageError, match="colour image"):
        read_image(path)
    assert image_header(path)[3] == 3


def test_truncated_tiff(tmp_path):
    path = tmp_path / "t.tif"
    tifffile.imwrite(path, np.ones((64, 64), np.uint16))
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(ImageError, match="TIFF"):
        read_image(path)


def test_float_tiff_refused(tmp_path):
    path = tmp_path / "f.tif"
    tifffile.imwrite(path, np.ones((4, 4), np.float32))
    with pytest.raises(ImageError, match="bit depth 32"):
        read_image(path)


def test_write_refuses_colour(tmp_path):
    with pytest.raises(ImageError, match="single-channel"):
        write_image(tmp_path / "x.png", np.zeros((4, 5, 3), np.uint8))
    assert not os.listdir(tmp_path)


def test_truncated_lzw_tiff(tmp_path):
    path = tmp_path / "t.tif"
    rng = np.random.default_rng(0)
    write_image(path, rng.integers(0, 255, (64, 64), dtype=np.uint8))
    path.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(ImageError, match="TIFF"):
        read_image(path)
