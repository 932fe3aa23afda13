"""DVR's numpy twin (gpu_shaders/modes/dvr.glsl): the colour ramp over the range, front-to-back
compositing, a = 1 - exp(-mu ramp_opacity step)."""

from dataclasses import dataclass

import numpy as np

from ...constants import LUT_SIZE
from .. import ramp as ramp_table, shading


@dataclass
class Style:
    low: float
    high: float
    inv_w: float
    absorption: float
    table: np.ndarray             # (LUT_SIZE, 4): the ramp at the texel centres
    shading: object = None        # the RegionStyle, for its shading (reference/shading.py)


def style(region_style, data_range):
    s = region_style
    return Style(s.low, s.high, s.inverse_width(), s.absorption, ramp_table.table(s.ramp_points()), s)


def ramp(s, f):
    """The texture's lookup: linear between texel centres, clamped."""
    return ramp_table.at(s.table, f)


def _segments(s):
    """The value segments [x_i, x_i+1] between texel centres where the opacity may be > 0."""
    if s.inv_w == 0.0 or s.absorption <= 0.0:
        return np.zeros(0), np.zeros(0)
    x = s.low + np.arange(LUT_SIZE) / (LUT_SIZE - 1) * (s.high - s.low)
    positive = s.table[:, 3] > 0
    on = positive[:-1] | positive[1:]
    return x[:-1][on], x[1:][on]


def sees(s, lo, hi):
    a, b = _segments(s)
    lo, hi = np.asarray(lo), np.asarray(hi)
    return np.any((hi[..., None] >= a) & (lo[..., None] <= b), axis=-1)


def visible(s, v):
    if s.inv_w == 0.0 or s.absorption <= 0.0:
        return np.zeros(np.shape(v), bool)
    inside = (v >= s.low) & (v <= s.high)
    return inside & (ramp(s, (v - s.low) * s.inv_w)[:, 3] > 0)


def accumulate(acc, state, rows, s, v, x):
    rgba = ramp(s, (v - s.low) * s.inv_w)
    c, factor = shading.shade_sample(s.shading, x, rgba[:, :3], s.inv_w)
    a = 1.0 - np.exp(-s.absorption * rgba[:, 3] * factor * x.step)
    acc.composite_sample(rows, c, a)
    return a


def stops_on_opacity(s):
    return True
