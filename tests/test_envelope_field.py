"""Blender's metaball field in numpy against Blender's own metaball tessellation and closed forms."""

import math

import numpy as np
import pytest

from mida_paint.envelope import field


def single(kind=field.BALL, radius=1.0, stiffness=2.0, size=(1, 1, 1), negative=False, co=(0, 0, 0),
           rotation=(1, 0, 0, 0), matrix=np.eye(4)):
    return field.make_elements(matrix, [co], [rotation], [radius], [stiffness], [kind], [size], [negative])


def test_isolated_ball_surface_radius_closed_form():
    els = single(radius=1.5, stiffness=2.0)
    threshold = 0.6
    r_surface = 1.5 * math.sqrt(1 - (threshold / 2.0) ** (1 / 3))
    inside = field.field(els, [[r_surface * 0.999, 0, 0]])[0]
    outside = field.field(els, [[0, r_surface * 1.001, 0]])[0]
    assert inside > threshold > outside
    assert field.field(els, [[0, 0, 0]])[0] == pytest.approx(2.0)
    assert field.field(els, [[0, 0, 1.6]])[0] == 0.0


def test_stiffness_clamp_negative_and_hidden():
    a = field.make_elements(np.eye(4), [(0, 0, 0), (0, 0, 0), (5, 0, 0)], [(1, 0, 0, 0)] * 3, [1, 1, 1],
                            [25.0, 2.0, 2.0], [0, 0, 0], [(1, 1, 1)] * 3, [False, True, False],
                            hidden=[False, False, True])
    assert len(a) == 2
    assert field.field(a, [[0, 0, 0]])[0] == pytest.approx(10.0 - 2.0)
    zero = single(radius=0.0)
    assert len(zero) == 0


def test_shapes_flatten_and_scale():
    cap = single(kind=field.CAPSULE, size=(2.0, 1, 1))
    assert field.field(cap, [[1.9, 0, 0]])[0] == pytest.approx(2.0)     # on the core segment
    assert field.field(cap, [[0, 0.99, 0]])[0] > 0 and field.field(cap, [[0, 1.01, 0]])[0] == 0
    ell = single(kind=field.ELLIPSOID, size=(3.0, 1.0, 0.5))
    assert field.field(ell, [[2.9, 0, 0]])[0] > 0 and field.field(ell, [[0, 0, 0.51]])[0] == 0
    cube = single(kind=field.CUBE, size=(1.0, 2.0, 3.0))
    assert field.field(cube, [[0.9, 1.9, 2.9]])[0] == pytest.approx(2.0)


def test_rotation_and_object_matrix():
    # quarter turn about z: the capsule's x axis points along world y; then the object is moved
    q = (math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4))
    m = np.eye(4)
    m[:3, 3] = (10, 0, 0)
    cap = single(kind=field.CAPSULE, size=(2.0, 1, 1), rotation=q, matrix=m)
    assert field.field(cap, [[10, 1.9, 0]])[0] == pytest.approx(2.0)
    assert field.field(cap, [[11.9, 0, 0]])[0] == 0.0


def test_bake_equals_direct_evaluation_and_bounds_are_tight_enough():
    rng = np.random.default_rng(0)
    n = 12
    els = field.make_elements(np.eye(4), rng.random((n, 3)) * 4, rng.normal(size=(n, 4)), rng.random(n) + 0.3,
                              rng.random(n) * 3 + 0.5, rng.choice([0, 4, 5, 6, 7], n), rng.random((n, 3)) + 0.2,
                              rng.random(n) < 0.3)
    index_to_world = np.diag([0.25, 0.25, 0.4, 1.0])
    grid = field.FieldGrid((20, 18, 12), index_to_world, resolution=16)
    baked = grid.bake(els)
    direct = field.field(els, grid.world_points((0, 0, 0), np.array(grid.shape) - 1)).reshape(grid.shape)
    assert np.abs(direct).max() > 1.0
    assert np.allclose(baked, direct, atol=1e-5)


def test_numpy_field_matches_blenders_tessellation(addon):
    """Vertices of Blender's polygonised metaball lie on our field's threshold surface."""
    import bpy
    bpy.ops.wm.read_homefile(use_empty=True)
    mb = bpy.data.metaballs.new("FieldCheck")
    mb.resolution = 0.04
    mb.threshold = 0.6
    obj = bpy.data.objects.new("FieldCheck", mb)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (0.5, -0.2, 0.3)
    obj.rotation_euler = (0.3, 0.2, 0.5)
    specs = [("BALL", (0, 0, 0), 1.0, 2.0, (1, 1, 1), False),
             ("CAPSULE", (0.9, 0.3, 0), 0.6, 2.0, (0.5, 1, 1), False),
             ("ELLIPSOID", (-0.6, 0.5, 0.4), 0.8, 3.0, (1.2, 0.6, 0.9), False),
             ("BALL", (0.1, -0.5, 0.6), 0.5, 2.0, (1, 1, 1), True)]
    for kind, co, radius, stiffness, size, negative in specs:
        e = mb.elements.new(type=kind)
        e.co, e.radius, e.stiffness = co, radius, stiffness
        e.size_x, e.size_y, e.size_z = size
        e.use_negative = negative
    mb.elements[1].rotation = (math.cos(0.4), 0.0, math.sin(0.4), 0.0)
    from mida_paint.engine import envelope_data
    depsgraph = bpy.context.evaluated_depsgraph_get()
    els = envelope_data.elements_of(obj.evaluated_get(depsgraph))
    mesh = obj.evaluated_get(depsgraph).to_mesh()
    verts = np.array([obj.matrix_world @ v.co for v in mesh.vertices])
    obj.evaluated_get(depsgraph).to_mesh_clear()
    assert len(verts) > 500
    values = field.field(els, verts)
    # Blender places vertices by interpolation on a 0.04 grid: they sit on the surface within a fraction of it
    gradient_scale = np.abs(values - 0.6)
    assert np.median(gradient_scale) < 0.02
    assert np.quantile(gradient_scale, 0.99) < 0.12


def test_element_rows_boxes_cover_each_elements_reach():
    """Each row's texel box (field.grid_boxes, the one reach rule) holds every texel where its
    element's field is nonzero, by brute force over the whole grid; elements that miss the grid
    have no row."""
    rng = np.random.default_rng(7)
    n = 30
    els = field.make_elements(np.eye(4), rng.random((n, 3)) * 4 - 0.5, rng.normal(size=(n, 4)),
                              rng.random(n) * 0.8 + 0.1, np.full(n, 2.0), rng.choice([0, 4, 5, 6, 7], n),
                              rng.random((n, 3)) + 0.2, np.zeros(n, bool))
    grid = field.FieldGrid((20, 18, 12), np.diag([0.2, 0.2, 0.3, 1.0]), resolution=20)
    rows = grid.element_rows(els)
    everywhere = grid.world_points((0, 0, 0), np.array(grid.shape) - 1)
    texels = np.stack(np.meshgrid(*[np.arange(s) for s in grid.shape], indexing="ij"), -1).reshape(-1, 3)
    kept = 0
    for i in range(n):
        nonzero = texels[field.element_field(els, i, everywhere) != 0.0]
        lo, hi = field.grid_boxes(els.subset([i]), grid.world_to_texel, grid.shape)
        if np.any(lo[0] > hi[0]):
            assert len(nonzero) == 0, "an element without a box reaches the grid"
            continue
        box_lo, box_hi = rows[kept, 22:25], rows[kept, 25:28]
        assert np.array_equal(box_lo, lo[0]) and np.array_equal(box_hi, hi[0])
        if len(nonzero):
            assert np.all(nonzero >= box_lo) and np.all(nonzero <= box_hi), f"element {i} reaches outside its box"
        texel_to_local = rows[kept, :16].reshape(4, 4).T
        assert np.allclose(texel_to_local, els.world_to_local[i] @ grid.texel_to_world, atol=1e-5)
        kept += 1
    assert kept == len(rows) and kept > 10


@pytest.mark.parametrize("kind, half", [(field.BALL, (0.5, 0.5, 0.5)), (field.CAPSULE, (0.8, 0.5, 0.5)),
                                        (field.PLANE, (0.8, 0.7, 0.5)), (field.CUBE, (0.8, 0.7, 0.9)),
                                        (field.ELLIPSOID, (0.15, 0.1, 0.2))])
def test_reach_is_the_radius_stretched_by_the_type(kind, half):
    """Blender's shaping in closed form: radius 0.5 and size (0.3, 0.2, 0.4); a capsule flattens
    x, a plane x and y, a cube all three (the radius plus the size), an ellipsoid scales the radius
    by the size. The field is nonzero just inside each half extent and 0 just beyond it."""
    size = (0.3, 0.2, 0.4)
    assert np.allclose(field.local_reach(kind, 0.5, size), half)
    els = single(kind=kind, radius=0.5, size=size)
    for axis in range(3):
        point = np.zeros((2, 3))
        point[:, axis] = (0.99 * half[axis], 1.01 * half[axis])
        inside, beyond = field.field(els, point)
        assert inside > 0.0 and beyond == 0.0
    # an axis-aligned element on a grid of unit texels: the box is the reach, floored and ceiled
    lo, hi = field.grid_boxes(els, np.eye(4), (8, 8, 8))
    assert np.array_equal(lo[0], [0, 0, 0]) and np.array_equal(hi[0], np.ceil(half).astype(int))


# ---------------------------------------------------------------------------
# the GPU bake (engine/envelope_gpu.py, gpu_shaders/field_add.comp) against the numpy bake

def random_elements(rng, n, low, high, radius=(0.1, 0.9), kinds=(0, 4, 5, 6, 7), stiffness=(0.5, 3.5)):
    return field.make_elements(np.eye(4), rng.uniform(low, high, (n, 3)), rng.normal(size=(n, 4)),
                               rng.uniform(*radius, n), rng.uniform(*stiffness, n), rng.choice(kinds, n),
                               rng.random((n, 3)) * 0.8 + 0.1, rng.random(n) < 0.3)


def in_engine_render(fn):
    """fn() run inside the MIDA engine's render() (its GPU context); returns what fn returns."""
    import bpy
    from mida_paint.engine import render_engine
    out = {}

    def render(engine, depsgraph):
        try:
            out["value"] = fn()
        except Exception as exc:        # re-raised below: render() errors are only reported
            out["error"] = exc
        engine.end_result(engine.begin_result(0, 0, 1, 1))

    import helpers
    scene = helpers.setup_render(4, 4)
    if scene.camera is None:
        helpers.add_camera((0.0, -5.0, 0.0))
    saved = render_engine.MIDA_RenderEngine.render
    render_engine.MIDA_RenderEngine.render = render
    try:
        bpy.ops.render.render()
    finally:
        render_engine.MIDA_RenderEngine.render = saved
    if "error" in out:
        raise out["error"]
    return out["value"]


def gpu_bakes(key, volume_shape, grid, row_sets, cell_size=8):
    """The GPU field after baked_field with each of row_sets in turn (one engine frame each)."""
    from mida_paint.engine import envelope_gpu
    from test_envelope_render import read_3d_texture
    cell_counts = tuple(-(-n // cell_size) for n in volume_shape)
    out = []
    for rows in row_sets:
        def bake():
            baked = envelope_gpu.baked_field(key, volume_shape, grid, rows, cell_size, cell_counts)
            return read_3d_texture(baked.texture, grid.shape), baked.full_bakes, baked.element_adds
        out.append(in_engine_render(bake))
    envelope_gpu.retain(set())
    return out


def test_gpu_bake_equals_numpy_for_every_kind_across_tiles_and_chunks(empty_scene):
    # 150 texels along i (two chunks of field_add.comp), j and k not multiples of the tile
    rng = np.random.default_rng(11)
    volume_shape = (75, 21, 19)
    index_to_world = np.diag([0.04, 0.04, 0.05, 1.0])
    grid = field.FieldGrid(volume_shape, index_to_world, resolution=150)
    assert grid.shape[0] > 128 and grid.shape[1] % 8 and grid.shape[2] % 8
    lo, hi = np.array([-0.3, -0.2, -0.2]), np.array([3.3, 0.95, 1.1])      # some cross the box faces
    els = random_elements(rng, 80, lo, hi, radius=(0.1, 0.6))
    more = random_elements(rng, 3, lo, hi, radius=(0.1, 0.6))
    preview = random_elements(rng, 2, lo, hi, radius=(0.1, 0.6))
    moved = field.concatenate([els.subset(np.arange(1, len(els))), more])
    stages = [els, field.concatenate([els, more]),
              field.concatenate([els, more, preview.subset([0])]),     # a brush preview ...
              field.concatenate([els, more, preview.subset([1])]),     # ... replaced
              moved]                                                   # not an append: rebake
    rows = [grid.element_rows(e) for e in stages]
    assert len(set(rows[0][:, 18].astype(int))) == 5
    results = gpu_bakes("kinds", volume_shape, grid, rows)
    for stage, (gpu_field, full_bakes, adds) in zip(stages, results):
        expected = grid.bake(stage)
        assert np.abs(expected).max() > 1.0
        assert np.allclose(gpu_field, expected, atol=1e-4)
    assert [r[1] for r in results] == [0, 0, 0, 0, 1]         # first bake, increments, a full rebake
    n = [len(r) for r in rows]                                # elements that reach the grid
    assert n[1] > n[0] and n[3] == n[2] > n[1]
    assert [r[2] for r in results] == [n[0], n[1], n[2], n[2] + 2, n[2] + 2 + n[4]]   # preview: - old, + new


def test_gpu_bake_splits_where_a_tile_would_exceed_the_loop_cap(empty_scene):
    """600 elements over the same texel columns: more loop iterations than llvmpipe allows one
    invocation (65535), so the bake must split them over dispatches and still sum them all."""
    rng = np.random.default_rng(3)
    volume_shape = (128, 6, 6)
    grid = field.FieldGrid(volume_shape, np.eye(4), resolution=128)
    n = 600
    els = field.make_elements(np.eye(4), np.column_stack([rng.uniform(0, 127, n), rng.uniform(0, 5, (n, 2))]),
                              np.tile([1.0, 0, 0, 0], (n, 1)), rng.uniform(130, 160, n),
                              rng.uniform(0.01, 0.05, n), np.zeros(n, int), np.ones((n, 3)), rng.random(n) < 0.4)
    rows = grid.element_rows(els)
    from mida_paint.engine import envelope_gpu
    element, tk, tj, tc = envelope_gpu._tile_pairs(rows)
    batches = envelope_gpu._batches(rows, element, (tc * 1 + tj) * 1 + tk)
    assert len(batches) > 1
    (gpu_field, _, _), = gpu_bakes("cap", volume_shape, grid, [rows])
    expected = grid.bake(els)
    assert np.abs(expected).max() > 1.0
    assert np.allclose(gpu_field, expected, atol=1e-4)


def test_batches_keep_every_tile_within_the_loop_budget():
    from mida_paint.engine import envelope_gpu
    rng = np.random.default_rng(8)
    grid = field.FieldGrid((64, 64, 64), np.eye(4), resolution=256)
    rows = grid.element_rows(random_elements(rng, 700, -2, 66, radius=(2, 40), kinds=(0,)))
    element, tk, tj, tc = envelope_gpu._tile_pairs(rows)
    tile = (tc * 32 + tj) * 32 + tk
    batches = envelope_gpu._batches(rows, element, tile)
    assert batches[0][0] == 0 and batches[-1][1] == len(rows) and len(batches) > 1
    assert all(b0[1] == b1[0] for b0, b1 in zip(batches, batches[1:]))
    cost = np.minimum(rows[:, 25] - rows[:, 22] + 5, envelope_gpu.CHUNK) + 4
    for a, b in batches:
        sel = (element >= a) & (element < b)
        per_tile = np.bincount(tile[sel], weights=cost[element[sel]])
        assert per_tile.max() <= envelope_gpu.LOOP_BUDGET


def test_slices_bound_elements_and_list_entries(monkeypatch):
    from mida_paint.engine import envelope_gpu
    monkeypatch.setattr(envelope_gpu, "MAX_BATCH", 50)
    monkeypatch.setattr(envelope_gpu, "MAX_PAIRS", 400)
    rng = np.random.default_rng(9)
    grid = field.FieldGrid((64, 64, 64), np.eye(4), resolution=256)
    rows = grid.element_rows(random_elements(rng, 300, -2, 66, radius=(2, 30), kinds=(0,)))
    slices = envelope_gpu._slices(rows)
    assert slices[0][0] == 0 and slices[-1][1] == len(rows)
    assert all(s0[1] == s1[0] for s0, s1 in zip(slices, slices[1:]))
    pairs = np.prod(envelope_gpu._tiles(rows)[1], axis=1)
    for a, b in slices:
        assert b - a <= 50 and (pairs[a:b].sum() <= 400 or b - a == 1)
    assert any(b - a < 50 for a, b in slices[:-1])      # some cut by the list entries
