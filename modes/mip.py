"""MIP (maximum intensity projection): the registry entry. GLSL: gpu_shaders/modes/mip.glsl;
numpy twin: reference/modes/mip.py."""

from ..reference.style import MIP_GAIN
from . import Mode, draw_range, range_intervals


def pack(style, data_range):
    """The top of the range is MIP_GAIN of the base colour (headroom below display white, as MIDA's MIP end)."""
    return {"range": [style.low, style.high, style.inverse_width(), 0.0],
            "color": [*(MIP_GAIN * float(c) for c in style.base_color), 0.0]}


def draw(layout, style):
    draw_range(layout, style)
    layout.prop(style, "base_color")


MODE = Mode(name="mip", label="MIP", description="Maximum intensity projection: the highest value of the "
            "range along the ray, in the base colour", properties=("range_low", "range_high", "base_color"),
            pack=pack, visible_intervals=range_intervals, draw=draw)
