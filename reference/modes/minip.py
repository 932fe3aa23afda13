"""MinIP's numpy twin (gpu_shaders/modes/minip.glsl): the lowest value of the range along the ray,
composited once at the end, opaque, under what the ray gathered."""

import numpy as np

from . import range_sees as sees, range_visible as visible  # noqa: F401 (the mode's classify)
from .mip import Style


def style(region_style, data_range):
    s = region_style
    return Style(s.low, s.high, s.inverse_width(), np.asarray(s.base_color, np.float64))


def accumulate(acc, rows, s, v, x):
    f = (v - s.low) * s.inv_w
    falls = f < acc.fmin[rows]
    acc.fmin[rows] = np.where(falls, f, acc.fmin[rows])
    acc.min_c[rows] = np.where(falls[:, None], f[:, None] * s.color, acc.min_c[rows])
    return np.ones(len(v))


def stops_on_opacity(s):
    return True


def finish(acc):
    seen = acc.fmin <= 1.0
    acc.C = np.where(seen[..., None], acc.C + (1 - acc.A)[..., None] * acc.min_c, acc.C)
    acc.A = np.where(seen, 1.0, acc.A)
