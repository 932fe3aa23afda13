"""GLSL sources and their GPUShaderCreateInfo builders.

Shaders are compiled on first use inside a GPU context (never at import or
register time) and kept for the session.
"""

import os

_DIR = os.path.dirname(__file__)
_compiled = {}

MAX_SCREEN_STROKES = 64        # size of MidaFrame.strokes in mida_frame.glsl
FIELD_GROUP = 4                # local size of the field compute shaders


def source(*names):
    parts = []
    for name in names:
        with open(os.path.join(_DIR, name), encoding="utf-8") as fh:
            parts.append(fh.read())
    return "\n".join(parts)


def _mida_raymarch(with_envelope):
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    if with_envelope:
        info.define("WITH_ENVELOPE")
    info.typedef_source(source("mida_frame.glsl"))
    info.uniform_buf(0, "MidaFrame", "frame")
    info.sampler(0, "FLOAT_3D", "volume_tex")
    info.sampler(1, "FLOAT_3D", "cells_tex")
    info.sampler(2, "FLOAT_3D", "field_tex")
    info.sampler(3, "FLOAT_3D", "field_cells_tex")
    info.sampler(4, "FLOAT_2D", "prev_color")
    info.sampler(5, "FLOAT_2D", "prev_depth")
    info.vertex_in(0, "VEC2", "pos")
    info.fragment_out(0, "VEC4", "out_color")
    info.fragment_out(1, "VEC4", "out_depth")
    info.vertex_source(source("fullscreen.vert"))
    info.fragment_source(source("mida_raymarch.frag"))
    return gpu.shader.create_from_info(info)


def _field_add():
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    info.image(0, "R32F", "FLOAT_3D", "field_img", qualifiers={"READ", "WRITE"})
    info.push_constant("MAT4", "texel_to_local")
    info.push_constant("VEC4", "params")       # radius^2, strength, type code
    info.push_constant("VEC4", "size")
    info.push_constant("IVEC4", "box_lo")
    info.push_constant("IVEC4", "box_hi")
    info.local_group_size(FIELD_GROUP, FIELD_GROUP, FIELD_GROUP)
    info.compute_source(source("metaball.glsl", "field_add.comp"))
    return gpu.shader.create_from_info(info)


def _cells_info(images, main):
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    for slot, (fmt, name, qualifiers) in enumerate(images):
        info.image(slot, fmt, "FLOAT_3D", name, qualifiers=qualifiers)
    info.push_constant("IVEC4", "cell_count")
    info.push_constant("IVEC4", "field_size")
    info.push_constant("VEC4", "cell_edge")
    info.push_constant("VEC4", "texels_per_voxel")   # along i, j, k
    info.local_group_size(FIELD_GROUP, FIELD_GROUP, FIELD_GROUP)
    info.compute_source(source("field_cells_common.glsl", main))
    return gpu.shader.create_from_info(info)


def _field_planes():
    return _cells_info([("R32F", "field_img", {"READ"}), ("RG32F", "planes_img", {"WRITE"})],
                       "field_planes.comp")


def _field_cells():
    return _cells_info([("RG32F", "planes_img", {"READ"}), ("RG32F", "cells_img", {"WRITE"})],
                       "field_cells.comp")


_BUILDERS = {"mida_raymarch": lambda: _mida_raymarch(False),
             "mida_raymarch_envelope": lambda: _mida_raymarch(True), "field_add": _field_add, "field_planes": _field_planes,
             "field_cells": _field_cells}


def get(name):
    """The compiled shader `name`; needs an active GPU context."""
    shader = _compiled.get(name)
    if shader is None:
        shader = _compiled[name] = _BUILDERS[name]()
    return shader
