"""Meshes as an occupancy of a grid: which texels a mesh's surface passes through, and how opaque it is
there (bpy-free). The illumination volume adds it to its medium so that the scene's meshes cast
shadows and occlusion onto the volume (engine/illumination.py, reference/illumination.py).

A surface, not a solid: every texel the triangles pass through holds their opacity (the largest where
several meet), so open meshes (a plane) block light as closed ones do, and a closed mesh's inside is
shadowed by its shell. The triangles are sampled on a barycentric lattice at most half a texel apart
along each edge, so no texel a triangle crosses is skipped by more than the lattice's reach (a texel
it only grazes at a corner may be missed: shadows are a texel blurry anyway).
"""

import numpy as np

SPACING = 0.5          # the lattice's largest step along a triangle's edge, texels


def _clip_polygon(points, lo, hi):
    """The convex polygon (k, 3) clipped to the box [lo, hi] (Sutherland-Hodgman), possibly empty."""
    for axis in range(3):
        for bound, keep in ((lo[axis], 1.0), (hi[axis], -1.0)):
            if not len(points):
                return points
            out = []
            for a, b in zip(points, np.roll(points, -1, axis=0)):
                da, db = keep * (a[axis] - bound), keep * (b[axis] - bound)
                if da >= 0:
                    out.append(a)
                if da * db < 0:
                    out.append(a + da / (da - db) * (b - a))
            points = np.array(out).reshape(-1, 3)
    return points


def _within_grid(q, grid):
    """q (t, 3, 3) texel-space triangles cut to the grid's box: those wholly outside dropped, those much
    larger than the grid (a floor under the scan) clipped to it and fanned into triangles, so that the
    lattice stays as fine as the grid needs whatever the triangles' size."""
    lo, hi = np.full(3, -0.5), np.asarray(grid, np.float64) - 0.5
    q = q[np.all(np.isfinite(q), axis=(1, 2))]
    q = q[np.all((q.max(axis=1) >= lo) & (q.min(axis=1) <= hi), axis=1)]
    big = np.any((q.max(axis=1) - q.min(axis=1)) > 2.0 * (hi - lo), axis=1)
    pieces = [q[~big]]
    for tri in q[big]:
        polygon = _clip_polygon(tri, lo, hi)
        if len(polygon) >= 3:
            pieces.append(np.stack([np.repeat(polygon[:1], len(polygon) - 2, axis=0), polygon[1:-1], polygon[2:]], 1))
    return np.concatenate(pieces)


def surface_texels(corners, world_to_texel, grid):
    """(texel indices (m, 3) int64, which triangle each came from (m,)) of the texels the triangles
    (corners (t, 3, 3), world) pass through, within grid (texel q's centre at q); the triangles are
    those of _within_grid (the owners index them)."""
    corners = np.asarray(corners, np.float64).reshape(-1, 3, 3)
    corners = corners[np.all(np.isfinite(corners), axis=(1, 2))]     # a broken vertex drops its triangle
    m = np.asarray(world_to_texel, np.float64)
    q = _within_grid(corners @ m[:3, :3].T + m[:3, 3], grid)   # texel space
    if not len(q):
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    edges = np.linalg.norm(q[:, [1, 2, 0]] - q, axis=-1).max(axis=-1)
    steps = np.maximum(1, np.ceil(edges / SPACING)).astype(np.int64)
    found, owners = [], []
    for n in np.unique(steps):
        pick = np.flatnonzero(steps == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u, v = i[keep] / n, j[keep] / n                         # the lattice of barycentric (u, v)
        a, b, c = q[pick, 0], q[pick, 1], q[pick, 2]
        points = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
        texels = np.floor(points + 0.5).astype(np.int64).reshape(-1, 3)
        inside = np.all((texels >= 0) & (texels < np.asarray(grid)), axis=1)
        found.append(texels[inside])
        owners.append(np.repeat(pick, len(u))[inside])
    return np.concatenate(found), np.concatenate(owners)


def occupancy(meshes, world_to_texel, grid):
    """float32 grid: the largest opacity of the meshes' surfaces in each texel (0 where none passes).
    meshes: (corners (t, 3, 3) world, opacity) pairs."""
    out = np.zeros(tuple(grid), np.float32)
    for corners, opacity in meshes:
        texels, _ = surface_texels(corners, world_to_texel, grid)
        if len(texels):
            at = (texels[:, 0], texels[:, 1], texels[:, 2])
            out[at] = np.maximum(out[at], np.float32(opacity))
    return out


def cell_maxima(texels, dims, cell_edges, cell_counts):
    """(cells) float32: the largest value of a grid over the texels nearest the sample positions of each
    macro cell (volume/macro.py: cell c along an axis holds the clamped positions [c B, (c + 1) B), the
    outer cells reach to the box faces), where texel q of the grid's m along an axis of n voxels is
    nearest to the positions p with floor((p + 0.5) m / n) = q (the path tracer's lookup). For a
    majorant of a grid's medium cell by cell."""
    out = np.asarray(texels, np.float32)
    for axis in range(3):
        m, n, edge, count = out.shape[axis], float(dims[axis]), int(cell_edges[axis]), int(cell_counts[axis])
        first = np.clip(np.floor((np.arange(count) * edge + 0.5) * m / n), 0, m - 1).astype(np.int64)
        last = np.clip(np.floor(((np.arange(count) + 1) * edge + 0.5) * m / n), 0, m - 1).astype(np.int64)
        first[0], last[-1] = 0, m - 1
        moved = np.moveaxis(out, axis, 0)
        out = np.moveaxis(np.stack([moved[a:b + 1].max(axis=0) for a, b in zip(first, last)]), 0, axis)
    return np.ascontiguousarray(out, np.float32)
