"""The data's histograms on the style panel: the values over the style's range above its colour ramp,
and value x gradient magnitude (log counts) with the 2D transfer function's rectangles laid over it.

Blender panels cannot draw GPU content, so each histogram is a custom preview (bpy.utils.previews, the
add-ons' own icon mechanism) shown with layout.template_icon: no datablock, nothing written to the
.blend, nothing to clean up in a saved file. The numbers come from volume/stats.py (bpy-free) on a
subsample of the volume the engine already holds (engine/volume_cache.py; the panel never loads a
file); samples are cached per loaded volume and the pictures per volume, range and rectangles, so a
redraw with nothing changed costs a dictionary lookup. The pixel builders are bpy-free.
"""

import numpy as np

from ..constants import TF2D_GRADIENT_MAX
from ..modes import ramp, tf2d
from ..volume import stats

STRIP_HEIGHT = 32                   # pixels of the 1D histogram (stats.HISTOGRAM_BINS wide)
STRIP_SCALE = 12.0                  # template_icon scale (UI units) of the 1D strip's width
_BACKGROUND = (0.11, 0.11, 0.11, 1.0)
_BAR = (0.62, 0.62, 0.62, 1.0)
_PANEL_SAMPLE_TARGET = 1 << 20    # voxels behind the 1D histogram (a picture: ~10 ms to bin)
_RECTANGLE_WEIGHT = 0.7             # how strongly a rectangle's colour covers the 2D histogram

_previews = None                    # bpy.utils.previews collection, made on first draw
_slot_keys = {}                     # preview name -> the key its pixels were made for
_samples = {}                       # volume cache key -> {"values": sample, "gradients": (values, magnitudes)}


# ---------------------------------------------------------------------------
# pixels (bpy-free): RGBA float32, row 0 at the bottom as Blender's pixels

def value_histogram_pixels(counts, height=STRIP_HEIGHT):
    """(height, bins, 4): one column a bin, a bar as tall as its count (stats.peak_clipped)."""
    scaled = stats.peak_clipped(counts)
    bars = np.ceil(scaled * height - 1e-9).astype(int)       # any non-zero bin shows at least one pixel
    rows = np.arange(height)[:, None]
    pixels = np.empty((height, len(scaled), 4), np.float32)
    pixels[:] = _BACKGROUND
    pixels[rows < bars[None, :]] = _BAR
    return pixels


def value_gradient_pixels(counts, tf_table=None):
    """(bins, bins, 4): grey by the log-scaled count, the 2D TF's baked colours (modes/tf2d.bake, its
    [gradient row, value column] axes) laid over it by their opacity."""
    grey = stats.log_scaled(counts)
    pixels = np.ones(grey.shape + (4,), np.float32)
    pixels[..., :3] = _BACKGROUND[0] + (1.0 - _BACKGROUND[0]) * grey[..., None]
    if tf_table is not None and len(tf_table):
        table = np.asarray(tf_table, np.float64)
        # the table's texels sit at the ends of its axes, the bins' centres between: nearest texel
        rows = np.rint((np.arange(grey.shape[0]) + 0.5) / grey.shape[0] * (table.shape[0] - 1)).astype(int)
        cols = np.rint((np.arange(grey.shape[1]) + 0.5) / grey.shape[1] * (table.shape[1] - 1)).astype(int)
        over = table[rows][:, cols]
        a = _RECTANGLE_WEIGHT * over[..., 3:4]
        pixels[..., :3] = (1.0 - a) * pixels[..., :3] + a * over[..., :3]
    return pixels


# ---------------------------------------------------------------------------
# samples and previews

def loaded_entry(volume):
    """The engine's cached volume for a Volume datablock if it is loaded without error, else None."""
    from ..engine import snapshot, volume_cache
    key = volume_cache.cache_key(snapshot.volume_file(volume), volume.mida.grid_name)
    if key not in volume_cache.cached_keys():
        return None
    entry = volume_cache.get(snapshot.volume_file(volume), volume.mida.grid_name)
    return entry if entry.grid is not None and not entry.error else None


def samples(entry, gradients=False):
    """The value (and, when asked, the value x gradient) subsample of a loaded volume, made once."""
    cached = _samples.setdefault(entry.key, {})
    if "values" not in cached:
        cached["values"] = stats.value_sample(entry.grid.values, target=_PANEL_SAMPLE_TARGET)
    if gradients and "gradients" not in cached:
        cached["gradients"] = stats.gradient_sample(entry.grid.values)
    if len(_samples) > 4:                       # volumes no longer drawn
        for old in list(_samples)[:-4]:
            del _samples[old]
    return cached


def _preview(name, key, make_pixels):
    """The icon id of the preview `name`, its pixels remade only when `key` changed."""
    global _previews
    import bpy.utils.previews
    if _previews is None:
        _previews = bpy.utils.previews.new()
    preview = _previews.get(name) or _previews.new(name)
    if _slot_keys.get(name) != key:
        pixels = make_pixels()
        preview.image_size = (pixels.shape[1], pixels.shape[0])
        preview.image_pixels_float.foreach_set(pixels.ravel())
        _slot_keys[name] = key
    return preview.icon_id


def value_histogram_icon(entry, style, slot):
    low, high = style.range_low, style.range_high
    return _preview(f"{slot}|values", (entry.key, low, high), lambda: value_histogram_pixels(
        stats.value_histogram(samples(entry)["values"], low, high)))


def value_gradient_icon(entry, style, slot):
    low, high = style.range_low, style.range_high
    rectangles = tuple(r.as_tuple() for r in style.tf2d)

    def make():
        values, magnitudes = samples(entry, gradients=True)["gradients"]
        counts = stats.value_gradient_histogram(values, magnitudes, low, high, TF2D_GRADIENT_MAX)
        return value_gradient_pixels(counts, tf2d.bake(rectangles, low, high) if rectangles else None)
    return _preview(f"{slot}|gradients", (entry.key, low, high, rectangles), make)


# ---------------------------------------------------------------------------
# drawing

def _volume_and_slot(style):
    """The Volume datablock a region style belongs to and a name for its previews; None for anything
    that is not a style on a Volume (the tests' stand-ins)."""
    import bpy
    volume = getattr(style, "id_data", None)
    if not isinstance(volume, bpy.types.Volume):
        return None, None
    return volume, f"{volume.name_full}|{style.path_from_id()}"


def _entry_or_note(layout, style):
    volume, slot = _volume_and_slot(style)
    if volume is None:
        return None, None
    entry = loaded_entry(volume)
    if entry is None:
        layout.label(text="Histogram: shown once the volume is drawn", icon='SEQ_HISTOGRAM')
    return entry, slot


def draw_value_histogram(layout, style):
    """The values' histogram over the style's range (log counts), as wide as the ramp below it."""
    entry, slot = _entry_or_note(layout, style)
    if entry is None:
        return
    icon = value_histogram_icon(entry, style, slot)
    strip = layout.column()
    # template_icon draws a square of `scale` units; the strip keeps the picture's aspect
    strip.scale_y = STRIP_HEIGHT / stats.HISTOGRAM_BINS
    strip.template_icon(icon_value=icon, scale=STRIP_SCALE)


def draw_value_gradient_histogram(layout, style):
    """Value (across) x gradient magnitude (up, 0 .. TF2D_GRADIENT_MAX of the range a voxel), log counts,
    with the style's rectangles over it."""
    entry, slot = _entry_or_note(layout, style)
    if entry is None:
        return
    box = layout.box()
    box.label(text=f"Value {style.range_low:g} .. {style.range_high:g} x gradient", icon='SEQ_HISTOGRAM')
    box.template_icon(icon_value=value_gradient_icon(entry, style, slot), scale=STRIP_SCALE)


def register():
    ramp.draw_histogram = draw_value_histogram


def unregister():
    global _previews
    if ramp.draw_histogram is draw_value_histogram:
        ramp.draw_histogram = None
    if _previews is not None:
        import bpy.utils.previews
        bpy.utils.previews.remove(_previews)
        _previews = None
    _slot_keys.clear()
    _samples.clear()
