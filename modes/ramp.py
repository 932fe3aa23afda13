"""Colour ramps (1D transfer functions) baked to the lookup texture the shaders read. bpy-free.

A ramp is a style's list of points (position in [0, 1] over its range, r, g, b, opacity),
linear in between (reference.style.RegionStyle.ramp_points); it is baked to LUT_SIZE texels, the
first at the range's low end, the last at its high end, and the shader interpolates linearly
between texel centres (march_common.glsl ramp_at).
"""

import numpy as np

from ..constants import LUT_SIZE

# (layout, style) -> None: the data's histogram over the style's range, drawn above the ramp; set by
# ui/histogram_images.py while the add-on is registered (this module stays free of bpy and the UI)
draw_histogram = None


def bake(points, size=LUT_SIZE):
    """(size, 4) float32 RGBA of the ramp at the texel centres."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 5)
    x = np.linspace(0.0, 1.0, size)
    return np.stack([np.interp(x, pts[:, 0], pts[:, 1 + c]) for c in range(4)], -1).astype(np.float32)


def opaque_intervals(table, low, high):
    """The data values [(a, b)] where the baked ramp's opacity may be > 0, over [low, high]: each run
    of texels with opacity > 0, widened by one texel each side (the interpolation reaches that far)."""
    if not high > low:
        return []
    nonzero = np.asarray(table)[:, 3] > 0.0
    size = len(nonzero)
    intervals = []
    i = 0
    while i < size:
        if not nonzero[i]:
            i += 1
            continue
        j = i
        while j + 1 < size and nonzero[j + 1]:
            j += 1
        a = low + max(i - 1, 0) / (size - 1) * (high - low)
        b = low + min(j + 1, size - 1) / (size - 1) * (high - low)
        if intervals and a <= intervals[-1][1]:
            intervals[-1] = (intervals[-1][0], b)
        else:
            intervals.append((a, b))
        i = j + 1
    return intervals


def draw(layout, style):
    """The style's colour ramp on the panel: Blender's ColorRamp widget on the style's ramp texture
    (MIDA_RegionStyle.ramp), over the range, the data's histogram over the same range above it; without
    a ramp, the base colour and a button that makes one."""
    if style.ramp is None:
        layout.prop(style, "base_color")
        row = layout.row()
        row.context_pointer_set("mida_style", style)
        row.operator("mida.style_ramp_new", icon='ADD')
        return
    box = layout.box()
    box.label(text=f"Ramp over {style.range_low:g} .. {style.range_high:g}")
    if draw_histogram is not None:
        draw_histogram(box, style)
    box.template_color_ramp(style.ramp, "color_ramp", expand=True)
    layout.prop(style, "ramp", text="Ramp")
