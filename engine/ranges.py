"""A volume's visible ranges set from its data's histogram: what the viewport stores once it
showed the histogram default, and what Range from Histogram and the command line ask for.
In the engine, below the operators that call it (the render engine calls it too)."""

from . import snapshot, volume_cache


def set_ranges_from_histogram(volume):
    """Set both regions' visible range from the data's histogram; returns an error message or ''."""
    entry = volume_cache.get(snapshot.volume_file(volume), volume.mida.grid_name)
    if entry.error:
        return entry.error
    lo, hi = entry.default_range
    for style in (volume.mida.outside, volume.mida.inside):
        style.range_low, style.range_high = lo, hi
    volume.mida.ranges_initialized = True
    return ""
