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


def cell_majorants(cells, regions, extra=None):
    """float32 (cells' shape): each macro cell's majorant of the traced regions' media, as the path
    tracer reads it (gpu_shaders/modes/cinematic.glsl cinematic_track, majorant_cells_tex): of each
    region, packed as it is for the uniform block (its range, color and majorant members, float32), the
    largest majorant-table entry over the parts of the range the cell's [min, max] meets (0 where its
    hull of visible values misses the cell); the largest of the regions'. cells: the march's
    (volume_cache.cells_data: a cell no style sees holds (+inf, < 0), which meets nothing). The shader's
    float32 arithmetic, step by step, so that each cell gets the bins the shader's loop gave. extra:
    a medium's majorant a cell (the scene's meshes, volume/occupancy.py cell_maxima), added."""
    cells = np.asarray(cells, np.float32)
    lo_values, hi_values = cells[..., 0], cells[..., 1]
    mu = np.zeros(cells.shape[:-1], np.float32)
    bins = np.float32(MAJORANT_BINS)
    with np.errstate(invalid="ignore", over="ignore"):
        for rng, color, table in regions:
            rng, color = np.asarray(rng, np.float32), np.asarray(color, np.float32)
            table = np.asarray(table, np.float32).ravel()[:MAJORANT_BINS]
            sees = (rng[2] != 0.0) & (hi_values >= color[0]) & (lo_values <= color[1])
            first = np.floor((np.maximum(lo_values, rng[0]) - rng[0]) * rng[2] * bins)
            last = np.floor((np.minimum(hi_values, rng[1]) - rng[0]) * rng[2] * bins)
            first = np.clip(np.where(sees, first, 0.0), 0, MAJORANT_BINS - 1).astype(np.int64)
            last = np.clip(np.where(sees, last, 0.0), 0, MAJORANT_BINS - 1).astype(np.int64)
            region = np.zeros_like(mu)
            for b in range(MAJORANT_BINS):
                region = np.where((first <= b) & (b <= last), np.maximum(region, table[b]), region)
            mu = np.maximum(mu, np.where(sees, region, np.float32(0.0)))
    return mu if extra is None else mu + np.asarray(extra, np.float32)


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
            monte_carlo=True, features=lambda style: {"WITH_CELL_MAJORANTS"})
