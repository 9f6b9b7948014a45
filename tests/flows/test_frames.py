"""The frame flow end to end on a small simulated scan, on every scheduler."""
from __future__ import annotations

import numpy as np
import pytest
import zarr

from flows.frames import process_part
from flows.simulate import simulate_lot
from stages.frame.detect.registry import get_detector
from stages.evaluate import radial_errors
from stages.render.drum import DrumSpec
from storage.profiles import open_profiles
from storage.scans.folder import read_truth
from storage.scans.open import open_scans

FRAMES = 6


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("scans")
    return simulate_lot(out, parts=0, golden=True, frames=FRAMES, seed=5)[0]


def _run(scan, results, scheduler):
    reader = open_scans(scan)[0]
    return process_part(reader, results, get_detector("classical"), scheduler=scheduler)


def test_profiles_match_truth_and_contract(scan, tmp_path):
    store = _run(scan, tmp_path, "synchronous")
    assert store == tmp_path / "profiles" / get_detector("classical").key / "L-SIM" / f"{scan.name}.zarr"
    root = open_profiles(store)
    xyz = root["xyz"][:]
    assert xyz.dtype == np.float32 and xyz.shape == (FRAMES, 752, 3)
    assert root["xyz"].chunks[0] == FRAMES  # blocks of frames (all of them here): one writer per chunk
    truth, _ = read_truth(scan)
    drum = DrumSpec.from_dict(truth["drum"])
    theta = 2 * np.pi * np.arange(FRAMES) / truth["rig"]["pulses_per_rev"]
    err = radial_errors(xyz, theta, np.zeros((FRAMES, 3)), drum)
    ok = np.isfinite(err)
    assert ok.sum() > 0.7 * FRAMES * 600
    assert np.sqrt(np.mean(err[ok] ** 2)) < 0.06
    attrs = root.attrs
    assert attrs["detector"] == get_detector("classical").key
    assert attrs["detector_params"]["window_px"] == 10
    assert len(attrs["inputs_sha256"]) == 64
    assert not list(store.parent.glob(".staging-*"))


@pytest.mark.parametrize("scheduler", [
    "threads", pytest.param("processes", marks=pytest.mark.slow)])  # a pool of processes
def test_schedulers_give_identical_profiles(scan, tmp_path, scheduler):
    a = zarr.open_group(str(_run(scan, tmp_path / "a", "synchronous")), mode="r")
    b = zarr.open_group(str(_run(scan, tmp_path / "b", scheduler)), mode="r")
    for name in ("xyz", "flags", "u_rect", "frame_info", "vibration_mm"):
        np.testing.assert_array_equal(a[name][:], b[name][:])


@pytest.mark.slow  # starts a cluster of worker processes
def test_distributed_local_cluster(scan, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        a = zarr.open_group(str(_run(scan, tmp_path / "a", "synchronous")), mode="r")
        b = zarr.open_group(str(_run(scan, tmp_path / "b", cluster.scheduler_address)), mode="r")
        np.testing.assert_array_equal(a["xyz"][:], b["xyz"][:])


def test_bad_frame_leaves_no_store(scan, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(scan, broken)
    (broken / "right" / "000003.png").write_bytes(b"not a png")
    reader = open_scans(broken)[0]
    with pytest.raises(Exception) as info:
        process_part(reader, tmp_path / "res", get_detector("classical"), scheduler="synchronous")
    assert "000003.png" in str(info.value)
    lot = tmp_path / "res" / "profiles" / get_detector("classical").key / "L-SIM"
    assert not any(lot.iterdir())


def test_each_frame_is_checksummed_once(scan, tmp_path, monkeypatch):
    """Read from an archive, a frame's checksum is the one verified at read:
    the images are not checksummed again for the profile store."""
    import flows.frames as frames_flow
    import storage.scans.archive as archive
    import storage.scans.check as check
    from flows.ingest import run_ingest
    run_ingest([str(scan)], str(tmp_path / "arch.zarr"))
    reader = open_scans(tmp_path / "arch.zarr")[0]
    calls = []
    real = check.frame_checksum

    def counted(image, *a, **k):
        calls.append(image.shape)
        return real(image, *a, **k)

    # patched where it is looked up: the archive verifies, a folder's reader computes
    monkeypatch.setattr(archive, "frame_checksum", counted)
    monkeypatch.setattr(check, "frame_checksum", counted)
    monkeypatch.setattr(frames_flow, "frame_checksum", counted, raising=False)
    store = process_part(reader, tmp_path / "res", get_detector("classical"),
                         scheduler="synchronous")
    # Each frame once for its profile, and each sample frame of the scan's
    # laser plane (here all of them) once more for it.
    assert len(calls) == 2 * FRAMES + 2 * FRAMES
    info = open_profiles(store)["frame_info"][:]
    sums = reader.attrs["checksums"]
    np.testing.assert_array_equal(info[:, 7], sums["left"])
    np.testing.assert_array_equal(info[:, 8], sums["right"])
    assert open_profiles(store).attrs["frame_checksum"] == "crc32c"


def test_version_1_profile_stores_still_read(scan, tmp_path):
    """A ``stereolaser.profiles/1`` store (one frame per chunk) reads as before."""
    from flows.part import _profiles
    from storage.profiles import read_whole
    store = _run(scan, tmp_path / "new", "synchronous")
    new = zarr.open_group(str(store), mode="r")
    old_path = tmp_path / "old.zarr"
    old = zarr.open_group(str(old_path), mode="w")
    for name in new.array_keys():
        a = new[name]
        old.create_array(name, data=a[...], chunks=(1,) + a.shape[1:] if a.ndim > 1 else a.shape)
    old.attrs.update({**new.attrs.asdict(), "format": "stereolaser.profiles/1"})
    del old.attrs["frames_per_chunk"]
    root = open_profiles(old_path)
    assert root["xyz"].chunks[0] == 1
    np.testing.assert_array_equal(read_whole(root, "xyz", old_path), new["xyz"][...])
    xyz, angles, _, edges = _profiles(old_path, edges=True)
    np.testing.assert_array_equal(xyz, new["xyz"][...])
    np.testing.assert_array_equal(edges, new["edge_rows"][...])


def test_frames_are_written_in_blocks(scan, tmp_path, monkeypatch):
    """The store holds a chunk per block of frames an array (the last one
    short), not one per frame, and equals a store written in one block."""
    import storage.profiles as profiles
    whole = zarr.open_group(str(_run(scan, tmp_path / "whole", "synchronous")), mode="r")
    monkeypatch.setattr(profiles, "FRAMES_PER_CHUNK", 4)     # 6 frames: blocks of 4 and 2
    store = _run(scan, tmp_path / "blocks", "threads")
    root = open_profiles(store)
    assert root["xyz"].chunks[0] == 4 and root.attrs["frames_per_chunk"] == 4
    for name in ("xyz", "flags", "u_rect", "frame_info", "edge_rows", "vibration_mm"):
        np.testing.assert_array_equal(root[name][...], whole[name][...])
    files = [p for p in store.rglob("*") if p.is_file()]
    chunks = [p for p in files if "/c/" in str(p) and "vibration_mm" not in str(p)]
    assert len(chunks) == 5 * 2, sorted(str(p) for p in chunks)   # 5 arrays x 2 blocks


def test_profiles_handed_on_are_those_stored(scan, tmp_path):
    # The part stages take the points from the frame flow, not from the
    # store: they must be the very arrays and attributes the store holds.
    from flows.frames import profile_part
    from flows.part import _profiles

    reader = open_scans(scan)[0]
    made = profile_part(reader, tmp_path, get_detector("classical"), scheduler="threads")
    root = open_profiles(made.store)
    for name, value in (("xyz", made.xyz), ("edge_rows", made.edge_rows)):
        stored = root[name][:]
        assert value.dtype == stored.dtype and value.shape == stored.shape
        np.testing.assert_array_equal(value, stored)
    for key in ("angles_rad", "scan_fingerprint", "valid_fraction", "inputs_sha256"):
        assert made.attrs[key] == root.attrs[key]
    # Made before: handed on empty, and read from the store.
    again = profile_part(reader, tmp_path, get_detector("classical"))
    assert again.store == made.store and again.xyz is None
    xyz, angles, attrs, edges = _profiles(again, edges=True)
    np.testing.assert_array_equal(xyz, made.xyz)
    np.testing.assert_array_equal(edges, made.edge_rows)
    np.testing.assert_array_equal(angles, made.attrs["angles_rad"])


def test_a_scans_frames_share_its_laser_plane(scan, tmp_path):
    """The flow chooses the scan's laser plane from its frames and hands it
    to every frame task as the prior; the store records it."""
    from dataclasses import replace as dc_replace

    from flows.frames import frame_setup
    from schemas.formats import FRAME_INFO_PLANE, SCAN_PLANE_ATTR
    from stages.frame.laserplane import plane_angle_deg
    from stages.frame.profile import ProfileParams
    reader = open_scans(scan)[0]
    det = get_detector("classical")
    store = process_part(reader, tmp_path / "default", det, scheduler="threads")
    info = open_profiles(store).attrs[SCAN_PLANE_ATTR]
    assert info["frames"] == FRAMES and 0 <= info["agree"] <= FRAMES and info["held"] > 0.5
    plane = np.asarray(info["plane"])
    planes = open_profiles(store)["frame_info"][:, FRAME_INFO_PLANE]
    assert all(plane_angle_deg(p, plane) <= ProfileParams().prior_angle_deg for p in planes)
    # Asked to give way to the prior at any angle, every frame takes its normal.
    params = ProfileParams(prior_angle_deg=0.0, prior_margin=1.0)
    store = process_part(reader, tmp_path / "shared", det, scheduler="threads", params=params)
    planes = open_profiles(store)["frame_info"][:, FRAME_INFO_PLANE]
    got = np.asarray(open_profiles(store).attrs[SCAN_PLANE_ATTR]["plane"])
    np.testing.assert_array_equal(planes[:, :3], np.repeat(got[None, :3], FRAMES, axis=0))
    # Without a prior, each frame has its own plane, and none is recorded.
    store = process_part(reader, tmp_path / "own", det, scheduler="threads",
                         params=ProfileParams(scan_plane_frames=0))
    assert open_profiles(store).attrs[SCAN_PLANE_ATTR] is None
    planes = open_profiles(store)["frame_info"][:, FRAME_INFO_PLANE]
    assert len({tuple(p) for p in planes[:, :3]}) == FRAMES
    setup = frame_setup(reader.manifest, det)
    assert setup.prior is None and dc_replace(setup, prior=got).prior is got
