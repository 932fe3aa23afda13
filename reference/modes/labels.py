"""The label colours' numpy twin (gpu_shaders/modes/labels.glsl): the volume's label map drawn in its
labels' colours, a surface where the ray enters a shown label (reference/labels.py pick: smooth
boundaries from the labels' interpolated indicators), of the label's colour and opacity, shaded by
the gradient of the label's indicator.

The map comes with the style: region_style.label_map, an object with `numbers` (uint8, the volume's
shape: 0 none, n the volume's n-th label) and `table` ((LABEL_COUNT + 1, 4): colour and opacity by
number, opacity 0 for a hidden label), which engine/frame.py resolve sets from the volume's labels
(segmentation/label_map.py); without one the mode draws nothing."""

from dataclasses import dataclass

import numpy as np

from ...constants import BISECTION_STEPS, LABEL_COUNT
from ...modes.labels import GAP_STEPS, GRADIENT_REACH
from .. import labels as smooth, shading


@dataclass
class Style:
    numbers: np.ndarray
    table: np.ndarray              # (LABEL_COUNT + 1, 4)
    shading: object                # the RegionStyle, for its shading (reference/shading.py)


@dataclass
class State:
    """Per pixel: the label of the ray's last sample of the mode (0 none) and its ray parameter."""
    last: np.ndarray
    last_t: np.ndarray


def init(shape):
    return State(np.zeros(shape, np.int64), np.full(shape, -np.inf))


def style(region_style, data_range):
    found = getattr(region_style, "label_map", None)
    if found is None:
        return Style(np.zeros((1, 1, 1), np.uint8), np.zeros((LABEL_COUNT + 1, 4)), region_style)
    return Style(np.asarray(found.numbers, np.uint8), np.asarray(found.table, np.float64), region_style)


def sees(s, lo, hi):
    """Every data value may lie in a label (the frame's macro cells are the labels' own)."""
    return np.ones(np.shape(lo), bool)


def visible(s, v):
    return np.ones(np.shape(v), bool)


def accumulate(acc, state, rows, s, v, x):
    shown = s.table[:, 3] > 0.0
    label, _, total = smooth.pick(s.numbers, shown, x.p)
    drawn = (total > 0.5) & (label > 0)
    label = np.where(drawn, label, 0)
    entering = drawn & ((state.last[rows] != label) | (x.t > state.last_t[rows] + GAP_STEPS * x.step))
    a = np.where(entering, s.table[label, 3], 0.0)
    c = s.table[label, :3]
    sel = np.flatnonzero(entering)
    if s.shading.shade and len(sel):
        # on the boundary, by bisection towards the sample before
        p, dp, ls = x.p[sel], x.dp[sel], label[sel]
        back, ahead = np.full(len(sel), -1.0), np.zeros(len(sel))
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (back + ahead)
            held = smooth.pick(s.numbers, shown, p + mid[:, None] * dp)
            same = (held[0] == ls) & (held[2] > 0.5)
            ahead = np.where(same, mid, ahead)
            back = np.where(same, back, mid)
        hit = 0.5 * (back + ahead)
        g = smooth.label_gradient(s.numbers, ls, p + hit[:, None] * dp, GRADIENT_REACH)
        n = shading.world_normal(g, x.world_to_index)
        flat = np.linalg.norm(n, axis=-1) == 0.0          # a cut through the label: it faces the viewer
        n[flat] = -x.direction[sel][flat]
        hits = x.take(sel)
        c = c.copy()
        c[sel] = shading.blinn_phong(c[sel], n, hits.world_position(hits.t + hit * x.step), hits.direction,
                                     shading.coefficients(s.shading),
                                     x.lights if s.shading.light_source == "SCENE" else ())
    acc.composite_sample(rows, c, a)
    state.last[rows] = label
    state.last_t[rows] = x.t
    return a


def stops_on_opacity(s):
    return True
