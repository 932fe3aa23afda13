"""Labels with smooth boundaries, as the shaders read them (gpu_shaders/labels.glsl label_at,
gpu_shaders/modes/labels.glsl labels_pick): each label's indicator (1 on its voxels, 0 elsewhere)
interpolated trilinearly at the sample, instead of the label numbers (whose interpolation would
give a streak of the numbers between, 3 between 2 and 4) or the nearest voxel (a staircase).

- The labels as the inside region: the union of the shown labels, inside where its interpolated
  indicator exceeds 0.5 (the 0.5 isosurface of the mask, half-way between a set and a clear voxel).
- A label map drawn in its colours: of the 8 corner voxels around the sample, the shown labels'
  weights (the sum of the trilinear weights of the corners holding each): drawn where their sum
  (the union's indicator) exceeds 0.5, in the label of the largest weight (the first corner's among
  equals). Two labels meeting part where their weights are equal, each one's 0.5 isosurface where
  only the two are there; a label against nothing at its own 0.5 isosurface; three meeting leave no
  hole (a rule "largest weight > 0.5" would). bpy-free."""

import numpy as np

# The corners of a sample's cell in the shaders' order: c = 4 di + 2 dj + dk
CORNERS = np.array([(di, dj, dk) for di in (0, 1) for dj in (0, 1) for dk in (0, 1)])


def corners(shape, p):
    """(indices (m, 8, 3), weights (m, 8)) of the voxels around index positions p (m, 3), clamped to the
    box as sample_volume clamps: the trilinear footprint, a corner on the last voxel repeated."""
    n = np.array(shape)
    p = np.clip(np.asarray(p, np.float64), 0.0, n - 1)
    base = np.floor(p).astype(np.int64)
    frac = p - base
    index = np.minimum(base[:, None, :] + CORNERS[None], n - 1)
    weight = np.prod(np.where(CORNERS[None] == 1, frac[:, None, :], 1.0 - frac[:, None, :]), axis=-1)
    return index, weight


def indicator(mask, p):
    """The trilinearly interpolated indicator of a boolean mask at index positions p (m, 3)."""
    index, weight = corners(mask.shape, p)
    held = np.asarray(mask, bool)[index[..., 0], index[..., 1], index[..., 2]]
    return np.sum(weight * held, axis=-1)


def union_lookup(mask):
    """inside(p) of the labels as the inside region: the union's indicator > 0.5."""
    mask = np.asarray(mask, bool)
    return lambda p: indicator(mask, p) > 0.5


def pick(numbers, shown, p):
    """(label (m,), its weight (m,), the shown labels' total weight (m,)) at index positions p: numbers a
    uint8 label map, shown (256,) bool by label number (shown[0] False). Label 0 where no corner holds
    a shown label."""
    index, weight = corners(numbers.shape, p)
    held = numbers[index[..., 0], index[..., 1], index[..., 2]].astype(np.int64)       # (m, 8)
    visible = np.asarray(shown, bool)[held]
    w = weight * visible
    same = held[:, :, None] == held[:, None, :]                                         # corner c, c'
    label_weight = np.einsum("mcd,md->mc", same, w) * visible
    best = np.argmax(label_weight, axis=1)                  # the first corner of the largest weight
    rows = np.arange(len(held))
    total = np.sum(w, axis=1)
    label = np.where(visible.any(axis=1), held[rows, best], 0)
    return label, label_weight[rows, best], total


def label_indicator(numbers, label, p):
    """The interpolated indicator of label[m] (one label number a point) at index positions p (m, 3)."""
    index, weight = corners(numbers.shape, p)
    held = numbers[index[..., 0], index[..., 1], index[..., 2]]
    return np.sum(weight * (held == np.asarray(label)[:, None]), axis=-1)


def label_gradient(numbers, label, p, reach):
    """Central differences `reach` voxels either side of each point's label indicator, index space (the
    normal of its surface: the shaders' label_gradient)."""
    return np.stack([label_indicator(numbers, label, p + e) - label_indicator(numbers, label, p - e)
                     for e in reach * np.eye(3)], -1)
