"""The numpy twins of the modes: reference/modes/<name>.py holds the functions of
gpu_shaders/modes/<name>.glsl (style, sees, visible, accumulate, stops_on_opacity, finish),
written on arrays of samples. The registry (modes/) names the modes."""

import importlib

FUNCTIONS = ("style", "sees", "visible", "accumulate", "stops_on_opacity", "finish")


def get(name):
    return importlib.import_module(f"{__name__}.{name}")
