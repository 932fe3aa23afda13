"""GLSL sources and their GPUShaderCreateInfo builders.

Shaders are compiled on first use inside a GPU context (never at import or
register time) and kept for the session.
"""

import os

_DIR = os.path.dirname(__file__)
_compiled = {}

MAX_SCREEN_STROKES = 64        # size of MidaFrame.strokes in mida_frame.glsl
FIELD_GROUP = 4                # local size of the field cell compute shaders
FIELD_TILE = 8                 # texel columns per work group side of the batched field bake
FIELD_CHUNK = 128              # field texels along i that one of its invocations sums privately
FIELD_LIST_WIDTH = 1024        # entries per row of its per-tile element list texture
PEEL_LAYERS = 3                # transparent mesh layers the ray march reads (engine/meshes.py)


def source(*names):
    parts = []
    for name in names:
        with open(os.path.join(_DIR, name), encoding="utf-8") as fh:
            parts.append(fh.read())
    return "\n".join(parts)


def frame_layout():
    """(name, float count) of each MidaFrame member, in order, read from mida_frame.glsl."""
    import re
    body = source("mida_frame.glsl")
    sizes = {"mat4": 16, "vec4": 4}
    fields = []
    for kind, name, count in re.findall(r"^\s*(mat4|vec4)\s+(\w+)(?:\[(\d+)\])?;", body, re.M):
        fields.append((name, sizes[kind] * (int(count) if count else 1)))
    return fields


def pack_block(layout, values):
    """float32 std140 data of a block whose members are all vec4/mat4 (mat4 given row-major)."""
    import numpy as np
    parts = []
    for name, size in layout:
        value = np.asarray(values.pop(name), dtype=np.float64)
        if value.shape == (4, 4):
            value = value.T          # std140 mat4 is column-major
        value = value.ravel()
        if value.size != size:
            raise ValueError(f"{name}: {value.size} floats for a member of {size}")
        parts.append(value)
    if values:
        raise ValueError(f"not in the block: {sorted(values)}")
    return np.concatenate(parts).astype(np.float32)


def _mida_raymarch(with_envelope, with_surface=False):
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    if with_envelope:
        info.define("WITH_ENVELOPE")
    if with_surface:
        info.define("WITH_SURFACE")
    info.typedef_source(source("mida_frame.glsl"))
    info.uniform_buf(0, "MidaFrame", "frame")
    info.sampler(0, "FLOAT_3D", "volume_tex")
    info.sampler(1, "FLOAT_3D", "cells_tex")
    info.sampler(2, "FLOAT_3D", "field_tex")
    info.sampler(3, "FLOAT_3D", "field_cells_tex")
    info.sampler(4, "FLOAT_2D", "prev_color")
    info.sampler(5, "FLOAT_2D", "prev_depth")
    info.sampler(6, "FLOAT_2D", "opaque_color")
    info.sampler(7, "FLOAT_2D", "opaque_depth")
    for layer in range(PEEL_LAYERS):
        info.sampler(8 + 2 * layer, "FLOAT_2D", f"layer_color{layer}")
        info.sampler(9 + 2 * layer, "FLOAT_2D", f"layer_depth{layer}")
    info.vertex_in(0, "VEC2", "pos")
    info.fragment_out(0, "VEC4", "out_color")
    info.fragment_out(1, "VEC4", "out_depth")
    info.vertex_source(source("fullscreen.vert"))
    info.fragment_source(source("mida_raymarch.frag"))
    return gpu.shader.create_from_info(info)


def _field_add(flatten):
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    if flatten:
        info.define("FLATTEN")
    info.define("TILE", str(FIELD_TILE))
    info.define("CHUNK", str(FIELD_CHUNK))
    info.define("LIST_WIDTH", str(FIELD_LIST_WIDTH))
    info.define("ENTRY_TEXELS", "6" if flatten else "4")
    info.image(0, "R32F", "FLOAT_3D", "field_img", qualifiers={"READ", "WRITE"})
    info.sampler(0, "FLOAT_2D", "tile_tex")        # RG32F per tile and chunk: first entry, count
    info.sampler(1, "FLOAT_2D", "list_tex")        # RGBA32F entries, LIST_WIDTH a row
    info.push_constant("IVEC4", "span")            # first tile k, j; last texel k, j
    info.push_constant("IVEC4", "chunks")          # first chunk along i, tiles along j, texels
                                                   # along i, 1 where the field is all zero
    info.local_group_size(FIELD_TILE, FIELD_TILE, 1)
    info.compute_source(source("field_add.comp"))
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
    info.push_constant("IVEC4", "first")             # the invocations' range, inclusive
    info.push_constant("IVEC4", "last")
    info.local_group_size(FIELD_GROUP, FIELD_GROUP, FIELD_GROUP)
    info.compute_source(source("field_cells_common.glsl", main))
    return gpu.shader.create_from_info(info)


def _field_planes():
    return _cells_info([("R32F", "field_img", {"READ"}), ("RG32F", "planes_img", {"WRITE"})],
                       "field_planes.comp")


def _field_cells():
    return _cells_info([("RG32F", "planes_img", {"READ"}), ("RG32F", "cells_img", {"WRITE"})],
                       "field_cells.comp")


def _mesh(peel):
    import gpu
    iface = gpu.types.GPUStageInterfaceInfo("mida_mesh_iface")
    iface.smooth("VEC3", "world_pos")
    iface.smooth("VEC3", "world_nor")
    info = gpu.types.GPUShaderCreateInfo()
    if peel:
        info.define("PEEL")
        info.sampler(0, "FLOAT_2D", "prev_layer_depth")
        info.sampler(1, "FLOAT_2D", "opaque_depth")
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "VEC3", "nor")
    info.vertex_out(iface)
    info.push_constant("MAT4", "view_proj")
    info.push_constant("VEC4", "color")        # viewport display colour, alpha
    info.push_constant("VEC4", "eye")          # camera position (w = 1) or view direction (w = 0)
    info.fragment_out(0, "VEC4", "out_color")
    info.fragment_out(1, "VEC4", "out_depth")
    info.vertex_source(source("mesh.vert"))
    info.fragment_source(source("mesh.frag"))
    return gpu.shader.create_from_info(info)


_BUILDERS = {"mesh_opaque": lambda: _mesh(False), "mesh_peel": lambda: _mesh(True),
             "mida_raymarch": lambda: _mida_raymarch(False),
             "mida_raymarch_envelope": lambda: _mida_raymarch(True),
             "mida_raymarch_surface": lambda: _mida_raymarch(True, True), "field_add": lambda: _field_add(False),
             "field_add_flatten": lambda: _field_add(True), "field_planes": _field_planes,
             "field_cells": _field_cells}


def get(name):
    """The compiled shader `name`; needs an active GPU context."""
    shader = _compiled.get(name)
    if shader is None:
        shader = _compiled[name] = _BUILDERS[name]()
    return shader
