"""The baked envelope field on the GPU: incremental on new elements, full rebake otherwise.

A volume's field lives in texel space of its box; elements are compared as
texel-space rows (FieldGrid.element_rows), so moving the volume and its
envelope together does not rebake, and painting one more element adds only
that element's term over the texels it reaches.
"""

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


def _add_rows(baked, rows):
    import gpu
    shader = gpu_shaders.get("field_add")
    shader.bind()
    shader.image("field_img", baked.texture)
    for row in rows:
        lo, hi = row[22:25].astype(int), row[25:28].astype(int)
        shader.uniform_float("texel_to_local", row[0:16].tolist())    # column-major
        shader.uniform_float("params", (float(row[16]), float(row[17]), float(row[18]), 0.0))
        shader.uniform_float("size", (float(row[19]), float(row[20]), float(row[21]), 0.0))
        shader.uniform_int("box_lo", (int(lo[0]), int(lo[1]), int(lo[2]), 0))
        shader.uniform_int("box_hi", (int(hi[0]), int(hi[1]), int(hi[2]), 0))
        extent = hi - lo + 1
        gpu.compute.dispatch(shader, _groups(extent[0]), _groups(extent[1]), _groups(extent[2]))
    baked.element_adds += len(rows)


def _cell_texels(cell, axis, cell_size, scale, field_size, cell_count):
    """Field texels a macro cell's samples read along one axis (as field_cells_common.glsl)."""
    lo = int(np.floor((cell * cell_size + 0.5) * scale[axis] - 0.5))
    hi = int(np.ceil(((cell + 1) * cell_size + 0.5) * scale[axis] - 0.5))
    lo = 0 if cell == 0 else lo
    hi = field_size[axis] - 1 if cell >= cell_count[axis] - 1 else hi
    return max(lo, 0), min(hi, field_size[axis] - 1)


def _update_cells(baked, volume_shape, cell_size, cell_counts, texel_box=None):
    """Per macro cell min/max of the field, in two passes (gpu_shaders/field_planes.comp),
    for the cells that can read the texels in texel_box (lo, hi), or for all cells."""
    import gpu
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
        shader.uniform_float("cell_edge", (float(cell_size), 0.0, 0.0, 0.0))
        shader.uniform_float("texels_per_voxel", (*map(float, scale), 0.0))
        shader.uniform_int("first", (*map(int, first), 0))
        shader.uniform_int("last", (*map(int, last), 0))
        extent = np.array(last) - np.array(first) + 1
        gpu.compute.dispatch(shader, *(_groups(e) for e in extent))


def baked_field(key, volume_shape, grid, rows, cell_size, cell_counts):
    """The field texture and its cell ranges for these element rows (FieldGrid.element_rows);
    needs a GPU context."""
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
    if len(rows) == len(old) and np.array_equal(rows, old):
        return baked
    common = _common_prefix(old, rows)
    removed, added = old[common:], rows[common:]
    if len(removed) <= MAX_INCREMENTAL_REMOVALS and baked.increments < MAX_INCREMENTS:
        # strokes added (or the brush preview, always last, replaced): only their texels change
        if len(removed):
            undo = removed.copy()
            undo[:, 17] *= -1.0                     # subtract: add the same term with negated strength
            _add_rows(baked, undo)
        _add_rows(baked, added)
        baked.increments += len(removed) + len(added)
        changed = np.concatenate([removed, added])
        baked.rows = rows
        _update_cells(baked, volume_shape, cell_size, cell_counts,
                      (changed[:, 22:25].min(axis=0), changed[:, 25:28].max(axis=0)))
        return baked
    else:
        baked.texture.clear(format='FLOAT', value=(0.0,))
        _add_rows(baked, rows)
        baked.full_bakes += 1
        baked.increments = 0
    baked.rows = rows
    _update_cells(baked, volume_shape, cell_size, cell_counts)
    return baked


def retain(keys):
    for key in [k for k in _fields if k not in keys]:
        del _fields[key]


def cached():
    return dict(_fields)
