"""Isosurface: the registry entry. GLSL: gpu_shaders/modes/iso.glsl; numpy twin: reference/modes/iso.py."""

import math

from . import Mode
from .shading import Shading


def pack(style, data_range):
    return {"range": [style.iso_value, 0.0, 0.0, 0.0],
            "color": [*map(float, style.base_color), style.opacity]}


def visible_intervals(style):
    """Every value at or above the iso value can be the first hit."""
    return [(style.iso_value, math.inf)]


def draw(layout, style):
    layout.prop(style, "iso_value")
    layout.prop(style, "base_color")
    layout.prop(style, "opacity", slider=True)


MODE = Mode(name="iso", label="Isosurface", description="The first surface where the value reaches the iso "
            "value, refined by bisection, shaded by its gradient",
            properties=("iso_value", "base_color", "opacity"),
            pack=pack, visible_intervals=visible_intervals, draw=draw,
            shading=Shading(switch=False, gradient_opacity=False),      # shaded in its finish, once per ray
            defers_colour=True)
