"""The envelope's inside region on a volume's voxels: Blender's metaball field
(envelope/field.py) evaluated at each voxel centre, inside where it exceeds the threshold.

Only the voxels some positive element can reach are evaluated (the threshold is positive, so
nothing else can be inside): `inside_mask` evaluates every voxel of that box, each element only
inside its own reach, slab by slab; `restrict` evaluates only given candidate voxels (those in a
grow's value range), which is what a grow needs and far fewer."""

import numpy as np

from ..envelope import field

SLAB_POINTS = 1 << 21      # voxel centres per field evaluation (about 50 MB of float64 temporaries)


def _index_boxes(elements, index_to_world, shape):
    """Each element's inclusive voxel index box (field.grid_boxes), None for one that misses the volume."""
    lo, hi = field.grid_boxes(elements, np.linalg.inv(np.asarray(index_to_world, np.float64)), shape)
    return [(lo[i], hi[i]) if np.all(lo[i] <= hi[i]) else None for i in range(len(elements))]


def reach_box(elements, index_to_world, shape):
    """Inclusive index box (lo, hi) of the voxels positive elements reach; None when none."""
    boxes = [b for b, s in zip(_index_boxes(elements, index_to_world, shape), elements.strength)
             if b is not None and s > 0]
    if not boxes:
        return None
    return (tuple(int(x) for x in np.min([b[0] for b in boxes], axis=0)),
            tuple(int(x) for x in np.max([b[1] for b in boxes], axis=0)))


def restrict(elements, threshold, index_to_world, candidate, box_lo, progress=None):
    """candidate (bool, over the box starting at index box_lo) and-ed, in place, with the
    envelope's inside: the field is evaluated at the candidate voxels only."""
    index_to_world = np.asarray(index_to_world, np.float64)
    flat = np.flatnonzero(candidate)
    for start in range(0, len(flat), SLAB_POINTS):
        chunk = flat[start:start + SLAB_POINTS]
        idx = np.stack(np.unravel_index(chunk, candidate.shape), axis=1).astype(np.float64) + box_lo
        world = idx @ index_to_world[:3, :3].T + index_to_world[:3, 3]
        candidate.reshape(-1)[chunk] = field.field(elements, world) > threshold
        if progress is not None:
            progress(min(1.0, (start + len(chunk)) / len(flat)))
    return candidate


def inside_mask(elements, threshold, index_to_world, shape, progress=None):
    """(box_lo, box_hi, inside) with inside a bool array over the inclusive index box that holds
    every voxel where the field exceeds threshold; None when no voxel can be inside."""
    index_to_world = np.asarray(index_to_world, np.float64)
    boxes = _index_boxes(elements, index_to_world, shape)
    positive = [b for b, s in zip(boxes, elements.strength) if b is not None and s > 0]
    if not positive or threshold <= 0:
        return None
    box_lo = np.min([b[0] for b in positive], axis=0)
    box_hi = np.max([b[1] for b in positive], axis=0)
    total = np.zeros(tuple(box_hi - box_lo + 1), np.float32)
    for n, box in enumerate(boxes):
        if box is None:
            continue
        lo = np.maximum(box[0], box_lo)
        hi = np.minimum(box[1], box_hi)
        if np.any(lo > hi):
            continue
        plane = (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1)
        step = max(1, SLAB_POINTS // plane)
        for i0 in range(lo[0], hi[0] + 1, step):
            i1 = min(hi[0], i0 + step - 1)
            axes = [np.arange(i0, i1 + 1), np.arange(lo[1], hi[1] + 1), np.arange(lo[2], hi[2] + 1)]
            idx = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float64)
            world = idx @ index_to_world[:3, :3].T + index_to_world[:3, 3]
            values = field.element_field(elements, n, world).reshape(tuple(len(a) for a in axes))
            total[i0 - box_lo[0]:i1 - box_lo[0] + 1, lo[1] - box_lo[1]:hi[1] - box_lo[1] + 1,
                  lo[2] - box_lo[2]:hi[2] - box_lo[2] + 1] += values
        if progress is not None:
            progress((n + 1) / len(elements))
    return tuple(int(x) for x in box_lo), tuple(int(x) for x in box_hi), total > threshold
