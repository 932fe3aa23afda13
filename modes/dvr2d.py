"""DVR with a 2D transfer function (value x gradient magnitude): the registry entry. GLSL:
gpu_shaders/modes/dvr2d.glsl; numpy twin: reference/modes/dvr2d.py."""

import numpy as np

from ..constants import TF2D_GRADIENT_MAX
from . import Mode, tf2d
from .shading import Extinction, Shading, value_axis


INITIAL_OPACITY = 0.5        # of the first rectangle (initial_state): the body's surface reads, with depth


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


def extinction(style, voxel_edge):
    """Its absorption at the 2D TF's opacity, over value and gradient (the value axis resampled to the
    table's texels)."""
    if _hull(style) is None:
        return None
    alpha = lut2d(style)[..., 3].astype(np.float64)          # [gradient row, value column]
    columns = np.linspace(0.0, 1.0, alpha.shape[1])
    table = np.stack([np.interp(value_axis(), columns, row) for row in alpha])
    return Extinction(style.absorption * table, style.low, style.inverse_width())


def initial_state(style, visible_range):
    """A style chosen for DVR 2D without a rectangle gets one over its visible range, at every gradient, in
    its base colour: a 2D transfer function without rectangles draws nothing."""
    if len(style.tf2d):
        return {}
    low, high = visible_range
    return {"tf2d": [(low, high, 0.0, TF2D_GRADIENT_MAX, *style.base_color, INITIAL_OPACITY)]}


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
            shading=Shading(gradient_opacity=False),     # its accumulate shades with the gradient it reads anyway
            extinction=extinction, initial_state=initial_state)
