"""Isosurface: the registry entry. GLSL: gpu_shaders/modes/iso.glsl; numpy twin: reference/modes/iso.py."""

import math

import numpy as np

from ..constants import LUT_SIZE

from . import Mode
from .shading import Extinction, Shading, opacity_extinction


def pack(style, data_range):
    return {"range": [style.iso_value, 0.0, 0.0, 0.0],
            "color": [*map(float, style.base_color), style.opacity]}


def visible_intervals(style):
    """Every value at or above the iso value can be the first hit."""
    return [(style.iso_value, math.inf)]


def extinction(style, voxel_edge):
    """The solid at and above the iso value, of the surface's opacity per voxel edge."""
    sigma = float(opacity_extinction(style.opacity, voxel_edge))
    return Extinction(np.full((1, LUT_SIZE), sigma, np.float32), style.iso_value, 1.0, sigma)


def draw(layout, style):
    layout.prop(style, "iso_value")
    layout.prop(style, "base_color")
    layout.prop(style, "opacity", slider=True)


MODE = Mode(name="iso", label="Isosurface", description="The first surface where the value reaches the iso "
            "value, refined by bisection, shaded by its gradient",
            properties=("iso_value", "base_color", "opacity"),
            pack=pack, visible_intervals=visible_intervals, draw=draw,
            shading=Shading(switch=False, gradient_opacity=False),      # shaded in its finish, once per ray
            defers_colour=True, extinction=extinction)
