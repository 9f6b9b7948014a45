"""Synthetic deviation maps with known answers, shared by the tests of
segmentation, scratches and defects: a noisy map on a regular grid of
frames and z bins, and a raised-cosine dent or bump added to it."""
from __future__ import annotations

import numpy as np

ARC = 0.62   # mm per frame
DZ = 0.2     # mm per z bin
N_FRAMES, N_Z = 360, 150
SIGMA = 0.005


def grid():
    z = 10.0 + DZ * np.arange(N_Z)
    ang = np.arange(N_FRAMES) * (360.0 / N_FRAMES)
    return z, ang


def noisy(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, SIGMA, (N_FRAMES, N_Z)).astype(np.float32)


def add_dent(dev, f0, z0, length_mm, width_mm, depth):
    """A raised-cosine dent (or bump) centred on frame f0, height z0 (mm)."""
    z, _ = grid()
    x = (np.arange(N_FRAMES)[:, None] - f0) * ARC
    y = z[None, :] - z0
    inside = (np.abs(x) < length_mm / 2) & (np.abs(y) < width_mm / 2)
    bell = np.clip(np.cos(np.pi * x / length_mm) * np.cos(np.pi * y / width_mm), 0.0, 1.0)
    dev += np.where(inside, depth * bell ** 0.25, 0.0).astype(np.float32)
    return dev
