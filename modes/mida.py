"""MIDA (gamma -1 DVR, 0 MIDA, +1 MIP): the registry entry. GLSL: gpu_shaders/modes/mida.glsl;
numpy twin: reference/modes/mida.py."""

import numpy as np

from . import Mode, draw_range, ramp, range_intervals
from .shading import Extinction, Shading, gradient_factor, opacity_extinction, value_axis


def pack(style, data_range):
    color = style.compensated_color(*data_range)
    if style.use_ramp:           # the ramp gives the colour; the base colour's place holds the gain
        color = style.compensation_gain(*data_range) * np.ones(3)
    return {"range": [style.low, style.high, style.inverse_width(), style.gamma],
            "color": [color[0], color[1], color[2], style.opacity],
            "params": [1.0 if style.use_ramp else 0.0, 0.0, 0.0, 0.0],
            "gains": [style.mip_ratio(*data_range), 0.0, 0.0, 0.0]}


def lut(style):
    return ramp.bake(style.ramp_points()) if style.use_ramp else None


def visible_intervals(style):
    """Values in [low, high] are drawn (opacity 0 still sets the running maximum); an empty range
    draws nothing."""
    return range_intervals(style)


def extinction(style, voxel_edge):
    """Its opacity per voxel edge, opacity f (the DVR end's absorption; the running maximum's beta is
    the view's, not the light's)."""
    if not style.visible:
        return None
    alpha = style.opacity * value_axis()
    factor = gradient_factor(style.gradient_opacity)
    return Extinction(opacity_extinction(alpha[None] if factor is None else factor * alpha, voxel_edge),
                      style.low, style.inverse_width())


def draw(layout, style):
    draw_range(layout, style)
    layout.prop(style, "use_ramp")
    if style.use_ramp:
        ramp.draw(layout, style)
    else:
        layout.prop(style, "base_color")
    layout.prop(style, "gamma", slider=True)
    layout.prop(style, "opacity", slider=True)
    col = layout.column(align=True)
    col.prop(style, "brightness", text="Brightness")
    col.prop(style, "brightness_floor", text="Floor")


def stops_on_opacity(style):
    """Only pure DVR (beta always 1) stops a ray on opacity alone (modes/mida.glsl, the twin's)."""
    return style.gamma <= -1.0


MODE = Mode(name="mida", label="MIDA", description="Maximum intensity difference accumulation: gamma -1 is "
            "direct volume rendering, 0 MIDA, +1 maximum intensity projection",
            properties=("range_low", "range_high", "base_color", "gamma", "opacity", "brightness",
                        "brightness_floor", "use_ramp", "ramp"),
            pack=pack, visible_intervals=visible_intervals, draw=draw, lut=lut,
            features=lambda style: {"WITH_RAMP"} if style.use_ramp else set(), shading=Shading(),
            ramp_optional=True, extinction=extinction, stops_on_opacity=stops_on_opacity)
