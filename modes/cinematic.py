"""Cinematic: Monte Carlo volumetric path tracing of the style's medium, the registry entry. It takes
over the whole ray (Mode.traces_ray). GLSL: gpu_shaders/modes/cinematic.glsl; numpy twin:
reference/modes/cinematic.py.

The medium: extinction density x the ramp's opacity per world unit, albedo the ramp's colour,
Henyey-Greenstein scattering of anisotropy g, or, where the gradient is strong and the style's
`surface` asks, a surface BRDF (Kroes' hybrid scattering); lit by the scene's lights (with their
size: soft sun, sphere lights, area lights) and the World (its colour or environment texture).
"""

import numpy as np

from . import Mode, draw_range, ramp
from ..constants import MAJORANT_BINS

# Kroes et al. 2012's hybrid: surface scattering with probability 1 - exp(-HYBRID_SCALE surface^3 m), m the
# gradient's magnitude in fractions of the range per voxel (a step of the whole range over a voxel: 0.5)
HYBRID_SCALE = 25.0


def lut(style):
    return ramp.bake(style.ramp_points())


def _intervals(style):
    if not style.visible or style.density <= 0.0:
        return []
    return ramp.opaque_intervals(lut(style), style.low, style.high)


def majorants(table, bins=MAJORANT_BINS):
    """(bins,) the largest opacity of the ramp (a (n, 4) table, linear between texel centres) over each
    bins-th of the range: the texels from the one at or before a part's start to the one at or after
    its end bound the interpolated ramp there."""
    opacity = np.asarray(table, np.float64)[:, 3]
    last = len(opacity) - 1
    return np.array([opacity[int(np.floor(b * last / bins)):int(np.ceil((b + 1) * last / bins)) + 1].max()
                     for b in range(bins)])


def pack(style, data_range):
    intervals = _intervals(style)
    hull = [intervals[0][0], intervals[-1][1]] if intervals else [1.0, 0.0]
    return {"range": [style.low, style.high, style.inverse_width() if intervals else 0.0, style.density],
            "color": [*hull, style.anisotropy, float(max(int(style.max_bounces), 1))],
            # the hybrid: HYBRID_SCALE surface^3 (0: phase function only), and the BRDF's Lambert and
            # Blinn-Phong weights (they sum to 1) and exponent
            "params": [HYBRID_SCALE * style.surface ** 3, 1.0 - style.surface_specular, style.surface_specular,
                       max(style.surface_shininess, 1.0)],
            # float32 rounds the shader's sample opacity within a part of 1e-7: a bound a little above
            "majorant": style.density * majorants(lut(style)) * (1.0 + 1.0e-5)}


def visible_intervals(style):
    """Where the ramp's opacity may be > 0, within the range (the medium's values)."""
    return _intervals(style)


def draw(layout, style):
    draw_range(layout, style)
    ramp.draw(layout, style)
    col = layout.column(align=True)
    col.prop(style, "density")
    col.prop(style, "anisotropy", slider=True)
    col.prop(style, "max_bounces")
    col = layout.column(align=True)
    col.prop(style, "surface", slider=True)
    col.prop(style, "surface_specular", slider=True)
    col.prop(style, "surface_shininess")


MODE = Mode(name="cinematic", label="Cinematic", description="Path-traced volume (cinematic rendering): the "
            "colour ramp as albedo and density, scattering the scene's lights and the World",
            properties=("range_low", "range_high", "ramp", "base_color", "density", "anisotropy", "max_bounces",
                        "surface", "surface_specular", "surface_shininess"),
            pack=pack, visible_intervals=visible_intervals, draw=draw, lut=lut, traces_ray=True,
            monte_carlo=True)
