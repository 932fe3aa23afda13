"""MinIP (minimum intensity projection): the registry entry. GLSL: gpu_shaders/modes/minip.glsl;
numpy twin: reference/modes/minip.py."""

from . import Mode, draw_range, range_intervals


def pack(style, data_range):
    return {"range": [style.low, style.high, style.inverse_width(), 0.0],
            "color": [*map(float, style.base_color), 1.0]}


def draw(layout, style):
    draw_range(layout, style)
    layout.prop(style, "base_color")


MODE = Mode(name="minip", label="MinIP", description="Minimum intensity projection: the lowest value of the "
            "range along the ray, in the base colour", properties=("range_low", "range_high", "base_color"),
            pack=pack, visible_intervals=range_intervals, draw=draw)
