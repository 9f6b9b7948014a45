"""Voxel thinning: open3d's voxels and means, compiled, in a fixed order."""
from __future__ import annotations


import numpy as np
import pytest

from stages.part.voxels import voxel_thin
from fresh_python import fresh_python


def _rows_sorted(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


def test_means_per_voxel_in_order_of_first_point():
    # Grid from half a voxel below the lower bound: x bound 0 -> edges at
    # -0.5, 0.5, 1.5, ...; the second voxel comes first in the input.
    p = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.4, 0.0, 0.0],
                  [1.0, 0.0, 0.0]])
    out = voxel_thin(p, 1.0)
    np.testing.assert_array_equal(out, [[(1.0 + 1.2 + 1.0) / 3, 0, 0], [0.2, 0, 0]])


@pytest.mark.parametrize("seed", range(12))
def test_same_points_as_open3d(seed):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30_000))
    p = rng.normal(0, rng.uniform(0.5, 200), (n, 3)) + rng.uniform(-500, 500, 3)
    if seed % 3 == 0:   # profile-like: rows along z, many points a voxel
        p = np.repeat(p[: max(1, n // 20)], 20, axis=0) + rng.normal(0, 0.05, (max(1, n // 20) * 20, 3))
    voxel = float(rng.uniform(0.05, 5.0))
    theirs = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
                        .voxel_down_sample(voxel).points)
    ours = voxel_thin(p, voxel)
    assert ours.shape == theirs.shape
    np.testing.assert_array_equal(_rows_sorted(ours), _rows_sorted(theirs))


def test_refuses_what_it_cannot_thin():
    with pytest.raises(ValueError, match="finite"):
        voxel_thin(np.array([[0.0, np.nan, 0.0]]), 1.0)
    with pytest.raises(ValueError, match="voxel_mm"):
        voxel_thin(np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="too fine"):
        voxel_thin(np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]]), 1e-9)
    assert voxel_thin(np.zeros((0, 3)), 1.0).shape == (0, 3)


def test_registering_a_part_imports_no_open3d():
    # `stereolaser run` inspects with the default (tilt and shift) fit: open3d
    # and its import (most of a second, with plotly and dash) are not needed.
    code = (
        "import sys, numpy as np\n"
        "from stages.part.register import GoldenReference, register\n"
        "a = np.linspace(0, 2 * np.pi, 400, endpoint=False)\n"
        "z = np.linspace(0, 100, 60)\n"
        "A, Z = np.meshgrid(a, z, indexing='ij')\n"
        "R = 100 + 5 * np.sin(Z / 10)\n"   # a waist: the normals fix z as well
        "p = np.stack([R * np.cos(A), R * np.sin(A), Z], -1).reshape(-1, 3)\n"
        "n = np.stack([np.cos(A), np.sin(A), -0.5 * np.cos(Z / 10)], -1).reshape(-1, 3)\n"
        "n /= np.linalg.norm(n, axis=1)[:, None]\n"
        "g = GoldenReference(p.astype(np.float32), n.astype(np.float32),\n"
        "                    np.full((400, 50), 100.0, np.float32), 2 * np.pi / 400, 0.0, 2.0)\n"
        "reg = register(p + [0.05, 0.0, 0.02], g)\n"
        "assert np.abs(reg.shift_mm - [-0.05, 0.0, -0.02]).max() < 2e-3, reg\n"
        "print('OPEN3D', 'open3d' in sys.modules)\n")
    res = fresh_python(code)
    assert "OPEN3D False" in res.stdout
