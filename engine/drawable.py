"""Why a volume would render as a black image, for the command line to refuse it and F12 and the
viewport to say so (they draw it black): voxels that all hold one value neither region's style draws,
values beyond the texture format or the march's 32-bit arithmetic, a volume too far from the origin
for Blender's 32-bit positions. bpy-free."""

import numpy as np

from .. import modes
from . import framing

HALF_MAX = 65504.0          # the largest R16F value: larger ones become inf in the texture
FLOAT32_SAFE = 1e37         # beyond it the march's (v - low) / (high - low) overflows or loses its scale
# Blender keeps positions in 32-bit floats (a step of 2^-23 of the distance): further from the origin
# than this many times its size, a volume cannot be framed (the camera lands off it).
FAR_RATIO = 2.0 ** 23 / 100

HALF_FLOAT, BEYOND_FLOAT32, ONE_VALUE, TOO_FAR = "half_float", "beyond_float32", "one_value", "too_far"


def problem(grid, styles, texture_format, index_to_world):
    """(kind, what is wrong, the value it is about) for the first reason the volume draws black, or
    None; styles: its regions' RegionStyles (reference/style.py)."""
    vmin, vmax = grid.value_min, grid.value_max
    largest = max(abs(vmin), abs(vmax))
    if texture_format == 'R16F' and largest > HALF_MAX:
        return HALF_FLOAT, f"values up to {largest:g} do not fit the R16F texture format (at most {HALF_MAX:g})", largest
    ends = [abs(v) for style in styles if "range_low" in modes.of_style(style).properties
            for v in (style.low, style.high)]
    if max([largest] + ends) > FLOAT32_SAFE:
        top = max([largest] + ends)
        return BEYOND_FLOAT32, (f"values or ranges up to {top:g} are beyond the renderer's 32-bit arithmetic "
                                f"(at most {FLOAT32_SAFE:g})"), top
    if vmin == vmax and not any(low < vmin <= high for style in styles
                                for low, high in modes.of_style(style).visible_intervals(style)):
        return ONE_VALUE, f"every voxel holds {vmin:g}, which neither region's style draws", vmin
    corners = framing.box_corners(index_to_world, grid.shape)
    size = float(np.max(np.ptp(corners, axis=0)))
    far = float(np.max(np.abs(corners)))
    if not (np.isfinite(size) and np.isfinite(far)) or size <= 0 or far > FAR_RATIO * size:
        return TOO_FAR, (f"it lies {far:g} units from the origin, {far / max(size, 1e-300):.3g} times its size: too "
                         f"far for Blender's 32-bit positions to frame it (at most {FAR_RATIO:g} times)"), far
    return None


# What a user of the add-on's panels does about each (the command line says its options instead)
REMEDIES = {HALF_FLOAT: "set Volume Precision to Float",
            BEYOND_FLOAT32: "rescale the data",
            ONE_VALUE: "set a style's range around that value",
            TOO_FAR: "move it nearer the origin"}


def note(grid, styles, texture_format, index_to_world):
    """The sentence the frame shows for a volume that draws black (with what to do), or ''."""
    found = problem(grid, styles, texture_format, index_to_world)
    if found is None:
        return ""
    kind, fact, _ = found
    return f"draws nothing: {fact}; {REMEDIES[kind]}"
