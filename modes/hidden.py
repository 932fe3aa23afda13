"""Hidden: the region draws nothing. GLSL: gpu_shaders/modes/hidden.glsl; numpy twin: reference/modes/hidden.py."""

from . import Mode


def pack(style, data_range):
    return {"range": [0.0] * 4, "color": [0.0] * 4}


def visible_intervals(style):
    return []


def draw(layout, style):
    pass


MODE = Mode(name="hidden", label="Hidden", description="The region draws nothing (carving)", properties=(),
            pack=pack, visible_intervals=visible_intervals, draw=draw)
