"""2D transfer functions (value x gradient magnitude) baked to the lookup texture dvr2d reads.
bpy-free.

A 2D TF is a list of rectangles (value low, high in data units; gradient low, high in fractions of
the style's range per voxel; r, g, b, opacity). A texel whose centre lies in rectangles gets their
opacity-weighted mean colour and the opacity 1 - prod(1 - a_i) (overlaps add up as layers do).
"""

import numpy as np

from ..constants import TF2D_GRADIENT_MAX, TF2D_SIZE


def bake(rectangles, low, high, size=TF2D_SIZE):
    """(size, size, 4) float32: [gradient row, value column] RGBA."""
    table = np.zeros((size, size, 4), np.float32)
    if not high > low:
        return table
    values = low + np.linspace(0.0, 1.0, size) * (high - low)
    gradients = np.linspace(0.0, 1.0, size) * TF2D_GRADIENT_MAX
    transmit = np.ones((size, size))
    weighted = np.zeros((size, size, 3))
    weights = np.zeros((size, size))
    for v0, v1, g0, g1, r, g, b, a in rectangles:
        inside = ((gradients[:, None] >= g0) & (gradients[:, None] <= g1)
                  & (values[None, :] >= v0) & (values[None, :] <= v1))
        alpha = np.where(inside, a, 0.0)
        transmit *= 1.0 - alpha
        weighted += alpha[..., None] * np.array([r, g, b])
        weights += alpha
    table[..., :3] = np.where(weights[..., None] > 0, weighted / np.maximum(weights, 1e-30)[..., None], 0.0)
    table[..., 3] = 1.0 - transmit
    return table


def value_hull(rectangles, low, high):
    """The values [a, b] some rectangle with opacity > 0 may colour, within the range, widened by one
    texel each side (the interpolation reaches that far); None when none."""
    if not high > low:
        return None
    spans = [(max(v0, low), min(v1, high)) for v0, v1, g0, g1, r, g, b, a in rectangles
             if a > 0 and v1 >= v0 and g1 >= g0 and g1 >= 0 and g0 <= TF2D_GRADIENT_MAX]
    spans = [(a, b) for a, b in spans if b >= a]
    if not spans:
        return None
    texel = (high - low) / (TF2D_SIZE - 1)
    return max(low, min(a for a, _ in spans) - texel), min(high, max(b for _, b in spans) + texel)
