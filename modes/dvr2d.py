"""DVR with a 2D transfer function (value x gradient magnitude): the registry entry. GLSL:
gpu_shaders/modes/dvr2d.glsl; numpy twin: reference/modes/dvr2d.py."""

from . import Mode, tf2d
from .shading import Shading


def _hull(style):
    if not style.visible or style.absorption <= 0.0:
        return None
    return tf2d.value_hull(style.tf2d, style.low, style.high)


def pack(style, data_range):
    hull = _hull(style)
    return {"range": [style.low, style.high, style.inverse_width() if hull else 0.0, style.absorption],
            "color": [*(hull or (1.0, 0.0)), 0.0, 0.0]}


def lut2d(style):
    return tf2d.bake(style.tf2d, style.low, style.high)


def visible_intervals(style):
    """The values some rectangle may colour (its gradient is not known per cell: every gradient)."""
    hull = _hull(style)
    return [hull] if hull else []


def draw(layout, style):
    col = layout.column(align=True)
    col.prop(style, "range_low", text="Range Low")
    col.prop(style, "range_high", text="High")
    row = layout.row()
    row.template_list("MIDA_UL_tf_rectangles", "", style, "tf2d", style, "tf2d_index", rows=3)
    col = row.column(align=True)
    col.context_pointer_set("mida_style", style)
    col.operator("mida.tf_rectangle_add", icon='ADD', text="")
    col.operator("mida.tf_rectangle_remove", icon='REMOVE', text="")
    layout.prop(style, "absorption")


MODE = Mode(name="dvr2d", label="DVR (2D TF)", description="Direct volume rendering with a 2D transfer function: "
            "rectangles in value x gradient magnitude, each with a colour and opacity",
            properties=("range_low", "range_high", "tf2d", "absorption"),
            pack=pack, visible_intervals=visible_intervals, draw=draw, lut2d=lut2d,
            shading=Shading(gradient_opacity=False))     # its accumulate shades with the gradient it reads anyway
