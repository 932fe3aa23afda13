"""Macro-cell min/max grid for empty-space skipping (bpy-free).

Cell c along an axis of edge B (voxels) covers sample positions p in [c B, (c + 1) B) of the
clamped index space; a trilinear sample there reads voxels c B .. (c + 1) B, so each cell's
min/max includes the first voxel plane of the next cell (a one-voxel apron). A cell whose
[min, max] misses a style's visible range can only produce invisible samples under that style,
which makes skipping it exact. The edge may differ per axis (cell_edges): the argument holds
along each axis on its own.
"""

import numpy as np

CELL_SIZE = 8       # voxels along the axis of the smallest voxel edge


def cell_edges(voxel_size, base=CELL_SIZE):
    """Cell edge in voxels along i, j, k, about the same physical extent on every axis: base
    voxels along the smallest voxel edge, and along an axis of edge e the power of two nearest
    (in ratio) to base * smallest / e, at least 1. The march steps by the smallest edge, so a
    cell spans about base steps along every axis (with one edge for all axes, a CT of
    0.63 x 0.63 x 5 mm voxels has cells 8 x 8 x 64 steps long, and almost every cell around the
    ribs holds some bone). Powers of two keep the shader's position / edge exact in float (as a
    division or as a product with the reciprocal), so every position lands in the cell whose
    voxel window macro.py reduced, on cell boundaries too."""
    size = np.asarray(voxel_size, dtype=np.float64)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0.0):
        return (base, base, base)
    return tuple(int(min(base, 2.0 ** max(0, round(np.log2(base * size.min() / edge))))) for edge in size)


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
    """(cells_i, cells_j, cells_k, 2) float32 array of per-cell [min, max], computed slab by slab;
    size is the cell edge in voxels, one for all axes or one per axis (i, j, k)."""
    size_i, size_j, size_k = (int(s) for s in np.broadcast_to(size, 3))
    ni = values.shape[0]
    cells_i = -(-max(ni - 1, 1) // size_i)
    out = None
    for c in range(cells_i):
        slab = values[c * size_i: min(c * size_i + size_i, ni - 1) + 1]
        lo, hi = slab.min(axis=0), slab.max(axis=0)
        for axis, axis_size in ((0, size_j), (1, size_k)):
            lo = _reduce_axis(lo, axis, axis_size, np.min)
            hi = _reduce_axis(hi, axis, axis_size, np.max)
        if out is None:
            out = np.empty((cells_i,) + lo.shape + (2,), np.float32)
        out[c, ..., 0], out[c, ..., 1] = lo, hi
    return out


REACH_CAP = 16      # the longest jump, in cells from the ray's cell (empty_reach's dilations)


def visible_cells(cells, intervals, widen=False):
    """Cells whose [min, max] meets one of the visible intervals (low, high) of the styles.
    widen: each bound a millionth (relative) further out, so that no cell the shader's float32
    test could count as visible is missed (empty_reach's mask may grow, never shrink)."""
    mask = np.zeros(cells.shape[:3], bool)
    for low, high in intervals:
        if widen:
            low = low - 1e-6 * abs(low) - 1e-30 if np.isfinite(low) else low
            high = high + 1e-6 * abs(high) + 1e-30 if np.isfinite(high) else high
        mask |= (cells[..., 1] >= low) & (cells[..., 0] <= high)
    return mask


def empty_reach(visible, cap=REACH_CAP):
    """Per cell the largest r <= cap such that no visible cell lies within r cells of it along
    every axis (Chebyshev distance to the nearest visible cell, less one; 0 for a visible cell),
    as float32. A ray in a cell of reach r may jump to where it leaves the (2 r + 1)^3 block of
    cells around it: the samples there are in cells no style sees, which the march would skip
    one cell at a time; the block is cut at the grid's faces, where the outermost cells reach
    to the box faces."""
    reach = np.full(visible.shape, cap, np.float32)
    covered = visible.copy()            # cells within d cells of a visible one, after d dilations
    reach[covered] = 0.0
    for d in range(1, cap + 1):
        if covered.all():
            break
        grown = covered.copy()
        for axis in range(3):           # one cell along every axis: the 3^3 block (Chebyshev 1)
            step = grown.copy()
            lead = [slice(None)] * 3
            tail = [slice(None)] * 3
            lead[axis], tail[axis] = slice(1, None), slice(None, -1)
            step[tuple(lead)] |= grown[tuple(tail)]
            step[tuple(tail)] |= grown[tuple(lead)]
            grown = step
        reach[grown & ~covered] = d - 1
        covered = grown
    return reach
