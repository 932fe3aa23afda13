"""A label's surface as a triangle mesh in the volume's object space (openvdb's volumeToMesh,
`FloatGrid.convertToPolygons`, from Blender's bundled openvdb module, passed in), volume-preserving
Taubin smoothing, and the closed-mesh measures the tests check it with.

Two surfaces of a label:
- 'DATA': the isosurface of the data at the range's low value, cut to the label: voxels outside
  the label whose value is at or above low are mirrored below it (2 low - v), so the surface
  passes half-way between them and the label's voxels (where the envelope or connectivity, not
  the value, ends the region) and keeps the data's sub-voxel position everywhere else.
- 'MASK': the 0.5 isosurface of the 0/1 mask: voxel steps, smoothed with Taubin's filter.
"""

import numpy as np

SOURCES = ("DATA", "MASK")
MARGIN = 2          # voxels around the label's box, so the surface is closed


def _padded_box(mask_box_lo, mask_box_hi):
    lo = np.asarray(mask_box_lo, int) - MARGIN
    hi = np.asarray(mask_box_hi, int) + MARGIN
    return lo, hi


def _take(array, lo, hi, fill):
    """array[lo:hi+1] (inclusive, any bounds) with `fill` where the box leaves the array."""
    out = np.full(tuple(hi - lo + 1), fill, array.dtype)
    src_lo = np.maximum(lo, 0)
    src_hi = np.minimum(hi, np.array(array.shape) - 1)
    if np.all(src_lo <= src_hi):
        dst = tuple(slice(int(a - l), int(b - l) + 1) for a, b, l in zip(src_lo, src_hi, lo))
        src = tuple(slice(int(a), int(b) + 1) for a, b in zip(src_lo, src_hi))
        out[dst] = array[src]
    return out


def surface_field(mask, box_lo, box_hi, values=None, low=None, source="DATA"):
    """(scalar block, its index origin, isovalue): the field whose isosurface is the label's."""
    lo, hi = _padded_box(box_lo, box_hi)
    label = _take(mask, lo, hi, False)
    if source == "MASK":
        return label.astype(np.float32), lo, 0.5
    if source != "DATA":
        raise ValueError(f"source must be one of {SOURCES}")
    block = _take(np.asarray(values, np.float32), lo, hi, np.float32(low) - 1.0)
    above = (block >= low) & ~label
    block[above] = 2.0 * np.float32(low) - block[above]
    # a value exactly at low outside the label mirrors onto low: push it just below
    block[above & (block >= low)] = np.nextafter(np.float32(low), np.float32(-np.inf))
    return block, lo, float(low)


def extract(openvdb, mask, box_lo, box_hi, index_to_object, values=None, low=None, source="DATA"):
    """(vertices (n, 3) float64 in object space, triangles (m, 3) int64), outward facing."""
    block, origin, iso = surface_field(mask, box_lo, box_hi, values, low, source)
    background = float(block.min()) if source == "DATA" else 0.0
    grid = openvdb.FloatGrid(background)
    grid.copyFromArray(np.ascontiguousarray(block), ijk=tuple(int(x) for x in origin), tolerance=0.0)
    grid.transform = openvdb.createLinearTransform(np.asarray(index_to_object, float).T.tolist())
    points, triangles, quads = grid.convertToPolygons(isovalue=iso, adaptivity=0.0)
    del grid
    points = np.asarray(points, np.float64)
    tris = np.concatenate([np.asarray(triangles, np.int64).reshape(-1, 3),
                           np.asarray(quads, np.int64)[:, [0, 1, 2]],
                           np.asarray(quads, np.int64)[:, [0, 2, 3]]])
    # volumeToMesh orients faces for level sets (inside below the isovalue); ours is above
    if len(tris) and enclosed_volume(points, tris) < 0:
        tris = tris[:, ::-1].copy()
    return points, tris


def taubin_smooth(vertices, triangles, iterations=10, lam=0.5, mu=-0.53):
    """Taubin's lambda|mu smoothing (uniform Laplacian): removes voxel steps without the
    shrinking of plain Laplacian smoothing."""
    v = np.asarray(vertices, np.float64).copy()
    if iterations <= 0 or len(triangles) == 0:
        return v
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    n = len(v)
    degree = np.bincount(edges[:, 0], minlength=n).astype(np.float64)
    degree[degree == 0] = 1.0
    for _ in range(int(iterations)):
        for factor in (lam, mu):
            mean = np.stack([np.bincount(edges[:, 0], weights=v[edges[:, 1], d], minlength=n)
                             for d in range(3)], axis=1) / degree[:, None]
            v += factor * (mean - v)
    return v


def area(vertices, triangles):
    p = np.asarray(vertices, np.float64)[triangles]
    return float(np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum() / 2)


def enclosed_volume(vertices, triangles):
    """Signed volume of a closed mesh (positive when its faces point outwards)."""
    p = np.asarray(vertices, np.float64)[triangles]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6)
