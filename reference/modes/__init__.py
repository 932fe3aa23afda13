"""The numpy twins of the modes: reference/modes/<name>.py holds the functions of
gpu_shaders/modes/<name>.glsl (style, sees, visible, accumulate, stops_on_opacity; where the mode
has them, its per-ray state's init, settled and finish), written on arrays of samples. A mode's
state is its own (State, made by init(shape)); the march hands it to the mode's functions
(accumulate(acc, state, ...), finish(acc, state)), None for a mode without. The registry (modes/)
names the modes."""

import importlib

FUNCTIONS = ("style", "sees", "visible", "accumulate", "stops_on_opacity")
OPTIONAL_FUNCTIONS = ("init", "settled", "finish")      # the shader's <Name>State and <name>_init, ...


def range_sees(s, lo, hi):
    """Macro cells with values in [lo, hi] may hold a visible sample of a style that sees its range."""
    return (s.inv_w != 0.0) & (hi >= s.low) & (lo <= s.high)


def range_visible(s, v):
    """Samples in the range of a style that sees its range (an empty range sees nothing)."""
    return (v >= s.low) & (v <= s.high) & (s.inv_w != 0.0)


def get(name):
    return importlib.import_module(f"{__name__}.{name}")
