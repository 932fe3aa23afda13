"""The 2D transfer function's numpy twin (gpu_shaders/modes/dvr2d.glsl): colour and opacity by value
and gradient magnitude, a = 1 - exp(-mu opacity step)."""

from dataclasses import dataclass

import numpy as np

from ...constants import TF2D_GRADIENT_MAX, TF2D_SIZE
from .. import shading


@dataclass
class Style:
    low: float
    high: float
    inv_w: float
    absorption: float
    table: np.ndarray             # (TF2D_SIZE, TF2D_SIZE, 4) [gradient, value]
    hull: tuple                   # values a rectangle may colour, or None
    shading: object


def _table(rectangles, low, high):
    """Each texel centre: inside which rectangles (written apart from modes/tf2d.py)."""
    n = TF2D_SIZE
    v = low + (high - low) * np.arange(n) / (n - 1)
    g = TF2D_GRADIENT_MAX * np.arange(n) / (n - 1)
    G, V = np.meshgrid(g, v, indexing="ij")
    colour_sum, alpha_sum, clear = np.zeros((n, n, 3)), np.zeros((n, n)), np.ones((n, n))
    for v0, v1, g0, g1, r, gr, b, a in rectangles:
        alpha = a * ((V >= v0) & (V <= v1) & (G >= g0) & (G <= g1))
        colour_sum += alpha[..., None] * (r, gr, b)
        alpha_sum += alpha
        clear *= 1 - alpha
    rgb = colour_sum / np.where(alpha_sum > 0, alpha_sum, 1.0)[..., None]
    return np.concatenate([rgb, (1 - clear)[..., None]], -1).astype(np.float32).astype(np.float64)


def style(region_style, data_range):
    s = region_style
    hull = None
    if s.visible and s.absorption > 0:
        texel = (s.high - s.low) / (TF2D_SIZE - 1)
        spans = [(max(r[0], s.low), min(r[1], s.high)) for r in s.tf2d
                 if r[7] > 0 and r[3] >= r[2] and r[3] >= 0 and r[2] <= TF2D_GRADIENT_MAX]
        spans = [(a, b) for a, b in spans if b >= a]
        if spans:
            hull = (max(s.low, min(a for a, _ in spans) - texel), min(s.high, max(b for _, b in spans) + texel))
    return Style(s.low, s.high, s.inverse_width() if hull else 0.0, s.absorption, _table(s.tf2d, s.low, s.high),
                 hull, s)


def lookup(s, f, gradient):
    x = np.clip(f, 0, 1) * (TF2D_SIZE - 1)
    y = np.clip(gradient / TF2D_GRADIENT_MAX, 0, 1) * (TF2D_SIZE - 1)
    i = np.minimum(x.astype(np.int64), TF2D_SIZE - 2)
    j = np.minimum(y.astype(np.int64), TF2D_SIZE - 2)
    wx, wy = (x - i)[:, None], (y - j)[:, None]
    t = s.table
    top = (1 - wx) * t[j, i] + wx * t[j, i + 1]
    bottom = (1 - wx) * t[j + 1, i] + wx * t[j + 1, i + 1]
    return (1 - wy) * top + wy * bottom


def sees(s, lo, hi):
    if s.hull is None or s.inv_w == 0.0:
        return np.zeros(np.shape(lo), bool)
    return (np.asarray(hi) >= s.hull[0]) & (np.asarray(lo) <= s.hull[1])


def visible(s, v):
    if s.hull is None or s.inv_w == 0.0:
        return np.zeros(np.shape(v), bool)
    return (v >= s.hull[0]) & (v <= s.hull[1])


def accumulate(acc, state, rows, s, v, x):
    g = shading.index_gradient(x.values, x.p)
    rgba = lookup(s, (v - s.low) * s.inv_w, 0.5 * np.linalg.norm(g, axis=-1) * s.inv_w)
    c = rgba[:, :3]
    st = s.shading
    if st.shade:
        c = shading.blinn_phong(c, shading.world_normal(g, x.world_to_index), x.world_position(), x.direction,
                                shading.coefficients(st), x.lights if st.light_source == "SCENE" else ())
    a = 1.0 - np.exp(-s.absorption * rgba[:, 3] * x.step)
    acc.composite_sample(rows, c, a)
    return a


def stops_on_opacity(s):
    return True
