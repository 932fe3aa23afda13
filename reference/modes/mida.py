"""MIDA's numpy twin (gpu_shaders/modes/mida.glsl): gamma -1 DVR, 0 MIDA, +1 MIP.

Equations: DESIGN.md "MIDA" (Bruckner and Groeller 2009). With f the sample's value
normalised over the range, delta its rise over the running maximum and
beta = 1 - delta (1 + min(gamma, 0)): C = beta C + (1 - beta A) a c,
A = beta A + (1 - beta A) a; for gamma > 0 the ray's MIP is blended in at the end.
"""

from dataclasses import dataclass

import numpy as np

from . import range_sees as sees, range_visible as visible  # noqa: F401 (the mode's classify)
from .. import ramp, shading
from ..style import MIP_GAIN


@dataclass
class State:
    """The shader's MidaState, per pixel: the running maximum (across regions), the colour of the
    sample that set it and its region's MIP share."""
    fmax: np.ndarray
    mip_c: np.ndarray
    mip_gamma: np.ndarray


def init(shape):
    return State(np.zeros(shape), np.zeros(shape + (3,)), np.zeros(shape))


@dataclass
class Style:
    """What the shader's Style holds for MIDA, from the region's RegionStyle."""
    low: float
    high: float
    inv_w: float                  # 1 / (high - low), 0 when the range is empty
    gamma: float
    color: np.ndarray             # compensated base colour
    opacity: float
    ramp: np.ndarray = None       # the colour ramp at LUT_SIZE texel centres, or None: the base colour
    shading: object = None        # the RegionStyle, for its shading (reference/shading.py)
    mip_gain: float = 1.0         # the MIP colour over the accumulated one (see mip_gain)


def mip_gain(s, data_range):
    """The MIP colour's gain over the accumulated colour's: from the compensation gain at gamma 0 to
    MIP_GAIN at gamma +1 (written from reference.style's rule, apart from RegionStyle.mip_ratio)."""
    gain = max(s.compensation_gain(*data_range), 1e-12)
    g = min(max(s.gamma, 0.0), 1.0)
    return (gain + g * (MIP_GAIN - gain)) / gain


def style(region_style, data_range):
    s = region_style
    if s.use_ramp:
        return Style(s.low, s.high, s.inverse_width(), s.gamma, np.full(3, s.compensation_gain(*data_range)),
                     s.opacity, ramp.table(s.ramp_points()), s, mip_gain(s, data_range))
    return Style(s.low, s.high, s.inverse_width(), s.gamma, s.compensated_color(*data_range), s.opacity,
                 None, s, mip_gain(s, data_range))


def accumulate(acc, state, rows, s, v, x):
    """Composite the visible samples v at acc's pixels rows (x: reference.mida.Samples); returns
    their opacity."""
    exponent = x.exponent
    f = (v - s.low) * s.inv_w
    c = f[:, None] * s.color
    if s.ramp is not None:      # the ramp's colour at f (its lookup as DVR reads it)
        c = c * ramp.at(s.ramp, f)[:, :3]
    c, factor = shading.shade_sample(s.shading, x, c, s.inv_w)
    a = 1.0 - np.power(np.maximum(1.0 - s.opacity * f * factor, 0.0), exponent)
    fm = state.fmax[rows]
    rises = f > fm
    delta = np.where(rises, f - fm, 0.0)
    beta = 1.0 - delta * (1.0 + min(s.gamma, 0.0))
    A, C = acc.A[rows], acc.C[rows]
    acc.C[rows] = beta[:, None] * C + ((1 - beta * A) * a)[:, None] * c
    acc.A[rows] = beta * A + (1 - beta * A) * a
    state.fmax[rows] = np.where(rises, f, fm)
    state.mip_c[rows] = np.where(rises[:, None], c * s.mip_gain, state.mip_c[rows])
    state.mip_gamma[rows] = np.where(rises, max(s.gamma, 0.0), state.mip_gamma[rows])
    return a


def stops_on_opacity(s):
    """Only pure DVR (beta always 1) may stop the ray on opacity alone."""
    return s.gamma <= -1.0


def settled(state):
    """Where the running maximum is at the top of the range: beta stays 1, the ray may stop on opacity."""
    return state.fmax >= 1.0


def finish(acc, state):
    """Blend each ray's MIP once, with the gamma of the region that set its maximum."""
    g = state.mip_gamma
    acc.C = g[..., None] * state.mip_c + (1 - g[..., None]) * acc.C
    acc.A = g * state.fmax + (1 - g) * acc.A
