"""GLSL sources and their GPUShaderCreateInfo builders.

A shader is a builder and a set of defines: `get(name, defines)` compiles each
(name, define set) once, on first use inside a GPU context (never at import or
register time), and keeps it for the session. Every shader also gets the shared
constants (constants.py) as defines, so the GLSL never repeats them.

The ray march is composed from modules, in the spirit of Inviwo's raycaster
template and VTK's shader composer: raymarch_source() puts the common part,
the regions' modes (modes/<mode>.glsl), a region dispatch written for those
modes, the envelope and the mesh layers before main().
"""

import os
import re

from .. import constants
from ..constants import (FIELD_CHUNK, FIELD_GROUP, FIELD_LIST_WIDTH, FIELD_TILE,  # noqa: F401 (users' names)
                        MAX_SCREEN_STROKES, PEEL_LAYERS)
from ..volume.bricks import MAX_BRICKS

# local size of gradient.comp (engine/volume_cache.py gradient_texture): 256 invocations built a 256^3
# volume's gradient in 0.45 s on llvmpipe, 4 x 4 x 4 in 0.69 s
GRADIENT_GROUP = (8, 8, 4)
ILLUMINATION_GROUP = 4     # local size of the illumination volume's compute shaders (engine/illumination.py)

_DIR = os.path.dirname(__file__)
_compiled = {}


def release():
    """Forget the compiled shaders (engine.render_engine.release_gpu_resources)."""
    _compiled.clear()


def source(*names):
    parts = []
    for name in names:
        with open(os.path.join(_DIR, name), encoding="utf-8") as fh:
            parts.append(fh.read())
    return "\n".join(parts)


def glsl_literal(value):
    """A Python number as a GLSL literal (floats keep a decimal point: 1e10 -> 10000000000.0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"not a number: {value!r}")
    return str(value) if isinstance(value, int) else repr(float(value))


def constant_defines():
    """The shared constants every shader is compiled with: {name: GLSL literal}."""
    return {name: glsl_literal(getattr(constants, name)) for name in constants.SHARED}


def frame_layout():
    """(name, float count) of each MidaFrame member, in order, read from mida_frame.glsl
    (array sizes may name a shared constant)."""
    body = source("mida_frame.glsl")
    sizes = {"mat4": 16, "vec4": 4}
    fields = []
    for kind, name, count in re.findall(r"^\s*(mat4|vec4)\s+(\w+)(?:\[(\w+)\])?;", body, re.M):
        n = 1 if not count else int(count) if count.isdigit() else getattr(constants, count)
        fields.append((name, sizes[kind] * n))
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


# The functions every mode's GLSL file defines, prefixed by its name (gpu_shaders/modes/mida.glsl):
# (return type, name, parameters after the region flag, arguments)
MODE_FUNCTIONS = (
    ("bool", "sees", "Style s, vec2 min_max", "s, min_max"),
    ("bool", "visible", "Style s, float v", "s, v"),
    ("float", "accumulate", "inout Composite acc, Style s, float v, Sample x", "acc, s, v, x"),
    ("bool", "stops_on_opacity", "Style s", "s"),
)
# and those a mode defines where it has them: the region dispatch calls them for the modes that do
OPTIONAL_FUNCTIONS = (
    ("bool", "settled", "Composite acc"),     # its state says no later sample changes what it adds
    ("void", "finish", "inout Composite acc"),  # after the march, once per ray
    ("float", "trace", "inout Composite acc, Ray ray, vec2 full_px"),   # a mode that takes over the whole
    # ray (Mode.traces_ray): once per ray, before the march; returns the ray parameter the march stops at
    ("vec3", "albedo", "Style s, float v"),   # the albedo of a collision at value v (a Monte Carlo mode's,
    # Mode.monte_carlo): the Denoising Albedo pass (denoise.glsl, engine/passes.py)
)
# and the two a mode may define to skip the rest of a cell that its state says adds nothing (the labels
# inside the label a ray is in): region_idle / region_skipped; not part of the twin (it takes every sample)
IDLE_FUNCTIONS = (
    ("bool", "idle", "Composite acc, Style s, ivec3 cell, float t, float step_len", "acc, s, cell, t, step_len"),
    ("void", "skipped", "inout Composite acc, float t", "acc, t"),   # t: the last sample skipped
)
# What the march's functions are for a region whose mode traces the ray (Mode.traces_ray): its samples
# are its trace's, so the march sees none of its cells (and skips them as empty)
TRACED_MARCH = {"sees": "false", "visible": "false", "accumulate": "0.0", "stops_on_opacity": "true"}
STATE_SLOT = "MODE_STATES\n"     # where march_common.glsl's Composite takes the modes' state members


def state_type(mode):
    """The GLSL struct of a mode's per-ray state: MidaState, declared in modes/mida.glsl with its
    init, mida_init(), and held as the Composite's member acc.mida."""
    return f"{mode[0].upper()}{mode[1:]}State"


def mode_source(mode):
    """(its state struct, "" for a mode without; the rest) of a mode's GLSL file: the struct goes
    before the Composite, the functions after it."""
    text = source(f"modes/{mode}.glsl")
    found = re.search(rf"^struct {state_type(mode)} \{{\n.*?^\}};\n", text, re.M | re.S)
    if found is None:
        return "", text
    return found.group(0), text[:found.start()] + text[found.end():]


def mode_defines(mode, function):
    """Whether a mode's GLSL file defines <mode>_<function>."""
    return re.search(rf"^\w+\s+{mode}_{function}\s*\(", source(f"modes/{mode}.glsl"), re.M) is not None


def _settled(outside_mode, inside_mode):
    """regions_settled's expression: may the ray stop once A >= OPAQUE_ENOUGH? When each region's mode
    stops on opacity alone (the march's uniform booleans) or its state has settled."""
    settles = {m for m in (outside_mode, inside_mode) if mode_defines(m, "settled")}
    if not settles:
        return "stop_on_opacity"
    if outside_mode == inside_mode:      # (outside_stops || S) && (inside_stops || S)
        return f"stop_on_opacity || {outside_mode}_settled(acc)"
    if len(settles) == 1:                # (outside_stops || S) && inside_stops, written so that it
        # folds to stop_on_opacity || S where the other mode always stops on opacity (a constant)
        other = "inside" if outside_mode in settles else "outside"
        return f"stop_on_opacity || ({other}_stops && {settles.pop()}_settled(acc))"
    return (f"stop_on_opacity || ((outside_stops || {outside_mode}_settled(acc)) && "
            f"(inside_stops || {inside_mode}_settled(acc)))")


def region_dispatch(outside_mode, inside_mode):
    """GLSL that sends each region's samples to its mode: region_<function>(bool inside, ...) for
    each of MODE_FUNCTIONS; and for the pass's modes: regions_init (each state's init),
    regions_settled (the early termination's rule), composite_scale_deferred (the weights of the
    colours deferred to a finish), regions_finish (each mode's finish once, modes.finish_order),
    region_traced (whether a region's mode traces the ray) and regions_trace (each tracing mode's trace,
    Mode.traces_ray: the march stops where the first of them says)."""
    from .. import modes
    lines = [f"/* region dispatch (gpu_shaders.region_dispatch): outside {outside_mode}, inside {inside_mode} */"]

    def call(mode, name, args):
        return TRACED_MARCH[name] if modes.MODES[mode].traces_ray else f"{mode}_{name}({args})"
    for kind, name, params, args in MODE_FUNCTIONS:
        if outside_mode == inside_mode:
            body = call(outside_mode, name, args)
        else:
            body = f"inside ? {call(inside_mode, name, args)} : {call(outside_mode, name, args)}"
        lines.append(f"{kind} region_{name}(bool inside, {params})\n{{\n  return {body};\n}}")
    used = list(dict.fromkeys((outside_mode, inside_mode)))
    traced = [mode for mode in used if modes.MODES[mode].traces_ray]
    flags = [str(modes.MODES[mode].traces_ray).lower() for mode in (inside_mode, outside_mode)]
    lines.append("bool region_traced(bool inside)\n{\n  return " +
                 (flags[0] if flags[0] == flags[1] else f"inside ? {flags[0]} : {flags[1]}") + ";\n}")
    traces = "".join(f"  t = min(t, {mode}_trace(acc, ray, full_px));\n" for mode in traced)
    lines.append(f"float regions_trace(inout Composite acc, Ray ray, vec2 full_px)\n{{\n  float t = NO_HIT;\n"
                 f"{traces}  return t;\n}}")
    albedos = [f"{mode}_albedo(s, v)" if mode_defines(mode, "albedo") else "NO_ALBEDO"
               for mode in (inside_mode, outside_mode)]
    lines.append("const vec3 NO_ALBEDO = vec3(0.0);     /* a mode without <mode>_albedo (it never collides) */\n"
                 "vec3 region_albedo(bool inside, Style s, float v)\n{\n  return " +
                 (albedos[0] if albedos[0] == albedos[1] else f"inside ? {albedos[0]} : {albedos[1]}") + ";\n}")
    inits = "".join(f"  acc.{mode} = {mode}_init();\n" for mode in used if mode_source(mode)[0])
    lines.append(f"void regions_init(inout Composite acc)\n{{\n{inits}}}")
    lines.append("bool regions_settled(Composite acc, bool stop_on_opacity, bool outside_stops, bool inside_stops)"
                 f"\n{{\n  return {_settled(outside_mode, inside_mode)};\n}}")
    scaled = "".join(f"  acc.{mode}.deferred_w *= beta;\n" for mode in used if modes.MODES[mode].defers_colour)
    lines.append(f"void composite_scale_deferred(inout Composite acc, float beta)\n{{\n{scaled}}}")
    # modes whose finish completes a sample of the march (the isosurface's deferred hit) go first, so
    # that the others' finishes (MIDA's MIP blend) see it as if it had been added during the march
    finishes = "".join(f"  {mode}_finish(acc);\n" for mode in modes.finish_order(outside_mode, inside_mode)
                       if mode_defines(mode, "finish"))
    lines.append(f"void regions_finish(inout Composite acc)\n{{\n{finishes}}}")
    idle = [mode for mode in used if mode_defines(mode, "idle")]
    if idle:        # REGIONS_IDLE: the march may skip a cell where the region's mode says it adds nothing
        lines.append("#define REGIONS_IDLE")
        for kind, name, params, args in IDLE_FUNCTIONS:
            calls = {m: f"{m}_{name}({args})" if m in idle else ("false" if kind == "bool" else "") for m in
                     (outside_mode, inside_mode)}
            if kind == "bool":
                body = calls[outside_mode] if outside_mode == inside_mode else \
                    f"inside ? {calls[inside_mode]} : {calls[outside_mode]}"
                lines.append(f"bool region_{name}(bool inside, {params})\n{{\n  return {body};\n}}")
            else:
                body = "".join(f"  if ({cond}) {{\n    {calls[m]};\n  }}\n" for m, cond in
                               ((inside_mode, "inside"), (outside_mode, "!inside")) if m in idle)
                lines.append(f"void region_{name}(bool inside, {params})\n{{\n{body}}}")
    return "\n\n".join(lines) + "\n"


def raymarch_source(outside_mode="mida", inside_mode="mida", bricks=1):
    """The ray march's fragment source for the regions' modes and the volume's bricks: the state
    of those modes alone is compiled in (their structs, then the Composite's members)."""
    used = list(dict.fromkeys((outside_mode, inside_mode)))
    parts = {mode: mode_source(mode) for mode in used}
    states = [mode for mode in used if parts[mode][0]]
    common = source("march_common.glsl")
    if common.count(STATE_SLOT) != 1:
        raise ValueError("march_common.glsl: the Composite needs one MODE_STATES line")
    members = "".join(f"  {state_type(mode)} {mode};\n" for mode in states)
    types = "".join(parts[mode][0] for mode in states)
    return "\n".join([f"/* the per-ray state of the pass's modes ({', '.join(used)}) */\n{types}",
                      common.replace(STATE_SLOT, members), *(parts[mode][1] for mode in used),
                      region_dispatch(outside_mode, inside_mode), brick_dispatch(bricks),
                      source("envelope.glsl", "labels.glsl", "layers.glsl", "denoise.glsl", "slices.glsl",
                             "cutter_shapes.glsl", "cutters.glsl", "cut_normals.glsl", "mida_raymarch.frag")])


def brick_dispatch(bricks):
    """sample_brick(brick, uvw), which march_common.glsl's bricked sample_volume reads a brick's
    texture with (brick 0 is volume_tex, the others brick<n>_tex); empty for one texture."""
    if bricks == 1:
        return ""
    names = ["volume_tex"] + [f"brick{n}_tex" for n in range(1, bricks)]
    cases = "\n".join(f"    case {n}: return textureLod({name}, uvw, 0.0).r;" for n, name in enumerate(names))
    return f"float sample_brick(int brick, vec3 uvw)\n{{\n  switch (brick) {{\n{cases}\n  }}\n  return 0.0;\n}}\n"


def raymarch_defines(outside_mode="mida", inside_mode="mida", with_envelope=False, with_surface=False, features=(),
                     with_labels=False, bricks=1, with_screen=False, with_meshes=False, opacity_exponent=1.0,
                     with_denoise_data=False, with_slices=False):
    """The define set of a ray march variant (the key it is compiled and cached by); features: the
    flags the styles' modes need (modes.features: WITH_SHADING, WITH_RAMP); with_labels: the labels
    are the inside region (labels.glsl), in place of the 3D envelope; bricks: the textures the
    volume is split into (volume/bricks.py); with_screen: the 2D envelope has strokes; with_meshes:
    the scene has meshes to composite; opacity_exponent: MIDA's step-size correction (step / voxel
    edge), compiled in where it is not 1; with_denoise_data: it writes the denoising albedo and normal
    too (denoise.glsl), for a final render whose Denoising passes are on; with_slices: the volume has
    slice planes to draw (slices.glsl)."""
    if with_labels and (with_envelope or with_surface):
        raise ValueError("the inside region is the labels or the 3D envelope, not both")
    if not 1 <= bricks <= MAX_BRICKS:
        raise ValueError(f"a pass samples 1 to {MAX_BRICKS} bricks, not {bricks}")
    defines = {"OUTSIDE_MODE": outside_mode, "INSIDE_MODE": inside_mode}
    if bricks > 1:
        defines["BRICKS"] = str(bricks)
    if with_labels:
        defines["WITH_LABELS"] = ""
    defines.update({name: "" for name in features})
    if with_envelope or with_surface:
        defines["WITH_ENVELOPE"] = ""
    if with_surface:
        defines["WITH_SURFACE"] = ""
    if with_screen:
        defines["WITH_SCREEN"] = ""
    if with_meshes:
        defines["WITH_MESHES"] = ""
    if opacity_exponent != 1.0:
        defines["OPACITY_EXPONENT"] = ""
    if with_denoise_data:
        defines["WITH_DENOISE_DATA"] = ""
    if with_slices:
        defines["WITH_SLICES"] = ""
    return defines


def cutter_defines(cutters, with_events, with_caps=False):
    """The ray march defines of a volume's cutters (cutters.glsl): WITH_CUTTERS and CUTTER_COUNT where it
    has any (their intervals clip the rays; a loop over a count the compiler knows is unrolled, and
    llvmpipe runs the frame with one box cutter 0.85x as long as with the count from the block),
    CUTTER_EVENTS where the march must stop at some (holes, INSIDE cutters), CUTTER_CAPS where some
    caps (the ray ends on the first that shows); none without cutters, so that variant's code stays as
    it was."""
    if not cutters:
        return {}
    return {"WITH_CUTTERS": "", "CUTTER_COUNT": str(len(cutters)), **({"CUTTER_EVENTS": ""} if with_events else {}),
            **({"CUTTER_CAPS": ""} if with_caps else {})}


def cut_normal_defines(shaded, cut_normals):
    """WITH_CUT_NORMALS (cut_normals.glsl: the samples next to a cut take its normal) where a style shades
    with the gradient's normal and some cut counts (cut_normals: the frame's cut_normals member's envelope
    flags and the cutters' own, engine/frame.py cut_normal_members); none otherwise, so that every other
    variant stays as it was."""
    return {"WITH_CUT_NORMALS": ""} if shaded and cut_normals else {}


def _create(info, defines):
    import gpu
    for name, value in {**constant_defines(), **defines}.items():
        if value == "":
            info.define(name)
        else:
            info.define(name, value)
    return gpu.shader.create_from_info(info)


def _info():
    import gpu
    return gpu.types.GPUShaderCreateInfo()


def _mida_raymarch(defines):
    info = _info()
    info.typedef_source(source("mida_frame.glsl"))
    info.uniform_buf(0, "MidaFrame", "frame")
    info.sampler(0, "FLOAT_3D", "volume_tex")
    info.sampler(1, "FLOAT_3D", "cells_tex")
    if "WITH_LABELS" in defines:     # the labels take the 3D envelope's slots (a variant has one or the other)
        info.sampler(2, "FLOAT_3D", "label_tex")
        info.sampler(3, "FLOAT_3D", "label_cells_tex")
    else:
        info.sampler(2, "FLOAT_3D", "field_tex")
        info.sampler(3, "FLOAT_3D", "field_cells_tex")
    info.sampler(4, "FLOAT_2D", "prev_color")
    info.sampler(5, "FLOAT_2D", "prev_depth")
    info.sampler(6, "FLOAT_2D", "opaque_color")
    info.sampler(7, "FLOAT_2D", "opaque_depth")
    for layer in range(PEEL_LAYERS):
        info.sampler(8 + 2 * layer, "FLOAT_2D", f"layer_color{layer}")
        info.sampler(9 + 2 * layer, "FLOAT_2D", f"layer_depth{layer}")
    info.sampler(8 + 2 * PEEL_LAYERS, "FLOAT_2D", "lut_tex")   # colour ramps: LUT_SIZE x 2 (outside, inside)
    info.sampler(9 + 2 * PEEL_LAYERS, "FLOAT_2D", "tf2d_tex")  # 2D TFs: TF2D_SIZE x 2 TF2D_SIZE (outside, inside)
    for brick in range(1, int(defines.get("BRICKS", 1))):      # brick 0 is volume_tex
        info.sampler(9 + 2 * PEEL_LAYERS + brick, "FLOAT_3D", f"brick{brick}_tex")
    if "WITH_ILLUMINATION" in defines:     # shadows and occlusion (engine/illumination.py): RGBA32F
        info.sampler(9 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_3D", "illum_tex")
    if "WITH_GRADIENT_TEXTURE" in defines:     # the gradient at the voxel centres (volume_cache.gradient_texture)
        info.sampler(12 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_3D", "gradient_tex")
    if "WITH_WORLD_TEXTURE" in defines:    # the World's environment map (engine/world_texture.py): RGBA32F lat-long
        info.sampler(10 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_2D", "world_tex")
    if "WITH_DENOISE_DATA" in defines:     # the passes behind's albedo and normal (denoise.glsl)
        info.sampler(10 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_2D", "prev_albedo")
        info.sampler(11 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_2D", "prev_normal")
    if "WITH_CELL_MAJORANTS" in defines:   # the path tracer's majorant of each macro cell (volume_cache.majorant_texture)
        info.sampler(15 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_3D", "majorant_cells_tex")
    if "WITH_MESH_MEDIUM" in defines:      # the meshes' extinction over the illumination grid (illumination.MeshMedium)
        info.sampler(16 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_3D", "meshes_tex")
    if "WITH_LABEL_COLOURS" in defines:    # a label map in its colours (modes/labels.py): numbers, colour table,
        info.sampler(13 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_3D", "label_numbers_tex")     # uniform cells
        info.sampler(14 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_2D", "label_colours_tex")
        info.sampler(17 + 2 * PEEL_LAYERS + MAX_BRICKS, "FLOAT_3D", "label_uniform_tex")
    info.vertex_in(0, "VEC2", "pos")
    info.fragment_out(0, "VEC4", "out_color")
    info.fragment_out(1, "VEC4", "out_depth")
    if "WITH_DENOISE_DATA" in defines:
        info.fragment_out(2, "VEC4", "out_albedo")
        info.fragment_out(3, "VEC4", "out_normal")
    info.vertex_source(source("fullscreen.vert"))
    info.fragment_source(raymarch_source(defines["OUTSIDE_MODE"], defines["INSIDE_MODE"],
                                         int(defines.get("BRICKS", 1))))
    return _create(info, defines)


def _field_add(defines):
    info = _info()
    info.image(0, "R32F", "FLOAT_3D", "field_img", qualifiers={"READ", "WRITE"})
    info.sampler(0, "FLOAT_2D", "tile_tex")        # RG32F per tile and chunk: first entry, count
    info.sampler(1, "FLOAT_2D", "list_tex")        # RGBA32F entries, LIST_WIDTH a row
    info.push_constant("IVEC4", "span")            # first tile k, j; last texel k, j
    info.push_constant("IVEC4", "chunks")          # first chunk along i, tiles along j, texels
                                                   # along i, 1 where the field is all zero
    info.local_group_size(FIELD_TILE, FIELD_TILE, 1)
    info.compute_source(source("field_add.comp"))
    return _create(info, {"TILE": str(FIELD_TILE), "CHUNK": str(FIELD_CHUNK),
                          "LIST_WIDTH": str(FIELD_LIST_WIDTH), **defines})


def _cells_info(images, main):
    info = _info()
    for slot, (fmt, name, qualifiers) in enumerate(images):
        info.image(slot, fmt, "FLOAT_3D", name, qualifiers=qualifiers)
    info.push_constant("IVEC4", "cell_count")
    info.push_constant("IVEC4", "field_size")
    info.push_constant("VEC4", "cell_edge")          # macro-cell edge in voxels along i, j, k
    info.push_constant("VEC4", "texels_per_voxel")   # along i, j, k
    info.push_constant("IVEC4", "first")             # the invocations' range, inclusive
    info.push_constant("IVEC4", "last")
    info.local_group_size(FIELD_GROUP, FIELD_GROUP, FIELD_GROUP)
    info.compute_source(source("field_cells_common.glsl", main))
    return info


def _field_planes(defines):
    return _create(_cells_info([("R32F", "field_img", {"READ"}), ("RG32F", "planes_img", {"WRITE"})],
                               "field_planes.comp"), defines)


def _field_cells(defines):
    return _create(_cells_info([("RG32F", "planes_img", {"READ"}), ("RG32F", "cells_img", {"WRITE"})],
                               "field_cells.comp"), defines)


def _mesh(defines):
    import gpu
    iface = gpu.types.GPUStageInterfaceInfo("mida_mesh_iface")
    iface.smooth("VEC3", "world_pos")
    iface.smooth("VEC3", "world_nor")
    info = _info()
    if "PEEL" in defines:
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
    return _create(info, defines)


def _accumulate(defines):
    """A sample into a running mean (accumulate.frag): FIRST copies colour and depth."""
    info = _info()
    info.sampler(0, "FLOAT_2D", "sample_color")
    if "FIRST" in defines:
        info.sampler(1, "FLOAT_2D", "sample_depth")
    else:
        info.sampler(1, "FLOAT_2D", "prev_mean")
        info.push_constant("FLOAT", "count")       # the samples in the mean with this one
    info.vertex_in(0, "VEC2", "pos")
    info.fragment_out(0, "VEC4", "out_color")
    if "FIRST" in defines:
        info.fragment_out(1, "VEC4", "out_depth")
    info.vertex_source(source("fullscreen.vert"))
    info.fragment_source(source("accumulate.frag"))
    return _create(info, defines)


def _illumination_extinction(defines):
    """The illumination volume's medium (illumination_extinction.comp)."""
    info = _info()
    info.image(0, "RG32F", "FLOAT_3D", "extinction_img", qualifiers={"WRITE"})
    info.sampler(0, "FLOAT_3D", "volume_tex")      # the volume, or one of its bricks (BRICKED)
    info.sampler(1, "FLOAT_3D", "region_tex")      # the envelope's field or the labels' mask (or a placeholder)
    info.sampler(2, "FLOAT_2D", "table_tex")       # R32F: LUT_SIZE x 2 rows, the regions' extinction tables
    info.push_constant("IVEC4", "grid")            # the grid's texels along i, j, k; the table's rows a region
    info.push_constant("VEC4", "dims")             # the volume's voxels along i, j, k; the envelope's threshold
    info.push_constant("VEC4", "outside_style")    # low, 1 / width, above, 0
    info.push_constant("VEC4", "inside_style")
    info.push_constant("VEC4", "brick_first")      # BRICKED: the brick's first voxel,
    info.push_constant("VEC4", "brick_size")       # the voxels its texture holds,
    info.push_constant("VEC4", "brick_stride")     # the plan's stride; w: the brick's number
    info.push_constant("VEC4", "brick_counts")     # and its bricks along i, j, k
    if "WITH_LABEL_COLOURS" in defines:            # a region whose medium is the label map (modes/labels.py)
        info.sampler(3, "FLOAT_3D", "label_numbers_tex")
        info.sampler(4, "FLOAT_2D", "label_colours_tex")
    if "WITH_MESHES" in defines:                   # R32F over the grid: the meshes' extinction (illumination.mesh_medium)
        info.sampler(5, "FLOAT_3D", "meshes_tex")
    if "WITH_CUTTERS" in defines:                  # the frame's block, holding the cutters alone
        info.typedef_source(source("mida_frame.glsl"))
        info.uniform_buf(0, "MidaFrame", "frame")
    info.local_group_size(ILLUMINATION_GROUP, ILLUMINATION_GROUP, ILLUMINATION_GROUP)
    info.compute_source(source("cutter_shapes.glsl", "illumination_extinction.comp"))
    return _create(info, defines)


def _gradient(defines):
    """The volume's gradient at its voxel centres (gradient.comp), for march_common.glsl index_gradient."""
    info = _info()
    info.image(0, "RGBA16F", "FLOAT_3D", "gradient_img", qualifiers={"WRITE"})
    info.sampler(0, "FLOAT_3D", "volume_tex")
    info.push_constant("IVEC4", "grid")            # the voxels along i, j, k; the exponent of the scale
    info.local_group_size(*GRADIENT_GROUP)
    info.compute_source(source("gradient.comp"))
    return _create(info, defines)


def _label_unpack(defines):
    """The labels' union mask unpacked to one R16F texel a voxel (label_unpack.comp), for label_at's filter."""
    info = _info()
    info.image(0, "R16F", "FLOAT_3D", "mask_img", qualifiers={"WRITE"})
    info.sampler(0, "FLOAT_3D", "bits_tex")
    info.push_constant("IVEC4", "grid")            # the voxels along i, j, k
    info.local_group_size(*GRADIENT_GROUP)
    info.compute_source(source("label_unpack.comp"))
    return _create(info, defines)


def _illumination_sweep(defines):
    """One slice of a light's transmittance (illumination_sweep.comp)."""
    info = _info()
    info.image(0, "RG32F", "FLOAT_3D", "extinction_img", qualifiers={"READ"})
    info.image(1, "RGBA32F", "FLOAT_3D", "light_img", qualifiers={"READ", "WRITE"})
    info.push_constant("IVEC4", "grid")            # texels along i, j, k; the light's channel
    info.push_constant("IVEC4", "slice")           # axis, slice, step (+1, -1: away from the light), 1 on the first
    info.push_constant("VEC4", "light")            # sun: texel step towards it over one slice, w 0; point: texel
                                                   # position, w 1
    info.push_constant("VEC4", "soft")             # x: sun, tan(half angle); point: radius (world)
    info.push_constant("MAT3", "to_world")         # texel-space vectors to world vectors
    info.local_group_size(ILLUMINATION_GROUP * ILLUMINATION_GROUP, ILLUMINATION_GROUP, 1)
    info.compute_source(source("illumination_sweep.comp"))
    return _create(info, defines)


def _illumination_ao(defines):
    """One box-mean pass of the ambient occlusion (illumination_ao.comp): AO_FIRST, the middle one, AO_LAST."""
    info = _info()
    if "AO_LAST" in defines:
        info.image(0, "R32F", "FLOAT_3D", "src_img", qualifiers={"READ"})
        info.image(1, "RG32F", "FLOAT_3D", "extinction_img", qualifiers={"READ"})
        info.image(2, "RGBA32F", "FLOAT_3D", "light_img", qualifiers={"READ", "WRITE"})
    else:
        info.image(0, "RG32F" if "AO_FIRST" in defines else "R32F", "FLOAT_3D", "src_img", qualifiers={"READ"})
        info.image(1, "R32F", "FLOAT_3D", "dst_img", qualifiers={"WRITE"})
    info.push_constant("IVEC4", "grid")            # texels along i, j, k; the pass's axis
    info.push_constant("IVEC4", "window")          # half-width in texels; AO_LAST: the regions it writes (bits)
    info.push_constant("VEC4", "radius")           # AO_FIRST: the radius, world units
    info.local_group_size(ILLUMINATION_GROUP, ILLUMINATION_GROUP, ILLUMINATION_GROUP)
    info.compute_source(source("illumination_ao.comp"))
    return _create(info, defines)


# name: (builder, the defines of that name); get() adds the caller's defines to these
_SHADERS = {
    "mida_raymarch": (_mida_raymarch, raymarch_defines()),
    "mesh_opaque": (_mesh, {}), "mesh_peel": (_mesh, {"PEEL": ""}),
    "field_add": (_field_add, {"ENTRY_TEXELS": "4"}),
    "field_add_flatten": (_field_add, {"FLATTEN": "", "ENTRY_TEXELS": "6"}),
    "field_planes": (_field_planes, {}), "field_cells": (_field_cells, {}),
    "gradient": (_gradient, {}), "label_unpack": (_label_unpack, {}),
    "illumination_extinction": (_illumination_extinction, {}), "illumination_sweep": (_illumination_sweep, {}),
    "illumination_ao_first": (_illumination_ao, {"AO_FIRST": ""}), "illumination_ao": (_illumination_ao, {}),
    "illumination_ao_last": (_illumination_ao, {"AO_LAST": ""}),
    "accumulate_first": (_accumulate, {"FIRST": ""}), "accumulate": (_accumulate, {}),
}


def get(name, defines=None):
    """The compiled shader `name` with `defines` ({name: value}, value "" for a flag) added to its
    own; compiled once per define set. Needs an active GPU context."""
    builder, own = _SHADERS[name]
    merged = {**own, **(defines or {})}
    key = (name, tuple(sorted(merged.items())))
    shader = _compiled.get(key)
    if shader is None:
        shader = _compiled[key] = builder(merged)
    return shader
