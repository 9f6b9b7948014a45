"""Profiles into the part frame, merged clouds and PLY files."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from stages.part.merge import merge_cloud, to_part_frame
from storage.pointcloud import write_ply


def _profiles(frames: int = 8, rows: int = 5, pulses: int = 16):
    """A fixed part point set seen at each frame: turntable = Rz(theta) part."""
    theta = 2 * np.pi * np.arange(frames) / pulses
    rng = np.random.default_rng(0)
    part = rng.uniform(-100, 100, (frames, rows, 3))
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    xyz = np.stack([c * part[..., 0] - s * part[..., 1], s * part[..., 0] + c * part[..., 1],
                    part[..., 2]], axis=-1).astype(np.float32)
    xyz[1, 2] = np.nan
    return xyz, theta, part


def test_to_part_frame_undoes_the_turntable():
    xyz, theta, part = _profiles()
    back = to_part_frame(xyz, theta)
    assert back.shape == xyz.shape
    assert np.isnan(back[1, 2]).all()
    ok = np.isfinite(back).all(axis=2)
    np.testing.assert_allclose(back[ok], part[ok], atol=1e-4)


def test_quarter_turn_by_hand():
    xyz = np.array([[[0.0, 10.0, 5.0]]], np.float32)  # seen at +Y after a quarter turn
    np.testing.assert_allclose(to_part_frame(xyz, [np.pi / 2])[0, 0], [10.0, 0.0, 5.0], atol=1e-6)


def test_merge_cloud_keeps_finite_points_and_strides():
    xyz, theta, part = _profiles()
    cloud = merge_cloud(xyz, theta)
    assert cloud.shape == (8 * 5 - 1, 3) and np.isfinite(cloud).all()
    assert merge_cloud(xyz, theta, stride=2).shape == (4 * 3, 3)  # frame 1 (the NaN) skipped
    with pytest.raises(ValueError):
        merge_cloud(xyz, theta[:3])


def test_write_ply_reads_back_in_open3d(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(0, 100, (500, 3)).astype(np.float32)
    nrm = rng.normal(size=(500, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    path = write_ply(tmp_path / "sub" / "part.ply", pts, nrm)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    pcd = o3d.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(np.asarray(pcd.points, np.float32), pts)
    np.testing.assert_array_equal(np.asarray(pcd.normals, np.float32), nrm)
    write_ply(path, pts[:10])  # replaces atomically, no temporary left behind
    assert len(o3d.io.read_point_cloud(str(path)).points) == 10
    assert [p.name for p in path.parent.iterdir()] == ["part.ply"]


def test_part_points_are_to_part_frame_without_its_nan_rows():
    from stages.part.merge import part_points
    from stages.part.register import finite_with_frames

    rng = np.random.default_rng(5)
    xyz = rng.normal(100.0, 30.0, (7, 11, 3)).astype(np.float32)
    xyz[rng.random((7, 11)) < 0.3] = np.nan
    xyz[2, 3, 1] = np.nan  # one coordinate alone
    angles = np.linspace(0, 2, 7)
    pts, frames = part_points(xyz, angles)
    want, want_frames = finite_with_frames(to_part_frame(xyz, angles))
    np.testing.assert_array_equal(frames, want_frames)
    np.testing.assert_allclose(pts, want, rtol=0, atol=1e-12)
