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
