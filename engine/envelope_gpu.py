"""The baked envelope field on the GPU: incremental on new elements, full rebake otherwise.

A volume's field lives in texel space of its box; elements are compared as
texel-space rows (FieldGrid.element_rows), so moving the volume and its
envelope together does not rebake, and painting one more element adds only
that element's term over the texels it reaches.

Final renders (final_bakes()) never use the incremental path: an incremental field differs from
a fresh bake of the same elements by float round-off (~3e-8), which would make frame N of an
animation depend on the frames before it. There every change rebakes from scratch, so a frame's
field is a function of its own elements only.
"""

import threading
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .. import gpu_shaders
from ..envelope import field


@dataclass
class BakedField:
    grid: field.FieldGrid
    texture: object           # R32F 3D, the summed field
    cells: object             # RG32F 3D, per macro cell field min/max
    planes: object            # RG32F 3D scratch: per field plane and cell column min/max
    rows: np.ndarray          # texel-space element rows baked so far
    full_bakes: int = 0
    element_adds: int = 0
    increments: int = 0       # incremental adds and subtractions since the last full bake


_fields = {}
MAX_INCREMENTAL_REMOVALS = 2     # more removed elements than this: rebake from scratch
MAX_INCREMENTS = 2000            # bound the float round-off that add/subtract cycles accumulate


def _common_prefix(a, b):
    n = min(len(a), len(b))
    if n == 0:
        return 0
    same = np.all(a[:n] == b[:n], axis=1)
    return n if same.all() else int(np.argmin(same))


def _groups(count):
    return max(1, -(-int(count) // gpu_shaders.FIELD_GROUP))


TILE = gpu_shaders.FIELD_TILE    # texel columns (k, j) per work group side of field_add.comp
CHUNK = gpu_shaders.FIELD_CHUNK  # texels along i per invocation (its private sum)
LOOP_BUDGET = 60000 - 2 * CHUNK  # loop iterations per invocation (llvmpipe stops a loop at 65535),
                                 # less its clearing and storing loops
MAX_BATCH = 4096                 # elements per slice of the rows (packed and dispatched together)
MAX_PAIRS = 1 << 22              # tile list entries per slice (offsets exact as floats, at most
                                 # MAX_PAIRS / FIELD_LIST_WIDTH texture rows)


def _tiles(rows):
    """First tile (tc, tj, tk) and tile counts along i, j, k of each element's texel box; a tile
    is TILE x TILE texel columns (k, j) by CHUNK texels along i."""
    lo = rows[:, 22:25].astype(np.int64) // (CHUNK, TILE, TILE)
    return lo, rows[:, 25:28].astype(np.int64) // (CHUNK, TILE, TILE) - lo + 1


def _slices(rows):
    """Consecutive element ranges of at most MAX_BATCH elements and MAX_PAIRS tile list entries."""
    total = np.cumsum(np.prod(_tiles(rows)[1], axis=1))
    out, a = [], 0
    while a < len(rows):
        before = total[a - 1] if a else 0
        b = min(max(int(np.searchsorted(total, before + MAX_PAIRS, side="right")), a + 1), a + MAX_BATCH)
        out.append((a, b))
        a = b
    return out


def _tile_pairs(rows):
    """(element, tk, tj, tc) of every tile that an element's texel box reaches, element-major."""
    lo, counts = _tiles(rows)
    nc, nj, nk = counts.T
    per = nc * nj * nk
    element = np.repeat(np.arange(len(rows)), per)
    local = np.arange(per.sum()) - np.repeat(np.cumsum(per) - per, per)
    nk_, nj_ = np.repeat(nk, per), np.repeat(nj, per)
    tk = np.repeat(lo[:, 2], per) + local % nk_
    tj = np.repeat(lo[:, 1], per) + local // nk_ % nj_
    tc = np.repeat(lo[:, 0], per) + local // (nk_ * nj_)
    return element, tk, tj, tc


def _batches(rows, element, tile):
    """Consecutive element ranges [a, b), one dispatch each, such that in every tile the loop
    iterations of an invocation (the i extents of the tile's elements, plus the loops' own) stay
    within LOOP_BUDGET."""
    cost = np.minimum(rows[:, 25] - rows[:, 22] + 5, CHUNK).astype(np.int64) + 4
    order = np.argsort(tile, kind="stable")              # by tile, element order within a tile
    tile, element_by_tile = tile[order], element[order]
    cost = cost[element_by_tile]
    out, a, n = [], 0, len(rows)
    while a < n:
        sel = element_by_tile >= a
        t, e, c = tile[sel], element_by_tile[sel], cost[sel]
        total = np.cumsum(c)
        group_start = np.r_[True, t[1:] != t[:-1]]
        in_tile = total - np.maximum.accumulate(np.where(group_start, total - c, 0))
        over = e[in_tile > LOOP_BUDGET]
        b = max(int(over.min()) if len(over) else n, a + 1)
        out.append((a, b))
        a = b
    return out


def _element_texels(rows):
    """field_add.comp's list entry texels of each element (n, 6, 4) and whether it flattens
    (capsules, planes and cubes with a size): element space scaled by 1 / radius, ellipsoids with
    their axis scaling folded in, around the texel at the centre of the element's box."""
    n = len(rows)
    kind, size = rows[:, 18].astype(int), rows[:, 19:22].astype(np.float64)
    columns = rows[:, 0:16].reshape(n, 4, 4)[:, :, :3].astype(np.float64)   # [element, column, xyz]
    ellipsoid = kind == field.ELLIPSOID
    columns[ellipsoid] /= np.where(size != 0, size, 1e-12)[ellipsoid, None, :]   # as field.shape
    flatten = field.flattening(kind, size)
    radius = np.sqrt(rows[:, 16].astype(np.float64))
    columns /= radius[:, None, None]
    centre = np.floor((rows[:, 22:25] + rows[:, 25:28]) * 0.5)                # texel (i, j, k)
    out = np.zeros((n, 6, 4), np.float32)
    out[:, 0:3, :3] = columns[:, 0:3]
    out[:, 3, :3] = np.einsum("ncx,nc->nx", columns[:, 0:3], centre) + columns[:, 3]
    out[:, 0, 3] = rows[:, 17]
    out[:, 1:4, 3] = centre
    out[:, 4] = rows[:, [23, 26, 24, 27]]
    out[:, 5, :3] = flatten / radius[:, None]
    return out, np.any(flatten != 0, axis=1)


def _float_texture(fmt, width, height, values):
    import gpu
    channels = {'RGBA32F': 4, 'RG32F': 2, 'R32F': 1}[fmt]
    data = np.zeros(width * height * channels, np.float32)
    values = np.asarray(values, np.float32).ravel()
    data[:len(values)] = values
    return gpu.types.GPUTexture((width, height), format=fmt, data=gpu.types.Buffer('FLOAT', data.size, data))


def _add_rows(baked, rows, fresh=False):
    """Add the rows' terms to the field (fresh: the field is all zero) with
    gpu_shaders/field_add.comp: balls and ellipsoids, then the elements that flatten, each in
    slices of the rows and batches within a slice."""
    if len(rows) == 0:
        return
    texels, flattens = _element_texels(rows)
    for name, group, entry in (("field_add", ~flattens, 4), ("field_add_flatten", flattens, 6)):
        if group.any():
            shader, group_rows, group_texels = gpu_shaders.get(name), rows[group], texels[group, :entry]
            for a, b in _slices(group_rows):
                fresh = _dispatch_slice(baked, shader, group_rows[a:b], group_texels[a:b], fresh)
    baked.element_adds += len(rows)


def _dispatch_slice(baked, shader, rows, texels, fresh):
    """One dispatch per batch: the per-tile lists of list entries (texels), tile by tile."""
    import gpu
    fi, fj, fk = baked.grid.shape
    tiles_k, tiles_j, tiles_c = -(-fk // TILE), -(-fj // TILE), -(-fi // CHUNK)
    element, tk, tj, tc = _tile_pairs(rows)
    tile = (tc * tiles_j + tj) * tiles_k + tk
    width = gpu_shaders.FIELD_LIST_WIDTH
    for a, b in _batches(rows, element, tile):
        p0, p1 = np.searchsorted(element, (a, b))
        order = np.argsort(tile[p0:p1], kind="stable")
        counts = np.bincount(tile[p0:p1], minlength=tiles_k * tiles_j * tiles_c)
        tile_tex = _float_texture('RG32F', tiles_k, tiles_j * tiles_c,
                                  np.column_stack([np.cumsum(counts) - counts, counts]))
        list_tex = _float_texture('RGBA32F', width * texels.shape[1], -(-(p1 - p0) // width),
                                  texels[element[p0:p1][order]])
        first = [int(x[p0:p1].min()) for x in (tk, tj, tc)]
        last = [int(x[p0:p1].max()) for x in (tk, tj, tc)]
        shader.bind()
        shader.image("field_img", baked.texture)
        shader.uniform_sampler("tile_tex", tile_tex)
        shader.uniform_sampler("list_tex", list_tex)
        shader.uniform_int("span", (first[0], first[1], int(rows[a:b, 27].max()), int(rows[a:b, 26].max())))
        shader.uniform_int("chunks", (first[2], tiles_j, fi, int(fresh)))
        gpu.compute.dispatch(shader, *(int(l - f + 1) for f, l in zip(first, last)))
        fresh = False
    return fresh


def _cell_texels(cell, axis, cell_size, scale, field_size, cell_count):
    """Field texels a macro cell's samples read along one axis (as field_cells_common.glsl);
    cell_size: the cell edge in voxels along i, j, k."""
    lo = int(np.floor((cell * cell_size[axis] + 0.5) * scale[axis] - 0.5))
    hi = int(np.ceil(((cell + 1) * cell_size[axis] + 0.5) * scale[axis] - 0.5))
    lo = 0 if cell == 0 else lo
    hi = field_size[axis] - 1 if cell >= cell_count[axis] - 1 else hi
    return max(lo, 0), min(hi, field_size[axis] - 1)


def _update_cells(baked, volume_shape, cell_size, cell_counts, texel_box=None):
    """Per macro cell min/max of the field, in two passes (gpu_shaders/field_planes.comp),
    for the cells that can read the texels in texel_box (lo, hi), or for all cells; cell_size:
    the cell edge in voxels, one for all axes or one per axis (i, j, k)."""
    import gpu
    cell_size = np.broadcast_to(np.asarray(cell_size, np.float64), 3)
    field_size = np.array(baked.grid.shape)
    cell_counts = np.array(cell_counts)
    scale = field_size / np.array(volume_shape, np.float64)
    if texel_box is None:
        c_lo, c_hi = np.zeros(3, int), cell_counts - 1
    else:
        # index positions of the texels, then the cells around them (one cell of margin)
        p_lo = (np.asarray(texel_box[0]) + 0.5) / scale - 0.5
        p_hi = (np.asarray(texel_box[1]) + 0.5) / scale - 0.5
        c_lo = np.clip(np.floor(p_lo / cell_size).astype(int) - 1, 0, cell_counts - 1)
        c_hi = np.clip(np.floor(p_hi / cell_size).astype(int) + 1, 0, cell_counts - 1)
    i_lo = _cell_texels(c_lo[0], 0, cell_size, scale, field_size, cell_counts)[0]
    i_hi = _cell_texels(c_hi[0], 0, cell_size, scale, field_size, cell_counts)[1]
    passes = (
        ("field_planes", (("field_img", baked.texture), ("planes_img", baked.planes)),
         (i_lo, c_lo[1], c_lo[2]), (i_hi, c_hi[1], c_hi[2])),
        ("field_cells", (("planes_img", baked.planes), ("cells_img", baked.cells)), tuple(c_lo), tuple(c_hi)))
    for name, images, first, last in passes:
        shader = gpu_shaders.get(name)
        shader.bind()
        for image_name, texture in images:
            shader.image(image_name, texture)
        shader.uniform_int("cell_count", (*map(int, cell_counts), 0))
        shader.uniform_int("field_size", (*map(int, field_size), 0))
        shader.uniform_float("cell_edge", (*map(float, cell_size), 0.0))
        shader.uniform_float("texels_per_voxel", (*map(float, scale), 0.0))
        shader.uniform_int("first", (*map(int, first), 0))
        shader.uniform_int("last", (*map(int, last), 0))
        extent = np.array(last) - np.array(first) + 1
        gpu.compute.dispatch(shader, *(_groups(e) for e in extent))


_mode = threading.local()     # the render thread's final renders and the viewport's draws may interleave


@contextmanager
def final_bakes():
    """Bakes in this block (on this thread) are exact: a fresh bake whenever the elements differ
    from those of a fresh bake (RenderEngine.render uses it; view_draw keeps incremental updates)."""
    previous = getattr(_mode, "final", False)
    _mode.final = True
    try:
        yield
    finally:
        _mode.final = previous


_forced_viewport_bakes = []


@contextmanager
def viewport_bakes():
    """Final renders in this block bake as the viewport does (incrementally): the way headless
    tests, which cannot draw a viewport, reach the incremental path."""
    _forced_viewport_bakes.append(True)
    try:
        yield
    finally:
        _forced_viewport_bakes.pop()


def baked_field(key, volume_shape, grid, rows, cell_size, cell_counts):
    """The field texture and its cell ranges for these element rows (FieldGrid.element_rows);
    needs a GPU context."""
    final = getattr(_mode, "final", False) and not _forced_viewport_bakes
    import gpu
    baked = _fields.get(key)
    if baked is None or baked.grid.shape != grid.shape:
        fi, fj, fk = grid.shape
        ci, cj, ck = cell_counts
        baked = _fields[key] = BakedField(
            grid, gpu.types.GPUTexture((fk, fj, fi), format='R32F'),
            gpu.types.GPUTexture((ck, cj, ci), format='RG32F'),
            gpu.types.GPUTexture((ck, cj, fi), format='RG32F'), np.zeros((0, 28), np.float32))
        baked.texture.clear(format='FLOAT', value=(0.0,))
        _update_cells(baked, volume_shape, cell_size, cell_counts)
    baked.grid = grid
    old = baked.rows
    if len(rows) == len(old) and np.array_equal(rows, old) and not (final and baked.increments):
        return baked
    common = _common_prefix(old, rows)
    removed, added = old[common:], rows[common:]
    if not final and len(removed) <= MAX_INCREMENTAL_REMOVALS and baked.increments < MAX_INCREMENTS:
        # strokes added (or the brush preview, always last, replaced): only their texels change
        undo = removed.copy()
        undo[:, 17] *= -1.0                         # subtract: add the same term with negated strength
        _add_rows(baked, np.concatenate([undo, added]))
        baked.increments += len(removed) + len(added)
        changed = np.concatenate([removed, added])
        baked.rows = rows
        _update_cells(baked, volume_shape, cell_size, cell_counts,
                      (changed[:, 22:25].min(axis=0), changed[:, 25:28].max(axis=0)))
        return baked
    else:
        baked.texture.clear(format='FLOAT', value=(0.0,))
        _add_rows(baked, rows, fresh=True)
        baked.full_bakes += 1
        baked.increments = 0
    baked.rows = rows
    _update_cells(baked, volume_shape, cell_size, cell_counts)
    return baked


def retain(keys):
    for key in [k for k in _fields if k not in keys]:
        del _fields[key]


def release():
    """Forget every baked field (render_engine.release_gpu_resources)."""
    _fields.clear()


def cached():
    return dict(_fields)
