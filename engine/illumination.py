"""Shadows and ambient occlusion: the illumination volume on the GPU (docs/architecture.md "Shadows and
ambient occlusion"; numpy twin reference/illumination.py).

Over a grid of at most ILLUMINATION_SIZE texels along the volume's longest axis, three compute passes:
the medium (illumination_extinction.comp: each texel's extinction per world unit under its own region's
style, Mode.extinction), each shadowed scene light's transmittance (illumination_sweep.comp: a sweep of
slices from the light's side, one dispatch a slice) and the ambient occlusion (illumination_ao.comp:
three box means of the occupancy). The march reads it once per shaded sample
(march_common.glsl light_sample). It depends on the data, the styles' media, the regions (the
envelope's field, the labels), the lights and the volume's placement, never on the camera: it is
rebuilt when its content key changes and camera moves reuse it.

The headlight casts no shadows (they lie behind what it lights, as seen from where it stands): it and
the ambient term are occluded by the AO. The 2D screen envelope does not enter the medium (its region
is the scene camera's projection, not a place in the volume). bpy-free at import; the GPU work needs
the engine's context.
"""

from dataclasses import dataclass, field
import math
import time

import numpy as np

from .. import gpu_shaders, modes
from ..constants import ILLUMINATION_SIZE, LUT_SIZE, MAX_CUTTERS, SHADOW_LIGHTS
from ..reference import cutters as reference_cutters
from ..modes import shading as mode_shading
from . import volume_cache

GROUP = gpu_shaders.ILLUMINATION_GROUP


def grid_shape(shape, size=ILLUMINATION_SIZE):
    """The illumination grid of a volume of this many voxels: its longest axis at most size texels,
    the others in proportion (at least one)."""
    n = np.asarray(shape, np.float64)
    scale = min(1.0, size / n.max())
    return tuple(int(max(1, math.ceil(x * scale - 1e-9))) for x in n)


def texel_to_index(shape, grid):
    """4x4: the index position of each texel centre, p = (q + 0.5) n / m - 0.5 (the same box, so the
    march reads it at (p + 0.5) / n)."""
    ratio = np.asarray(shape, np.float64) / np.asarray(grid, np.float64)
    m = np.diag([*ratio, 1.0])
    m[:3, 3] = 0.5 * ratio - 0.5
    return m


@dataclass(frozen=True)
class Sweep:
    """A light's sweep over the grid: slices (first, last, step) along axis, away from the light."""
    axis: int
    runs: tuple                  # ((first slice, step), ...): one run, or two for a light inside the slices
    light: tuple                 # sun: texel step towards it over one slice, w 0; point: texel position, w 1
    soft: float                  # sun: tan(half angle); point: radius (world units)


def sweep_of(light, texel_to_world, grid):
    """How a light's transmittance is swept (Sweep): along the axis that the light's rays cross the most
    slices of (sun) or that it lies farthest out along (point, spot; area lights are points here)."""
    m = np.asarray(grid, np.float64)
    linear = np.asarray(texel_to_world, np.float64)[:3, :3]
    if light.kind == 'SUN':
        towards = np.linalg.solve(linear, -np.asarray(light.direction, np.float64))
        axis = int(np.argmax(np.abs(towards)))
        step = -1 if towards[axis] > 0 else 1
        return Sweep(axis, ((int(m[axis]) - 1 if step < 0 else 0, step),), (*(towards / abs(towards[axis])), 0.0),
                     math.tan(0.5 * max(light.size, 0.0)))
    at = np.linalg.solve(np.asarray(texel_to_world, np.float64), [*light.position, 1.0])[:3]
    edge = np.linalg.norm(linear, axis=0)
    outside = np.maximum(np.maximum(-at, at - (m - 1)), 0.0) * edge
    axis = int(np.argmax(outside)) if outside.max() > 0 else int(np.argmax(np.abs(at - (m - 1) / 2) * edge))
    runs = []
    if at[axis] < m[axis] - 1:
        runs.append((int(max(0, math.ceil(at[axis]))), 1))
    if at[axis] > 0:
        runs.append((int(min(m[axis] - 1, math.floor(at[axis]))), -1))
    return Sweep(axis, tuple(runs), (*at, 1.0), max(light.size, 0.0))


def shadowed_lights(styles, lights):
    """The scene lights the volume holds a transmittance for: the first SHADOW_LIGHTS, where a shaded
    style of the volume has shadows."""
    if not any(_reads(s) and mode_shading.shadows(s) for s in styles):
        return ()
    return tuple(lights)[:SHADOW_LIGHTS]


def _reads(style):
    shading = modes.of_style(style).shading
    return shading is not None and shading.illuminated(style)


def occlusion_radii(styles):
    """Each region's AO radius (world units), 0 where its style has no occlusion."""
    return tuple(float(s.ao_radius) if _reads(s) and mode_shading.occlusion(s) else 0.0 for s in styles)


def ao_windows(radius, texel_to_world):
    """The box's half-width in texels along each axis for a radius in world units."""
    edge = np.linalg.norm(np.asarray(texel_to_world, np.float64)[:3, :3], axis=0)
    return tuple(int(round(radius / e)) for e in edge)


def needed(styles):
    return any(_reads(s) for s in styles)


@dataclass
class Illumination:
    key: tuple
    grid: tuple
    texture: object              # RGBA32F 3D: the shadowed lights' transmittance, the occlusion in alpha
    extinction: object           # RG32F 3D: extinction per world unit, region
    seconds: float = 0.0         # the last build's (GPU work flushed)
    builds: int = 0


_volumes = {}
last_build = {}                  # the last build's seconds and grid, for the benchmarks


def volume_texture(vol, baked, brick_textures, snapshot, label_textures=None):
    """The illumination texture of a resolved volume (engine/frame.py ResolvedVolume) for this snapshot's
    lights; rebuilt only when what it depends on changed. baked: the envelope's field (or None);
    label_textures: the labels' (mask, cells) textures where the labels are the inside region."""
    styles = (vol.outside, vol.inside)
    shape = tuple(vol.entry.grid.shape)
    grid = grid_shape(shape)
    t2w = vol.index_to_world @ texel_to_index(shape, grid)
    voxel_edge = float(np.linalg.norm(vol.index_to_world[:3, :3], axis=0).min())
    tables, params = modes.extinction_rows(vol.outside, vol.inside, voxel_edge)
    colours = getattr(vol, "label_colours", None) if np.any(params[:, 3] > 0.0) else None
    if colours is None:
        params[:, 3] = 0.0          # a label map that cannot be drawn casts nothing
    lights = shadowed_lights(styles, getattr(snapshot, "lights", ()))
    radii = occlusion_radii(styles)
    meshes = mesh_medium(getattr(snapshot, "meshes", ()), t2w, grid)
    cutters = tuple(getattr(vol.draw, "cutters", ()))[:MAX_CUTTERS]
    region = ("envelope", baked.rows.tobytes(), float(vol.draw.envelope.threshold)) if baked is not None else \
        ("labels", vol.labels.key) if label_textures is not None else ()
    key = (vol.entry.key, snapshot.texture_format, grid, tables.tobytes(), params.tobytes(), region,
           tuple((l.kind, tuple(l.position), tuple(l.direction), float(l.size)) for l in lights), radii,
           np.asarray(vol.index_to_world).tobytes(), colours.cells_key if colours is not None else (),
           meshes.key if meshes is not None else (),
           # the cutters' shapes and what they do (not their caps, which the medium does not see)
           tuple((tuple(reference_cutters.block_params(c)[:3]), np.asarray(c.world_to_unit).tobytes())
                 for c in cutters))
    slot = (vol.entry.key, vol.draw.name)
    found = _volumes.get(slot)
    if found is not None and found.key == key:
        return found.texture
    import gpu
    started = time.perf_counter()
    if found is None or found.grid != grid:
        m = grid[::-1]
        found = _volumes[slot] = Illumination(key, grid, gpu.types.GPUTexture(m, format='RGBA32F'),
                                              gpu.types.GPUTexture(m, format='RG32F'))
    found.key = key
    found.texture.clear(format='FLOAT', value=(1.0, 1.0, 1.0, 1.0))
    region_tex = baked.texture if baked is not None else label_textures[0] if label_textures is not None else None
    _extinction(found, vol, brick_textures, region_tex, tables, params, baked, label_textures is not None, colours,
                meshes, cutters)
    for channel, light in enumerate(lights):
        _sweep(found, sweep_of(light, t2w, grid), channel, t2w)
    _occlusion(found, radii, t2w)
    found.seconds = time.perf_counter() - started      # the dispatches' (the GPU may still be at work)
    found.builds += 1
    last_build.clear()
    last_build.update(seconds=found.seconds, grid=grid, lights=len(lights), occlusion=any(radii))
    return found.texture


def casting_meshes(meshes):
    """(triangle corners (t, 3, 3), opacity) of the scene's meshes that cast shadows onto the volume:
    every visible mesh whose Shadow ray visibility is on (Object > Visibility, as Cycles has it), by its
    display opacity (a holdout as opaque)."""
    return [(m.positions.reshape(-1, 3, 3), 1.0 if m.holdout else float(m.color[3])) for m in meshes
            if getattr(m, "casts_shadow", True) and (m.holdout or m.color[3] > 0.0) and len(m.positions)]


@dataclass
class MeshMedium:
    """The extinction per world unit the scene's meshes' surfaces add to a volume's illumination grid
    (volume/occupancy.py: each texel a surface passes through, its opacity over a texel edge), for the
    illumination volume's medium and the path tracer's rays (gpu_shaders/modes/cinematic.glsl
    WITH_MESH_MEDIUM): one texture for both, and its largest a macro cell for the tracking's majorants."""
    key: tuple
    sigma: np.ndarray
    texture: object = None
    cells: dict = field(default_factory=dict)      # (cell edges, cell counts) -> occupancy.cell_maxima


_mesh_media = {}


def mesh_medium(meshes, t2w, grid):
    """The MeshMedium of these meshes over the grid of texel_to_world t2w, or None without a mesh that
    casts. Keyed by the triangles' bytes, so a camera move, which collects the meshes again, reuses
    the last build; remembered for the last few keys."""
    import hashlib
    from ..modes.shading import opacity_extinction
    from ..volume import occupancy
    casting = casting_meshes(meshes)
    if not casting:
        return None
    digest = hashlib.blake2b(np.asarray(t2w, np.float64).tobytes() + repr(tuple(grid)).encode(), digest_size=16)
    for corners, opacity in casting:
        digest.update(np.ascontiguousarray(corners, np.float32).tobytes())
        digest.update(repr(opacity).encode())
    key = ("meshes", digest.hexdigest())
    found = _mesh_media.get(key)
    if found is None:
        edge = float(np.linalg.norm(np.asarray(t2w, np.float64)[:3, :3], axis=0).min())
        grid_occupancy = occupancy.occupancy(casting, np.linalg.inv(np.asarray(t2w, np.float64)), grid)
        if len(_mesh_media) >= 4:
            _mesh_media.clear()
        found = _mesh_media[key] = MeshMedium(key, np.ascontiguousarray(opacity_extinction(grid_occupancy, edge),
                                                                        np.float32))
    return found


def traced_mesh_medium(vol, meshes):
    """The MeshMedium of a resolved volume's illumination grid for these meshes (None without one)."""
    shape = tuple(vol.entry.grid.shape)
    grid = grid_shape(shape)
    return mesh_medium(meshes, vol.index_to_world @ texel_to_index(shape, grid), grid)


def mesh_cell_maxima(medium, entry):
    """A MeshMedium's largest extinction over each of the entry's macro cells (occupancy.cell_maxima)."""
    from ..volume import occupancy
    key = (tuple(entry.cell_size), entry.cells.shape[:3])
    if key not in medium.cells:
        medium.cells[key] = occupancy.cell_maxima(medium.sigma, entry.grid.shape, *key)
    return medium.cells[key]


def mesh_medium_texture(medium):
    """The R32F 3D texture of a MeshMedium's extinction (made once); needs the GPU context."""
    if medium.texture is None:
        medium.texture = volume_cache.array_texture(medium.sigma, 'R32F')
    return medium.texture


def _uniform(shader, kind, name, value):
    """Set a push constant, where the variant uses it (the compiler drops the others: the inside
    region's style without a region, the bricks' without bricks)."""
    try:
        getattr(shader, f"uniform_{kind}")(name, value)
    except ValueError as exc:
        if "not found" not in str(exc):
            raise


def _placeholder_3d():
    import gpu
    tex = _placeholders.get("3d")
    if tex is None:
        tex = _placeholders["3d"] = gpu.types.GPUTexture((1, 1, 1), format='R32F')
        tex.clear(format='FLOAT', value=(0.0,))
    return tex


_placeholders = {}


def _groups(*counts):
    return tuple(max(1, -(-int(c) // g)) for c, g in counts)


def cutter_block(cutters, index_to_world):
    """The frame block (gpu_shaders/mida_frame.glsl) the medium pass reads its cutters from: their
    rows (reference/cutters.py block_params) and matrices from the volume's index space to each unit
    shape (the pass works in index space), every other member zero."""
    values = {name: np.zeros(size) for name, size in _FRAME_LAYOUT}
    matrices, params = reference_cutters.block_rows(cutters, index_to_world)
    values.update(cutters=[float(len(cutters)), 0.0, 0.0, 0.0], cutter_matrix=matrices, cutter_params=params)
    return gpu_shaders.pack_block(_FRAME_LAYOUT, values)


_FRAME_LAYOUT = gpu_shaders.frame_layout()


def _extinction(found, vol, brick_textures, region_tex, tables, params, baked, labels, colours=None,
                meshes=None, cutters=()):
    """The medium pass; colours: the volume's volume_cache.LabelColours where a region's medium is the
    label map (modes/labels.py extinction); meshes: the MeshMedium the meshes add, or None; cutters:
    the volume's (snapshot Cutter), which cut its medium away and reshape its region."""
    import gpu
    rows = tables.shape[1]
    table = np.ascontiguousarray(tables.reshape(2 * rows, LUT_SIZE), np.float32)
    table_tex = gpu.types.GPUTexture((LUT_SIZE, 2 * rows), format='R32F',
                                     data=gpu.types.Buffer('FLOAT', table.size, table.ravel()))
    defines = {}
    if baked is not None:
        defines["WITH_ENVELOPE"] = ""
    elif labels:
        defines["WITH_LABELS"] = ""
    if rows > 1:
        defines["WITH_GRADIENT"] = ""
    if colours is not None:
        defines["WITH_LABEL_COLOURS"] = ""
        numbers_tex, colours_tex = volume_cache.label_colour_textures(colours)
    if meshes is not None:
        defines["WITH_MESHES"] = ""
    block = None
    if cutters:
        defines.update(WITH_CUTTERS="", CUTTER_COUNT=str(len(cutters)))
        values = cutter_block(cutters, np.asarray(vol.index_to_world, np.float64))
        block = gpu.types.GPUUniformBuf(gpu.types.Buffer('FLOAT', values.size, values))
    plan = vol.bricks if vol.bricks is not None and vol.bricks.count > 1 else None
    if plan is not None:
        defines["BRICKED"] = ""
    shader = gpu_shaders.get("illumination_extinction", defines)
    shape = np.asarray(vol.entry.grid.shape, np.float64)
    threshold = float(vol.draw.envelope.threshold) if baked is not None else 0.0
    grid = found.grid
    bricks = [(0, None)] if plan is None else list(enumerate(plan.bricks()))
    for number, brick in bricks:
        shader.bind()
        shader.image("extinction_img", found.extinction)
        shader.uniform_sampler("volume_tex", brick_textures[number])
        shader.uniform_sampler("region_tex", region_tex if region_tex is not None else _placeholder_3d())
        shader.uniform_sampler("table_tex", table_tex)
        if colours is not None:
            shader.uniform_sampler("label_numbers_tex", numbers_tex)
            shader.uniform_sampler("label_colours_tex", colours_tex)
        if meshes is not None:
            shader.uniform_sampler("meshes_tex", mesh_medium_texture(meshes))
        if block is not None:
            shader.uniform_block("frame", block)
        _uniform(shader, "int", "grid", (*grid, rows))
        _uniform(shader, "float", "dims", (*shape, threshold))
        _uniform(shader, "float", "outside_style", tuple(map(float, params[0])))
        _uniform(shader, "float", "inside_style", tuple(map(float, params[1])))
        if brick is None:
            first, size, stride, counts = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0)
        else:
            first, size = brick
            stride, counts = plan.stride, plan.counts
        _uniform(shader, "float", "brick_first", (*map(float, first), 0.0))
        _uniform(shader, "float", "brick_size", (*map(float, size), 0.0))
        _uniform(shader, "float", "brick_stride", (*map(float, stride), float(number)))
        _uniform(shader, "float", "brick_counts", (*map(float, counts), 0.0))
        gpu.compute.dispatch(shader, *_groups((grid[2], GROUP), (grid[1], GROUP), (grid[0], GROUP)))


def _sweep(found, sweep, channel, t2w):
    import gpu
    shader = gpu_shaders.get("illumination_sweep")
    grid = found.grid
    u, v = [a for a in range(3) if a != sweep.axis]
    groups = _groups((grid[u], GROUP * GROUP), (grid[v], GROUP))
    to_world = [float(x) for x in np.asarray(t2w, np.float64)[:3, :3].T.ravel()]    # column-major
    shader.bind()
    shader.image("extinction_img", found.extinction)
    shader.image("light_img", found.texture)
    _uniform(shader, "int", "grid", (*grid, channel))
    _uniform(shader, "float", "light", tuple(map(float, sweep.light)))
    _uniform(shader, "float", "soft", (float(sweep.soft), 0.0, 0.0, 0.0))
    _uniform(shader, "float", "to_world", to_world)
    for first, step in sweep.runs:
        last = grid[sweep.axis] if step > 0 else -1
        for number, s in enumerate(range(first, last, step)):
            _uniform(shader, "int", "slice", (sweep.axis, s, step, 1 if number == 0 and sweep.light[3] == 0 else 0))
            gpu.compute.dispatch(shader, *groups, 1)


def _occlusion(found, radii, t2w):
    """The AO of each region with a radius, into the texture's alpha (one set of passes a radius)."""
    import gpu
    grid = found.grid
    by_radius = {}
    for region, radius in enumerate(radii):
        if radius > 0.0:
            by_radius[radius] = by_radius.get(radius, 0) | (1 << region)
    if not by_radius:
        return
    m = grid[::-1]
    scratch = [gpu.types.GPUTexture(m, format='R32F') for _ in range(2)]
    groups = _groups((grid[2], GROUP), (grid[1], GROUP), (grid[0], GROUP))
    for radius, regions in by_radius.items():
        windows = ao_windows(radius, t2w)
        passes = (("illumination_ao_first", {"src_img": found.extinction, "dst_img": scratch[0]}),
                  ("illumination_ao", {"src_img": scratch[0], "dst_img": scratch[1]}),
                  ("illumination_ao_last", {"src_img": scratch[1], "extinction_img": found.extinction,
                                            "light_img": found.texture}))
        for axis, (name, images) in enumerate(passes):
            shader = gpu_shaders.get(name)
            shader.bind()
            for image, texture in images.items():
                shader.image(image, texture)
            _uniform(shader, "int", "grid", (*grid, axis))
            _uniform(shader, "int", "window", (windows[axis], regions, 0, 0))
            _uniform(shader, "float", "radius", (float(radius), 0.0, 0.0, 0.0))
            gpu.compute.dispatch(shader, *groups)


def texture_of(vol):
    """The illumination texture volume_texture built for vol in this frame."""
    return _volumes[(vol.entry.key, vol.draw.name)].texture


def retain(slots):
    for slot in [s for s in _volumes if s not in slots]:
        del _volumes[slot]


def release():
    """Forget every illumination volume (render_engine.release_gpu_resources)."""
    _volumes.clear()
    _placeholders.clear()


def cached():
    return dict(_volumes)
