"""MIP's numpy twin (gpu_shaders/modes/mip.glsl): the highest value of the range along the ray,
composited once at the end under what the ray gathered."""

from dataclasses import dataclass

import numpy as np

from ..style import MIP_GAIN
from . import range_sees as sees, range_visible as visible  # noqa: F401 (the mode's classify)


@dataclass
class Style:
    low: float
    high: float
    inv_w: float
    color: np.ndarray


@dataclass
class State:
    """The shader's MipState, per pixel: the highest normalised value and its colour."""
    peak: np.ndarray
    peak_c: np.ndarray


def init(shape):
    return State(np.zeros(shape), np.zeros(shape + (3,)))


def style(region_style, data_range):
    """The top of the range is MIP_GAIN of the base colour."""
    s = region_style
    return Style(s.low, s.high, s.inverse_width(), MIP_GAIN * np.asarray(s.base_color, np.float64))


def accumulate(acc, state, rows, s, v, x):
    f = (v - s.low) * s.inv_w
    rises = f > state.peak[rows]
    state.peak[rows] = np.where(rises, f, state.peak[rows])
    state.peak_c[rows] = np.where(rises[:, None], f[:, None] * s.color, state.peak_c[rows])
    return f


def stops_on_opacity(s):
    return True


def finish(acc, state):
    acc.C = acc.C + (1 - acc.A)[..., None] * state.peak_c
    acc.A = acc.A + (1 - acc.A) * state.peak
