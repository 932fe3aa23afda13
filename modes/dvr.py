"""DVR with a 1D transfer function (colour ramp): the registry entry. GLSL: gpu_shaders/modes/dvr.glsl;
numpy twin: reference/modes/dvr.py."""

import numpy as np

from . import Mode, ramp
from .shading import Extinction, Shading, gradient_factor


def _intervals(style):
    if not style.visible or style.absorption <= 0.0:
        return []
    return ramp.opaque_intervals(lut(style), style.low, style.high)


def pack(style, data_range):
    intervals = _intervals(style)
    hull = [intervals[0][0], intervals[-1][1]] if intervals else [1.0, 0.0]
    return {"range": [style.low, style.high, style.inverse_width() if intervals else 0.0, style.absorption],
            "color": [*hull, 0.0, 0.0]}


def lut(style):
    return ramp.bake(style.ramp_points())


def visible_intervals(style):
    """Where the ramp's opacity may be > 0, within the range."""
    return _intervals(style)


def extinction(style, voxel_edge):
    """Its absorption at the ramp's opacity (and the gradient's factor where it modulates the opacity)."""
    if not _intervals(style):
        return None
    row = style.absorption * lut(style)[:, 3].astype(np.float64)
    factor = gradient_factor(style.gradient_opacity)
    return Extinction(row[None] if factor is None else factor * row, style.low, style.inverse_width())


def draw(layout, style):
    col = layout.column(align=True)
    col.prop(style, "range_low", text="Range Low")
    col.prop(style, "range_high", text="High")
    ramp.draw(layout, style)
    layout.prop(style, "absorption")


MODE = Mode(name="dvr", label="DVR (1D TF)", description="Direct volume rendering with a colour ramp over the "
            "range (colour and opacity); opacity as absorption per unit length",
            properties=("range_low", "range_high", "ramp", "base_color", "absorption"),
            pack=pack, visible_intervals=visible_intervals, draw=draw, lut=lut, shading=Shading(),
            extinction=extinction)
