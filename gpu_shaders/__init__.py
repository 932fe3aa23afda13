"""GLSL sources and their GPUShaderCreateInfo builders.

Shaders are compiled on first use inside a GPU context (never at import or
register time) and kept for the session.
"""

import os

_DIR = os.path.dirname(__file__)
_compiled = {}


def source(name):
    with open(os.path.join(_DIR, name), encoding="utf-8") as fh:
        return fh.read()


def _mida_raymarch():
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    info.typedef_source(source("mida_frame.glsl"))
    info.uniform_buf(0, "MidaFrame", "frame")
    info.sampler(0, "FLOAT_3D", "volume_tex")
    info.sampler(1, "FLOAT_3D", "cells_tex")
    info.sampler(2, "FLOAT_2D", "prev_color")
    info.sampler(3, "FLOAT_2D", "prev_depth")
    info.vertex_in(0, "VEC2", "pos")
    info.fragment_out(0, "VEC4", "out_color")
    info.fragment_out(1, "VEC4", "out_depth")
    info.vertex_source(source("fullscreen.vert"))
    info.fragment_source(source("mida_raymarch.frag"))
    return gpu.shader.create_from_info(info)


_BUILDERS = {"mida_raymarch": _mida_raymarch}


def get(name):
    """The compiled shader `name`; needs an active GPU context."""
    shader = _compiled.get(name)
    if shader is None:
        shader = _compiled[name] = _BUILDERS[name]()
    return shader
