"""The isosurface's numpy twin (gpu_shaders/modes/iso.glsl): the first sample at or above the iso
value, refined by bisection towards the grid point before it, shaded. The shader adds the hit's
colour in its finish (first among the finishes), the twin at once: the same sum, so the twin's state
is the hit alone and it has no finish."""

from dataclasses import dataclass

import numpy as np

from ...constants import BISECTION_STEPS, FAR_DEPTH
from ...volume.sampling import trilinear
from .. import shading


@dataclass
class Style:
    iso: float
    color: np.ndarray
    opacity: float
    shading: object               # the RegionStyle, for its shading (reference/shading.py)


@dataclass
class State:
    """Per pixel: whether the ray has hit the surface."""
    hit: np.ndarray


def init(shape):
    return State(np.zeros(shape, bool))


def style(region_style, data_range):
    s = region_style
    return Style(s.iso_value, np.asarray(s.base_color, np.float64), s.opacity, s)


def sees(s, lo, hi):
    return np.asarray(hi) >= s.iso


def visible(s, v):
    return v >= s.iso


def accumulate(acc, state, rows, s, v, x):
    a = np.zeros(len(v))
    fresh = np.flatnonzero(~state.hit[rows])
    if not len(fresh):
        return a
    r = (rows[0][fresh], rows[1][fresh])
    p, dp = x.p[fresh], x.dp[fresh]
    back, ahead = np.full(len(fresh), -1.0), np.zeros(len(fresh))
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (back + ahead)
        above = trilinear(x.values, p + mid[:, None] * dp) >= s.iso
        ahead = np.where(above, mid, ahead)
        back = np.where(above, back, mid)
    hit = 0.5 * (back + ahead)
    hits = x.take(fresh)
    normal = shading.gradient_normal(x.values, p + hit[:, None] * dp, x.world_to_index)
    lights = x.lights if s.shading.light_source == "SCENE" else ()
    c = shading.blinn_phong(np.broadcast_to(s.color, p.shape), normal, hits.world_position(hits.t + hit * x.step),
                            hits.direction, shading.coefficients(s.shading), lights)
    alpha = s.opacity
    A = acc.A[r]
    acc.C[r] = acc.C[r] + ((1 - A) * alpha)[:, None] * c
    acc.A[r] = A + (1 - A) * alpha
    state.hit[r] = True
    if alpha > 0:
        depth = hits.depth(hits.t + hit * x.step)
        acc.depth[r] = np.where(acc.depth[r] == FAR_DEPTH, depth, acc.depth[r])
    a[fresh] = alpha
    return a


def stops_on_opacity(s):
    return True
