"""A colour ramp as the shaders read it (march_common.glsl ramp_at), the twin of modes/ramp.py's bake:
the ramp's points sampled at LUT_SIZE texel centres over the range (float32, as the texture holds
them), linear between the centres, clamped. The DVR and MIDA twins read their ramps through it."""

import numpy as np

from ..constants import LUT_SIZE


def table(points):
    """(LUT_SIZE, 4) float64 of the texels: the points (position, r, g, b, opacity), linear between."""
    points = np.array(points, np.float64)
    x = np.linspace(0.0, 1.0, LUT_SIZE)
    texels = np.stack([np.interp(x, points[:, 0], points[:, 1 + c]) for c in range(4)], -1)
    return texels.astype(np.float32).astype(np.float64)


def at(texels, f):
    """RGBA (m, 4) of the table at normalised values f (m,)."""
    x = np.clip(f, 0.0, 1.0) * (LUT_SIZE - 1)
    i = np.minimum(x.astype(np.int64), LUT_SIZE - 2)
    w = (x - i)[:, None]
    return (1 - w) * texels[i] + w * texels[i + 1]
