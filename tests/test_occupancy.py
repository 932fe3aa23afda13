"""Meshes as an occupancy of a grid (volume/occupancy.py): the texels a surface passes through."""

import numpy as np

from mida_paint.volume import occupancy

GRID = (16, 14, 12)


def test_a_square_marks_the_texels_of_its_plane_and_no_others():
    """Two triangles making the square x, y in [2.6, 9.4] at z 5.2 (texel space, texel q's centre at q):
    exactly the texels (3..9, 3..9, 5) hold it."""
    a, b, c, d = (2.6, 2.6, 5.2), (9.4, 2.6, 5.2), (9.4, 9.4, 5.2), (2.6, 9.4, 5.2)
    grid = occupancy.occupancy([(np.array([[a, b, c], [a, c, d]]), 0.7)], np.eye(4), GRID)
    truth = np.zeros(GRID, np.float32)
    truth[3:10, 3:10, 5] = 0.7
    assert np.array_equal(grid, truth)


def test_a_tilted_triangle_marks_each_texel_it_crosses_and_only_near_it():
    """Every texel whose centre lies within 0.2 texels of the triangle's interior is marked, and every
    marked texel's centre lies within half a texel diagonal of the triangle's plane; a second, fainter
    mesh over it keeps the larger opacity; a world transform is followed."""
    rng = np.random.default_rng(5)
    world_to_texel = np.diag([10.0, 10.0, 10.0, 1.0])
    world_to_texel[:3, 3] = (1.0, 0.5, 2.0)
    for _ in range(20):
        tri = rng.uniform((1.0, 1.0, 1.0), np.array(GRID) - 2.0, (3, 3))       # texel space
        world = (tri - world_to_texel[:3, 3]) / 10.0
        grid = occupancy.occupancy([(world[None], 1.0), (world[None], 0.3)], world_to_texel, GRID)
        marked = np.argwhere(grid > 0)
        assert len(marked) and np.all(grid[grid > 0] == 1.0)
        normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        normal /= np.linalg.norm(normal)
        assert np.all(np.abs((marked - tri[0]) @ normal) <= np.sqrt(3) / 2 + 1e-9)
        centres = np.argwhere(np.ones(GRID, bool)).astype(np.float64)
        near = np.abs((centres - tri[0]) @ normal) < 0.2
        # barycentric coordinates of the centres projected onto the plane, inside with a margin
        e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
        rel = centres - tri[0]
        m = np.array([[e1 @ e1, e1 @ e2], [e1 @ e2, e2 @ e2]])
        uv = np.linalg.solve(m, np.stack([rel @ e1, rel @ e2]))
        within = near & (uv[0] > 0.05) & (uv[1] > 0.05) & (uv.sum(0) < 0.95)
        hit = centres[within].astype(int)
        assert np.all(grid[hit[:, 0], hit[:, 1], hit[:, 2]] == 1.0)


def test_no_mesh_and_a_mesh_outside_the_grid_mark_nothing():
    assert not occupancy.occupancy([], np.eye(4), GRID).any()
    far = np.array([[[40.0, 40.0, 40.0], [50.0, 40.0, 40.0], [40.0, 50.0, 40.0]]])
    assert not occupancy.occupancy([(far, 1.0)], np.eye(4), GRID).any()


def test_cell_maxima_hold_the_largest_texel_any_position_of_the_cell_reads():
    """Each macro cell's maximum (the path tracer's mesh majorant) bounds the grid at the texel nearest
    every position of the cell, floor((p + 0.5) m / n), the outer cells reaching to the box faces; and
    it is that of some such texel (no looser than the cell's own texels)."""
    rng = np.random.default_rng(2)
    dims, edges = np.array([37, 20, 29]), np.array([8, 4, 8])
    counts = -(-dims // edges)
    texels = (rng.random((13, 9, 11)) ** 8).astype(np.float32)
    maxima = occupancy.cell_maxima(texels, dims, edges, counts)
    assert maxima.shape == tuple(counts)
    m = np.array(texels.shape)
    p = rng.uniform(-0.5, dims - 0.5, (20000, 3))
    cell = np.minimum(np.clip(p, 0, dims - 1) // edges, counts - 1).astype(int)
    q = np.clip(np.floor((p + 0.5) * m / dims), 0, m - 1).astype(int)
    read = texels[q[:, 0], q[:, 1], q[:, 2]]
    assert np.all(read <= maxima[cell[:, 0], cell[:, 1], cell[:, 2]])
    # and no looser: along each axis the texels a cell's positions read, found on a fine line of them
    reach = []
    for axis in range(3):
        line = np.arange(-0.5, dims[axis] - 0.5, 1e-3)
        c = np.minimum(np.clip(line, 0, dims[axis] - 1) // edges[axis], counts[axis] - 1).astype(int)
        t = np.clip(np.floor((line + 0.5) * m[axis] / dims[axis]), 0, m[axis] - 1).astype(int)
        reach.append([np.unique(t[c == k]) for k in range(counts[axis])])
    for c in np.ndindex(*counts):
        block = texels[np.ix_(reach[0][c[0]], reach[1][c[1]], reach[2][c[2]])]
        assert maxima[c] == block.max(), c


def test_a_floor_far_larger_than_the_grid_and_broken_corners_cost_what_the_grid_does():
    """A ground plane a thousand grids across through the grid marks exactly its plane's texels (its
    triangles are clipped to the grid before the lattice, not sampled over their whole size); corners
    that are not finite are dropped."""
    big = 16000.0
    a, b, c, d = (-big, -big, 4.3), (big, -big, 4.3), (big, big, 4.3), (-big, big, 4.3)
    grid = occupancy.occupancy([(np.array([[a, b, c], [a, c, d]]), 1.0)], np.eye(4), GRID)
    truth = np.zeros(GRID, np.float32)
    truth[:, :, 4] = 1.0
    assert np.array_equal(grid, truth)
    broken = np.array([[[np.nan, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 1.0, 1.0]],
                       [[np.inf, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 1.0, 1.0]]])
    assert not occupancy.occupancy([(broken, 1.0)], np.eye(4), GRID).any()
