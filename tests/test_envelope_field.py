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
    rng = np.random.default_rng(7)
    n = 30
    els = field.make_elements(np.eye(4), rng.random((n, 3)) * 4 - 0.5, rng.normal(size=(n, 4)),
                              rng.random(n) * 0.8 + 0.1, np.full(n, 2.0), rng.choice([0, 4, 5, 6, 7], n),
                              rng.random((n, 3)) + 0.2, np.zeros(n, bool))
    grid = field.FieldGrid((20, 18, 12), np.diag([0.2, 0.2, 0.3, 1.0]), resolution=20)
    rows = grid.element_rows(els)
    kept = 0
    for i in range(n):
        box = grid.texel_box(*field.world_bounds(els, i))
        if box is None:
            continue
        assert np.array_equal(rows[kept, 22:25], box[0]) and np.array_equal(rows[kept, 25:28], box[1])
        texel_to_local = rows[kept, :16].reshape(4, 4).T
        assert np.allclose(texel_to_local, els.world_to_local[i] @ grid.texel_to_world, atol=1e-5)
        kept += 1
    assert kept == len(rows) and kept > 10
