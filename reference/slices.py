"""Numpy twin of the slice planes (gpu_shaders/slices.glsl): where each pixel's ray meets a slice's
rectangle, the scan's value there, and the part of the ray a cutting slice leaves.

Written from the plane's point and normal (t = (C - o) . N / d . N, the rectangle's coordinates from
the Gram matrix of its half axes), not from the shader's rows of inverse(F), so that the two agree
only where both are right. reference/mida.py blends the slices as events (Events) and clips its
samples to the cut interval.
"""

from dataclasses import dataclass

import numpy as np

from . import ramp as ramp_table
from ..volume.slicing import sample


@dataclass
class SliceInput:
    """A slice as the twin sees it."""
    frame: np.ndarray                 # plane frame F (volume/slicing.py): U, V half axes, N unit normal, C centre
    low: float                        # the window (the style's range for a ramp)
    high: float
    opacity: float = 1.0
    nearest: bool = False
    cut: bool = False                 # cuts the volume on the camera's side of its plane
    ramp: np.ndarray = None           # (LUT_SIZE, 4) texels of a style's ramp (reference/ramp.py), None: grey


def _plane(s):
    f = np.asarray(s.frame, np.float64)
    return f[:3, 0], f[:3, 1], f[:3, 2], f[:3, 3]


def hits(s, rays):
    """(h, w) ray parameter where each ray meets the slice's rectangle within [t_enter, t_exit], inf
    where it does not."""
    u, v, n, c = _plane(s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((c - rays.origin) @ n) / (rays.direction @ n)
    rel = rays.origin + np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)[..., None] * rays.direction - c
    gram = np.array([[u @ u, u @ v], [u @ v, v @ v]])
    xy = np.stack([rel @ u, rel @ v], axis=-1) @ np.linalg.inv(gram).T
    ok = (np.isfinite(t) & (t >= rays.t_enter) & (t <= rays.t_exit) & (np.abs(xy[..., 0]) <= 1.0)
          & (np.abs(xy[..., 1]) <= 1.0))
    return np.where(ok, t, np.inf)


def colour(s, values, p):
    """Premultiplied RGBA (m, 4) of the slice at index positions p (m, 3)."""
    v = sample(values, p, s.nearest)
    f = np.clip((v - s.low) / max(s.high - s.low, 1e-30), 0.0, 1.0)
    rgb = np.repeat(f[:, None], 3, axis=1) if s.ramp is None else ramp_table.at(s.ramp, f)[:, :3]
    return np.concatenate([rgb * s.opacity, np.full((len(f), 1), s.opacity)], axis=1)


def camera_side(s, view, proj):
    """The camera's side of the slice's plane (+1, -1, 0): the sign of the eye's distance, or for an
    orthographic camera of the direction its rays come from."""
    _, _, n, c = _plane(s)
    camera_to_world = np.linalg.inv(np.asarray(view, np.float64))
    if abs(np.asarray(proj, np.float64)[3, 3] - 1.0) < 1e-9:
        return float(np.sign(camera_to_world[:3, 2] @ n))
    return float(np.sign((camera_to_world[:3, 3] - c) @ n))


def cut_interval(slices, rays, view, proj):
    """(lo, hi) per ray: the part of each ray that no cutting slice removes (its plane's camera side)."""
    lo = np.full(rays.t_enter.shape, -np.inf)
    hi = np.full(rays.t_enter.shape, np.inf)
    for s in slices:
        side = camera_side(s, view, proj)
        if not s.cut or side == 0.0:
            continue
        _, _, n, c = _plane(s)
        z0 = side * ((rays.origin - c) @ n)        # > 0 on the camera's side
        dz = side * (rays.direction @ n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -z0 / dz
        lo = np.where(dz < 0, np.maximum(lo, t), lo)
        hi = np.where(dz > 0, np.minimum(hi, t), hi)
        hi = np.where((dz == 0) & (z0 > 0), -np.inf, hi)
    return lo, hi
