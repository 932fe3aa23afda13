"""Gradient shading as the shaders compute it (gpu_shaders/march_common.glsl gradient_normal,
headlight), on arrays of samples."""

import numpy as np

from ..volume.sampling import trilinear


def gradient_normal(values, p, world_to_index):
    """Unit world-space normals at index positions p (m, 3): central differences one voxel apart in
    index space, taken to world space by the transpose of world_to_index; zero where the gradient
    vanishes."""
    g = np.stack([trilinear(values, p + e) - trilinear(values, p - e) for e in np.eye(3)], -1)
    n = g @ np.asarray(world_to_index)[:3, :3]
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(length > 1e-20, n / np.maximum(length, 1e-30), 0.0)


def headlight(values, p, direction, world_to_index):
    """Two-sided headlight: ambient 0.25, diffuse 0.75."""
    n = gradient_normal(values, p, world_to_index)
    return 0.25 + 0.75 * np.abs(np.sum(n * direction, axis=-1))
