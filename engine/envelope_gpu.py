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


def _update_cells(baked, volume_shape, cell_size, cell_counts):
    """Per macro cell min/max of the field, in two passes (gpu_shaders/field_planes.comp)."""
    import gpu
    scale = np.array(baked.grid.shape, np.float64) / np.array(volume_shape, np.float64)
    for name, images, groups in (
            ("field_planes", (("field_img", baked.texture), ("planes_img", baked.planes)),
             (baked.grid.shape[0], cell_counts[1], cell_counts[2])),
            ("field_cells", (("planes_img", baked.planes), ("cells_img", baked.cells)), cell_counts)):
        shader = gpu_shaders.get(name)
        shader.bind()
        for image_name, texture in images:
            shader.image(image_name, texture)
        shader.uniform_int("cell_count", (*map(int, cell_counts), 0))
        shader.uniform_int("field_size", (*map(int, baked.grid.shape), 0))
        shader.uniform_float("cell_edge", (float(cell_size), 0.0, 0.0, 0.0))
        shader.uniform_float("texels_per_voxel", (*map(float, scale), 0.0))
        gpu.compute.dispatch(shader, *(_groups(g) for g in groups))


def baked_field(key, volume_shape, index_to_world, elements, resolution, cell_size, cell_counts):
    """The field texture and its cell ranges for these elements; needs a GPU context."""
    import gpu
    grid = field.FieldGrid(volume_shape, index_to_world, resolution)
    rows = grid.element_rows(elements)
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
