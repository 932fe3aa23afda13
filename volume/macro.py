"""Macro-cell min/max grid for empty-space skipping (bpy-free).

Cell c along an axis covers sample positions p in [c B, (c + 1) B) of the
clamped index space; a trilinear sample there reads voxels c B .. (c + 1) B,
so each cell's min/max includes the first voxel plane of the next cell (a
one-voxel apron). A cell whose [min, max] misses a style's visible range can
only produce invisible samples under that style, which makes skipping it exact.
"""

import numpy as np

CELL_SIZE = 8


def _reduce_axis(values, axis, size, op):
    """op over windows [c size, c size + size] (inclusive) along axis, for each cell c."""
    n = values.shape[axis]
    cells = -(-max(n - 1, 1) // size)
    # pad with edge values to cells * size + 1 planes
    pad = cells * size + 1 - n
    if pad > 0:
        edge = np.take(values, [-1], axis=axis)
        values = np.concatenate([values] + [edge] * pad, axis=axis)
    body = np.take(values, np.arange(cells * size), axis=axis)
    shape = list(body.shape)
    shape[axis:axis + 1] = [cells, size]
    reduced = op(body.reshape(shape), axis=axis + 1)
    apron = np.take(values, np.arange(1, cells + 1) * size, axis=axis)
    return op(np.stack([reduced, apron]), axis=0)


def min_max_cells(values, size=CELL_SIZE):
    """(cells_i, cells_j, cells_k, 2) float32 array of per-cell [min, max], computed slab by slab."""
    ni = values.shape[0]
    cells_i = -(-max(ni - 1, 1) // size)
    out = None
    for c in range(cells_i):
        slab = values[c * size: min(c * size + size, ni - 1) + 1]
        lo, hi = slab.min(axis=0), slab.max(axis=0)
        for axis in (0, 1):
            lo = _reduce_axis(lo, axis, size, np.min)
            hi = _reduce_axis(hi, axis, size, np.max)
        if out is None:
            out = np.empty((cells_i,) + lo.shape + (2,), np.float32)
        out[c, ..., 0], out[c, ..., 1] = lo, hi
    return out
