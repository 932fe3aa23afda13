"""Hidden's numpy twin (gpu_shaders/modes/hidden.glsl): the region draws nothing, keeps no state."""

import numpy as np


def style(region_style, data_range):
    return None


def sees(s, lo, hi):
    return np.zeros(np.shape(lo), bool)


def visible(s, v):
    return np.zeros(np.shape(v), bool)


def accumulate(acc, state, rows, s, v, x):
    return np.zeros(len(v))


def stops_on_opacity(s):
    return True
