"""Sampling a voxel grid along rays, on the CPU: what the runtime (brush picking, the march's
uniforms) and the numpy reference (reference/mida.py) share. bpy-free.

Index space: voxel (i, j, k) is centred at integer (i, j, k); the grid is the box [-0.5, n - 0.5].
"""

import numpy as np


def box_interval(origin, direction, lo, hi):
    """Slab test: entry and exit t of rays against the axis-aligned box [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / direction
        t_a = (lo - origin) * inv
        t_b = (hi - origin) * inv
    t_min = np.nan_to_num(np.minimum(t_a, t_b), nan=-np.inf)
    t_max = np.nan_to_num(np.maximum(t_a, t_b), nan=np.inf)
    return t_min.max(axis=-1), t_max.min(axis=-1)


def trilinear(values, p):
    """Sample values[i, j, k] at continuous index positions p (..., 3), clamp to edge."""
    n = np.array(values.shape)
    p = np.clip(p, 0, n - 1)
    base = np.minimum(np.floor(p).astype(np.int64), n - 2 if min(n) > 1 else 0)
    base = np.maximum(base, 0)
    frac = p - base
    out = 0.0
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                idx = np.minimum(base + (di, dj, dk), n - 1)
                w = ((frac[..., 0] if di else 1 - frac[..., 0])
                     * (frac[..., 1] if dj else 1 - frac[..., 1])
                     * (frac[..., 2] if dk else 1 - frac[..., 2]))
                out = out + w * values[idx[..., 0], idx[..., 1], idx[..., 2]]
    return out


def field_search_step(index_to_world, volume_shape, field_shape, step):
    """World length between the points where the envelope field is tested along a ray: the
    smallest world edge of a field texel, and never less than the volume's sample step."""
    edges = np.linalg.norm(np.asarray(index_to_world, np.float64)[:3, :3], axis=0)
    texel = edges * np.asarray(volume_shape, np.float64) / np.asarray(field_shape, np.float64)
    return max(float(texel.min()), float(step))
