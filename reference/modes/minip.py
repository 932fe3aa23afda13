"""MinIP's numpy twin (gpu_shaders/modes/minip.glsl): the lowest value of the range along the ray,
composited once at the end, opaque, under what the ray gathered."""

from dataclasses import dataclass

import numpy as np

from . import range_sees as sees, range_visible as visible  # noqa: F401 (the mode's classify)
from .mip import Style


@dataclass
class State:
    """The shader's MinipState, per pixel: the lowest normalised value, 2 until one, and its colour."""
    fmin: np.ndarray
    min_c: np.ndarray


def init(shape):
    return State(np.full(shape, 2.0), np.zeros(shape + (3,)))


def style(region_style, data_range):
    s = region_style
    return Style(s.low, s.high, s.inverse_width(), np.asarray(s.base_color, np.float64))


def accumulate(acc, state, rows, s, v, x):
    f = (v - s.low) * s.inv_w
    falls = f < state.fmin[rows]
    state.fmin[rows] = np.where(falls, f, state.fmin[rows])
    state.min_c[rows] = np.where(falls[:, None], f[:, None] * s.color, state.min_c[rows])
    return np.ones(len(v))


def stops_on_opacity(s):
    return True


def finish(acc, state):
    seen = state.fmin <= 1.0
    acc.C = np.where(seen[..., None], acc.C + (1 - acc.A)[..., None] * state.min_c, acc.C)
    acc.A = np.where(seen, 1.0, acc.A)
