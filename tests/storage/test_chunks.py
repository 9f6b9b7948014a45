"""Direct frame-chunk I/O (storage.chunks) against Zarr itself, both ways:
one frame per chunk (a scan archive) and blocks of frames (a profile store)."""
from __future__ import annotations

import numpy as np
import pytest
import zarr
from zarr.codecs import BloscCodec, ZstdCodec

from storage.chunks import FrameChunks
from storage.fs import Root


def _array(root: Root, name: str, shape, dtype, compressor, fill=0, chunks=None):
    group = zarr.open_group(root.zarr_store("store"), mode="a")
    return group.create_array(name, shape=shape, chunks=chunks or (1,) + tuple(shape[1:]),
                              dtype=dtype, fill_value=fill, compressors=[compressor])


CASES = [
    ("image8", (5, 30, 12), "uint8", ZstdCodec(level=3), 0),
    ("image16", (5, 30, 12), "uint16", ZstdCodec(level=3), 0),
    ("xyz", (5, 40, 3), "float32", BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"),
     np.nan),
    ("flags", (5, 40), "uint16", BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), 0),
    ("info", (5, 9), "float64", BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle"),
     np.nan),
]


def _values(shape, dtype, seed):
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        v = rng.normal(0, 100, shape).astype(dtype)
        v.flat[::7] = np.nan
        return v
    return rng.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize("name,shape,dtype,comp,fill", CASES)
def test_zarr_reads_what_frame_chunks_write(tmp_path, name, shape, dtype, comp, fill):
    root = Root(str(tmp_path))
    arr = _array(root, name, shape, dtype, comp, fill)
    chunks = FrameChunks.for_array(root, ("store", name), arr)
    assert chunks is not None
    frames = [_values(shape[1:], dtype, k) for k in range(shape[0])]
    for k in (3, 0, 4, 1):          # frame 2 never written: Zarr's fill value
        chunks.write(k, frames[k])
    back = zarr.open_group(root.zarr_store("store"), mode="r")[name][:]
    for k in (0, 1, 3, 4):
        np.testing.assert_array_equal(back[k], frames[k])
    if np.dtype(dtype).kind == "f":
        assert np.isnan(back[2]).all()
    else:
        assert (back[2] == fill).all()


@pytest.mark.parametrize("name,shape,dtype,comp,fill", CASES)
def test_frame_chunks_read_what_zarr_writes(tmp_path, name, shape, dtype, comp, fill):
    root = Root(str(tmp_path))
    arr = _array(root, name, shape, dtype, comp, fill)
    data = _values(shape, dtype, 9)
    arr[:4] = data[:4]
    chunks = FrameChunks.for_array(root, ("store", name), arr)
    for k in range(4):
        got = chunks.read(k)
        assert got.dtype == np.dtype(dtype) and got.shape == shape[1:]
        np.testing.assert_array_equal(got, data[k])
    assert chunks.read(4) is None     # never written: no chunk


def test_other_layouts_are_left_to_zarr(tmp_path):
    root = Root(str(tmp_path))
    split = _array(root, "split", (6, 10), "uint8", ZstdCodec(level=3), chunks=(1, 5))
    gzip = _array(root, "gzip", (6, 10), "uint8", zarr.codecs.GzipCodec())
    for a, name in ((split, "split"), (gzip, "gzip")):
        assert FrameChunks.for_array(root, ("store", name), a) is None


@pytest.mark.parametrize("block", [2, 3, 7, 16])
@pytest.mark.parametrize("name,shape,dtype,comp,fill", CASES)
def test_blocks_of_frames_both_ways(tmp_path, name, shape, dtype, comp, fill, block):
    """Chunks of ``block`` frames (the last one short and padded): Zarr
    reads what ``write_chunk`` writes, and ``read_chunk`` what Zarr writes."""
    shape = (11,) + shape[1:]
    root = Root(str(tmp_path))
    arr = _array(root, name, shape, dtype, comp, fill, chunks=(block,) + shape[1:])
    chunks = FrameChunks.for_array(root, ("store", name), arr)
    assert chunks is not None and chunks.block == block
    data = _values(shape, dtype, block)
    for j in reversed(range(chunks.chunks)):
        chunks.write_chunk(j, data[j * block:(j + 1) * block])
    back = zarr.open_group(root.zarr_store("store"), mode="r")[name][:]
    np.testing.assert_array_equal(back, data)
    other = _array(root, name + "-z", shape, dtype, comp, fill, chunks=(block,) + shape[1:])
    other[:] = data
    theirs = FrameChunks.for_array(root, ("store", name + "-z"), other)
    for j in range(theirs.chunks):
        got = theirs.read_chunk(j)
        n = min(block, shape[0] - j * block)
        assert got.shape == (block,) + shape[1:]
        np.testing.assert_array_equal(got[:n], data[j * block:j * block + n])


def test_a_damaged_chunk_raises(tmp_path):
    root = Root(str(tmp_path))
    arr = _array(root, "img", (2, 8, 8), "uint8", ZstdCodec(level=3))
    arr[0] = np.ones((8, 8), np.uint8)
    chunks = FrameChunks.for_array(root, ("store", "img"), arr)
    with open(root.path(*chunks.key(0)), "wb") as f:
        f.write(b"not a zstd frame")
    with pytest.raises(Exception):
        chunks.read(0)
    # a valid frame of the wrong size
    chunks._put(chunks.key(1), chunks.codec.encode(np.zeros(10, np.uint8)))
    with pytest.raises(ValueError, match="samples"):
        chunks.read(1)


def test_object_store_round_trip(s3_store):
    root = Root(s3_store() + "/results")
    arr = _array(root, "xyz", (3, 20, 3), "float32",
                 BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), np.nan)
    chunks = FrameChunks.for_array(root, ("store", "xyz"), arr)
    v = _values((20, 3), "float32", 1)
    chunks.write(1, v)
    np.testing.assert_array_equal(zarr.open_group(root.zarr_store("store"), mode="r")["xyz"][1], v)
    np.testing.assert_array_equal(chunks.read(1), v)
    assert chunks.read(2) is None


def test_read_whole_by_chunks_equals_zarr(tmp_path):
    from storage.profiles import read_whole
    root = Root(str(tmp_path))
    arr = _array(root, "xyz", (7, 20, 3), "float32",
                 BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), np.nan)
    arr[:5] = _values((5, 20, 3), "float32", 3)      # frames 5 and 6 never written
    group = zarr.open_group(root.zarr_store("store"), mode="r")
    by_zarr = read_whole(group, "xyz")
    by_chunks = read_whole(group, "xyz", root.path("store"))
    np.testing.assert_array_equal(by_zarr, by_chunks)
    assert np.isnan(by_chunks[5:]).all()


def test_read_whole_of_blocks_equals_zarr(tmp_path):
    from storage.profiles import read_whole
    root = Root(str(tmp_path))
    arr = _array(root, "xyz", (23, 20, 3), "float32",
                 BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), np.nan, chunks=(8, 20, 3))
    data = _values((12, 20, 3), "float32", 4)
    arr[:12] = data                                  # the third chunk never written
    group = zarr.open_group(root.zarr_store("store"), mode="r")
    by_chunks = read_whole(group, "xyz", root.path("store"))
    np.testing.assert_array_equal(read_whole(group, "xyz"), by_chunks)
    np.testing.assert_array_equal(by_chunks[:12], data)
    assert np.isnan(by_chunks[12:]).all()
