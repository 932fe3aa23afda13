"""The rendering modes of a region's style, one registry entry each. bpy-free.

A mode is three files, named by the mode: its registry entry modes/<name>.py
(MODE: the properties it reads, how it packs its style into the uniform block,
the values it can see, its panel rows, the capabilities it declares), its GLSL
gpu_shaders/modes/<name>.glsl (its per-ray state and init, classify, accumulate,
finish: gpu_shaders.MODE_FUNCTIONS) and its numpy twin reference/modes/<name>.py
(the same functions). Adding one adds its name to NAMES and touches no other
mode; nothing outside these files names it (tests/test_modes.py checks):
docs/modes.md.
"""

from dataclasses import dataclass
import importlib
from typing import Callable

from .shading import Shading

NAMES = ("mida", "dvr", "dvr2d", "mip", "minip", "iso", "cinematic", "labels", "hidden")          # the registered modes, in the order the UI lists them


@dataclass(frozen=True)
class Mode:
    name: str              # the files' name, the GLSL functions' prefix, RegionStyle.mode
    label: str
    description: str
    properties: tuple      # the MIDA_RegionStyle properties the mode reads (props.py)
    pack: Callable         # (RegionStyle, (data min, data max)) -> {"range": 4 floats, "color": 4 floats}
    visible_intervals: Callable   # RegionStyle -> [(low, high)]: the data values it can ever draw
    draw: Callable         # (layout, MIDA_RegionStyle) -> None: the mode's rows of the style panel
    lut: Callable = None   # RegionStyle -> (LUT_SIZE, 4) float32 or None: its colour ramp (modes/ramp.py), if it reads one
    lut2d: Callable = None  # RegionStyle -> (TF2D_SIZE, TF2D_SIZE, 4) float32: its 2D transfer function (modes/tf2d.py)
    features: Callable = None   # RegionStyle -> set of ray march defines the style needs compiled in
                                # (WITH_RAMP; its shading's WITH_SHADING comes from its capability):
                                # llvmpipe pays for code in the loop even where a uniform branch skips it
    shading: Shading = None           # its shading capability, or None: the registry adds the properties,
                                      # packs the members (lighting, shading), draws the rows
    defers_colour: bool = False  # its finish adds a colour of the march (the isosurface's hit, shaded once
                                 # per ray): its state's deferred_w is that colour's weight in C, which
                                 # whatever scales C scales too (composite_scale_deferred); it finishes
                                 # first, so that the others' finishes see the colour as part of C
    ramp_optional: bool = False  # the style's use_ramp switches its colour ramp on (MIDA); a mode with
                                 # "ramp" among its properties otherwise always reads it
    extinction: Callable = None  # (RegionStyle, voxel edge) -> modes.shading.Extinction or None: what its samples
                                 # absorb of a light (the shadows and ambient occlusion of every style:
                                 # engine/illumination.py); None casts nothing (MIP, MinIP, Hidden)
    traces_ray: bool = False     # it takes over the whole ray (a path tracer is no front-to-back fold): its
                                 # GLSL's <name>_trace(acc, ray, full_px) runs once per ray before the march
                                 # and returns where the march stops (what it hides); the march leaves its
                                 # regions' samples alone (gpu_shaders.region_dispatch): docs/modes.md
    monte_carlo: bool = False    # its samples are independent Monte Carlo estimates (random streams of pixel,
                                 # frame and sample, frame.sampling.x), not one frame jittered: a final render
                                 # takes render_samples and the viewport viewport_samples of them whatever
                                 # use_jitter (takes_samples); its GLSL's <name>_albedo(s, v) gives the
                                 # Denoising Albedo at a collision (engine/passes.py)
    draws_labels: bool = False   # its samples' colours come from the volume's label map (modes/labels.py): the
                                 # frame reads the map and binds its textures, and the macro cells it sees are
                                 # those near a shown label, not those of its visible intervals
                                 # (engine/frame.py label_cells)
    stops_on_opacity: Callable = None   # RegionStyle -> bool: whether an opaque ray may stop on opacity alone, as
                                        # its GLSL's <name>_stops_on_opacity says (None: always; MIDA only
                                        # as pure DVR): the frame's choices that hang on it (labels_deferred)
    initial_state: Callable = None   # (MIDA_RegionStyle, (low, high) its visible range) -> {property: value}: what
                                     # a style chosen for this mode gets where it lacks it (props' update of the
                                     # mode; DVR 2D: one rectangle over the range, without which it draws nothing)

    def __post_init__(self):
        if self.shading is not None:     # its properties include its capability's (once: replace() re-runs this)
            object.__setattr__(self, "properties", tuple(dict.fromkeys(self.properties + self.shading.properties)))


def stops_on_opacity(style):
    """Whether a ray may stop once opaque in a region of this style (Mode.stops_on_opacity)."""
    rule = of_style(style).stops_on_opacity
    return True if rule is None else bool(rule(style))


def range_intervals(style):
    """The visible values of a mode that draws its whole range (an empty range draws nothing)."""
    return [(style.low, style.high)] if style.visible else []


def draw_range(layout, style):
    """The range rows every mode with a visible range starts its panel with."""
    col = layout.column(align=True)
    col.prop(style, "range_low", text="Range Low")
    col.prop(style, "range_high", text="High")


MODES = {name: importlib.import_module(f"{__name__}.{name}").MODE for name in NAMES}


def of_style(style):
    """The Mode that draws a RegionStyle."""
    return MODES[style.mode]


def draw_style(layout, style):
    """A style's rows of the style panel: its mode's own, then its capabilities'."""
    mode = of_style(style)
    mode.draw(layout, style)
    if mode.shading is not None:
        mode.shading.draw(layout, style)


def takes_samples(styles, use_jitter):
    """Whether a frame of these styles is the mean of many samples (render_samples, viewport_samples):
    where the march is jittered, or where some style's mode is a Monte Carlo estimator (Mode.monte_carlo),
    whose samples differ whatever the jitter. Without either every sample would be the same frame."""
    return bool(use_jitter) or any(of_style(style).monte_carlo for style in styles)


def finish_order(outside_mode, inside_mode):
    """The modes of a pass in the order of their finishes (the shader's regions_finish, the twin's):
    those that defer a colour of the march first (Mode.defers_colour)."""
    return sorted(dict.fromkeys((outside_mode, inside_mode)), key=lambda name: not MODES[name].defers_colour)


def visibility(style):
    """What every pick asks of a style (the brush's surface pick, the range eyedropper, Grow Label):
    which data values does it draw? A function of a numpy array of values -> bool array, True in one
    of the mode's visible intervals (ends included): nothing for Hidden, the iso value and above for
    an isosurface, the ramp's opaque stretches for DVR."""
    import numpy as np
    intervals = of_style(style).visible_intervals(style)

    def drawn(values):
        values = np.asarray(values)
        visible = np.zeros(values.shape, bool)
        for low, high in intervals:
            visible |= (values >= low) & (values <= high)
        return visible
    return drawn


def lut_rows(outside, inside):
    """(2, LUT_SIZE, 4) float32: the pass's lookup texture, the outside style's ramp then the inside's
    (zeros for a mode that reads none)."""
    import numpy as np
    from ..constants import LUT_SIZE
    rows = [of_style(s).lut(s) if of_style(s).lut else None for s in (outside, inside)]
    return np.stack([np.zeros((LUT_SIZE, 4)) if row is None else row for row in rows]).astype(np.float32)


def tf2d_rows(outside, inside):
    """(2 TF2D_SIZE, TF2D_SIZE, 4) float32: the pass's 2D TF texture, the outside style's then the inside's."""
    import numpy as np
    from ..constants import TF2D_SIZE
    rows = [of_style(s).lut2d(s) if of_style(s).lut2d else np.zeros((TF2D_SIZE, TF2D_SIZE, 4))
            for s in (outside, inside)]
    return np.concatenate(rows).astype(np.float32)


def extinction_rows(outside, inside, voxel_edge):
    """The illumination volume's medium (engine/illumination.py): the (2, rows, LUT_SIZE) float32 tables of
    the outside and inside styles (rows TF2D_SIZE where either varies with the gradient, else 1; zeros
    for a mode that casts nothing) and their (2, 4) float32 (low, 1 / width, above, and 1 / voxel_edge
    where the label map is the medium, Extinction.labels, else 0)."""
    import numpy as np
    from ..constants import LUT_SIZE
    found = [of_style(s).extinction(s, voxel_edge) if of_style(s).extinction else None for s in (outside, inside)]
    rows = max((len(e.table) for e in found if e is not None), default=1)
    tables = np.zeros((2, rows, LUT_SIZE), np.float32)
    params = np.zeros((2, 4), np.float32)
    for region, e in enumerate(found):
        if e is not None:
            tables[region] = np.broadcast_to(np.asarray(e.table, np.float32), (rows, LUT_SIZE))
            params[region] = e.low, e.inv_w, e.above, 1.0 / voxel_edge if e.labels else 0.0
    return tables, params


def features(styles):
    """The ray march defines (sorted) that these styles' modes need compiled in."""
    names = set()
    for style in styles:
        mode = of_style(style)
        if mode.features:
            names |= set(mode.features(style))
        if mode.shading is not None:
            names |= mode.shading.features(style)
    return sorted(names)


def pack_region(region, style, data_range):
    """The uniform block members of a region ("outside", "inside"), as its mode and its shading
    capability pack them."""
    mode = of_style(style)
    members = mode.pack(style, data_range)
    if mode.shading is not None:
        members.update(mode.shading.pack(style))
    return {f"{region}_{member}": value for member, value in members.items()}
