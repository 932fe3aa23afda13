"""MinIP (minimum intensity projection): the registry entry. GLSL: gpu_shaders/modes/minip.glsl;
numpy twin: reference/modes/minip.py."""

from . import Mode


def pack(style, data_range):
    return {"range": [style.low, style.high, style.inverse_width(), 0.0],
            "color": [*map(float, style.base_color), 1.0]}


def visible_intervals(style):
    return [(style.low, style.high)] if style.visible else []


def draw(layout, style):
    col = layout.column(align=True)
    col.prop(style, "range_low", text="Range Low")
    col.prop(style, "range_high", text="High")
    layout.prop(style, "base_color")


MODE = Mode(name="minip", label="MinIP", description="Minimum intensity projection: the lowest value of the "
            "range along the ray, in the base colour", properties=("range_low", "range_high", "base_color"),
            pack=pack, visible_intervals=visible_intervals, draw=draw)
