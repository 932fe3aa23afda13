"""Cutters (issue 20.2): planes, boxes, spheres and cylinders that hide part of a volume or make its
inside region, with caps. The twin (reference/cutters.py, reference/mida.py) against closed forms,
the GPU (through bpy.ops.render.render) against the twin, the snapshot against the objects."""

import math

import numpy as np
import pytest

import helpers
import test_gpu_vs_reference
from test_gpu_vs_reference import smooth_random
from mida_paint.reference import cutters
from mida_paint.reference import mida
from mida_paint.reference.style import RegionStyle

W, H = 40, 32
TOL = 2.0 / 255.0


def translate_scale(location=(0.0, 0.0, 0.0), scale=1.0, rotation=None):
    """unit -> world of a cutter: rotation (3 x 3) times scale, then location; its world_to_unit."""
    m = np.eye(4)
    m[:3, :3] = (np.eye(3) if rotation is None else np.asarray(rotation)) * np.asarray(scale, float)
    m[:3, 3] = location
    return np.linalg.inv(m)


def rotation_x(degrees):
    a = math.radians(degrees)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


# ---- the twin's geometry against closed forms ---------------------------------------------------

def test_spans_of_each_shape_along_a_ray_through_its_centre():
    origin, direction = np.array([[0.0, 0.0, -5.0]]), np.array([[0.0, 0.0, 1.0]])
    centre = translate_scale((0.0, 0.0, 1.0), 0.5)            # unit shape at z = 1, radius / half edge 0.5
    for shape, (a, b) in {"SPHERE": (5.5, 6.5), "BOX": (5.5, 6.5), "CYLINDER": (5.5, 6.5),
                          "PLANE": (-cutters.FAR, 6.0)}.items():
        got = cutters.spans(cutters.Cutter(shape, centre), origin, direction)
        assert np.allclose([got[0][0], got[1][0]], [a, b]), shape
    # a ray that passes the sphere at distance 0.4 of its centre meets it over 2 sqrt(0.25 - 0.16)
    a, b = cutters.spans(cutters.Cutter("SPHERE", centre), np.array([[0.4, 0.0, -5.0]]), direction)
    assert np.isclose(b[0] - a[0], 2 * math.sqrt(0.25 - 0.16))
    # the cylinder along z is open to a ray along its axis only between its caps; a sideways ray at
    # height 0.6 (above the top cap at 0.5 from the centre) misses it; a box corner ray meets it
    cyl = cutters.Cutter("CYLINDER", centre)
    a, b = cutters.spans(cyl, np.array([[-5.0, 0.0, 1.6]]), np.array([[1.0, 0.0, 0.0]]))
    assert a[0] > b[0]
    a, b = cutters.spans(cyl, np.array([[-5.0, 0.0, 1.4]]), np.array([[1.0, 0.0, 0.0]]))
    assert np.allclose([a[0], b[0]], [4.5, 5.5])
    diagonal = np.array([[1.0, 1.0, 0.0]]) / math.sqrt(2)
    a, b = cutters.spans(cutters.Cutter("BOX", centre), np.array([[-5.0, -5.0, 1.0]]), diagonal)
    assert np.isclose(b[0] - a[0], math.sqrt(2))          # corner to corner of the 1 x 1 square
    a, b = cutters.spans(cyl, np.array([[-5.0, -5.0, 1.0]]), diagonal)
    assert np.isclose(b[0] - a[0], 1.0)                     # its diameter


def test_kept_interval_holes_and_force_of_several_cutters():
    """Along the z axis from z = -5 (t = z + 5): a plane at z = -1 (normal +z) keeps t >= 4, an
    inverted box about z = 1 of half edge 3 keeps t in [3, 9], a sphere at z = 1 of radius 0.5 hides
    t in [5.5, 6.5); an INSIDE union sphere (t in [4.25, 5.75)) and a later difference sphere (t in
    [5, 6)) shape the region."""
    origin, direction = np.array([[0.0, 0.0, -5.0]]), np.array([[0.0, 0.0, 1.0]])
    found = [cutters.Cutter("PLANE", translate_scale((0, 0, -1), 1.0)),
             cutters.Cutter("BOX", translate_scale((0, 0, 1), 3.0), invert=True),
             cutters.Cutter("SPHERE", translate_scale((0, 0, 1), 0.5), cap="GREY"),
             cutters.Cutter("SPHERE", translate_scale((0, 0, 0), 0.75), action="INSIDE", combine="UNION"),
             cutters.Cutter("SPHERE", translate_scale((0, 0, 0.5), 0.5), action="INSIDE", combine="DIFFERENCE")]
    cuts = cutters.RayCuts(found, origin, direction)
    assert np.allclose([cuts.lo[0], cuts.hi[0]], [4.0, 9.0]) and cuts.lo_by[0] == 0
    rows = (np.zeros(12, int),)
    t = np.array([3.9, 4.1, 5.0, 5.4, 5.6, 6.4, 6.6, 8.9, 9.1, 4.5, 5.2, 5.1])
    assert cuts.kept(rows, t).tolist() == [False, True, True, True, False, False, True, True, False, True, True, True]
    # union sphere t in [4.25, 5.75), difference sphere t in [5, 6): the difference comes later and wins
    force = cuts.force((np.zeros(5, int),), np.array([4.1, 4.5, 5.2, 5.9, 6.2]))
    assert force.tolist() == [-1, 1, 0, 0, -1]
    assert cutters.combine(np.array([True, False, True, False, True]), force).tolist() == \
        [True, True, False, False, True]
    t_cap, by = cuts.cap_candidates(np.array([0.0]), np.array([20.0]))
    assert np.isclose(t_cap[0, 0], 6.5) and by[0, 0] == 2     # the hole's far end, kept by the others


def _surface_points(shape, count, rng):
    """Points on a unit shape's surface (unit space); a plane's over a wide square of it."""
    if shape == "PLANE":
        return np.column_stack([rng.uniform(-40.0, 40.0, (count, 2)), np.zeros(count)])
    if shape == "SPHERE":
        v = rng.normal(size=(count, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    q = rng.uniform(-1.0, 1.0, (count, 3))
    face = rng.integers(0, 3, count)
    if shape == "CYLINDER":           # the side or a lid
        angle = rng.uniform(0.0, 2 * np.pi, count)
        side = face > 0
        q[side, 0], q[side, 1] = np.cos(angle[side]), np.sin(angle[side])
        q[~side, 2] = np.sign(q[~side, 2])
        return q
    q[np.arange(count), face] = np.sign(q[np.arange(count), face])
    return q


@pytest.mark.parametrize("shape", ["PLANE", "BOX", "SPHERE", "CYLINDER"])
def test_the_surface_box_holds_every_point_of_the_surface_in_the_box(shape):
    """cutters.surface_box (where a cap can be drawn: the march's rect) holds each point of the shape's
    surface that lies in the index box, and is None where none does."""
    rng = np.random.default_rng(7)
    index_to_world = np.diag([0.02, 0.03, 0.025, 1.0])
    index_to_world[:3, 3] = (-0.4, -0.5, -0.3)
    lo, hi = np.array([3.0, 5.0, 2.0]), np.array([30.0, 24.0, 28.0])
    met = 0
    for trial in range(40):
        rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        unit_to_world = np.eye(4)
        unit_to_world[:3, :3] = rotation * rng.uniform(0.1, 0.5, 3)
        unit_to_world[:3, 3] = rng.uniform(-0.5, 0.5, 3)
        cutter = cutters.Cutter(shape, np.linalg.inv(unit_to_world))
        points = np.column_stack([_surface_points(shape, 4000, rng), np.ones(4000)])
        index = (points @ (np.linalg.inv(index_to_world) @ unit_to_world).T)[:, :3]
        within = index[np.all((index >= lo) & (index <= hi), axis=1)]
        box = cutters.surface_box(cutter, index_to_world, lo, hi)
        if box is None:
            assert len(within) == 0, trial
            continue
        met += 1
        assert np.all(within >= box[0] - 1e-9) and np.all(within <= box[1] + 1e-9), trial
        assert np.all(box[0] >= lo) and np.all(box[1] <= hi)
        if shape == "PLANE" and len(within) > 100:    # a plane's is the polygon's own box
            assert np.all(box[0] >= within.min(axis=0) - 0.05 * (hi - lo)), trial
            assert np.all(box[1] <= within.max(axis=0) + 0.05 * (hi - lo)), trial
    assert met >= 10


def test_normals_face_their_shape():
    c = cutters.Cutter("BOX", translate_scale((1, 2, 3), 0.5, rotation_x(30)))
    points = np.array([[1.5, 2.0, 3.0], [1.0, 2.0, 3.0] + rotation_x(30) @ [0.0, 0.0, 0.5]])
    n = cutters.normal(c, points)
    assert np.allclose(n[0], [1, 0, 0]) and np.allclose(n[1], rotation_x(30) @ [0, 0, 1])
    s = cutters.Cutter("SPHERE", translate_scale((0, 0, 0), [2.0, 1.0, 1.0]))     # an ellipsoid
    n = cutters.normal(s, np.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]]))
    assert np.allclose(n, [[0, 1, 0], [1, 0, 0]])


def test_shape_of_an_object_and_its_fit():
    assert cutters.shape_of('EMPTY', 'CUBE', None) == "BOX"
    assert cutters.shape_of('EMPTY', 'SINGLE_ARROW', None) == "PLANE"
    assert cutters.shape_of('MESH', None, (2.0, 2.0, 0.0)) == "PLANE"
    assert cutters.shape_of('MESH', None, (2.0, 2.0, 0.5)) == "BOX"
    fit = cutters.fit_box("PLANE", (-1, 0, -2), (1, 0, 2))      # flat along y: the normal is y
    assert np.allclose(fit[:3, 2], [0, 1, 0]) and np.allclose(fit[:3, 3], [0, 0, 0])
    fit = cutters.fit_box("BOX", (0, 0, 0), (2, 4, 6))
    assert np.allclose(fit @ [1, 1, 1, 1], [2, 4, 6, 1]) and np.allclose(fit @ [-1, -1, -1, 1], [0, 0, 0, 1])
    assert cutters.world_to_unit(np.diag([1.0, 0.0, 1.0, 1.0]), np.eye(4)) is None


# ---- the twin's render against closed forms ----------------------------------------------------

def dvr_slab(values=0.6, opacity=0.05):
    """A constant volume drawn as DVR (MIDA at gamma -1): each sample adds opacity * f, f = the value
    over the range [0, 1]; an orthographic view down -z onto a 20 x 20 x 20 voxel box of edge 0.1."""
    n = 20
    vol = np.full((n, n, n), values, np.float32)
    index_to_world = np.diag([0.1, 0.1, 0.1, 1.0])
    index_to_world[:3, 3] = -0.95              # the box [-1, 1]^3
    view = np.eye(4)
    view[2, 3] = -5.0                           # camera at z = 5 looking down -z
    proj = np.diag([1.0, 1.0, -2.0 / 9.0, 1.0])
    proj[2, 3] = -11.0 / 9.0                    # near 1, far 10
    style = RegionStyle(low=0.0, high=1.0, gamma=-1.0, opacity=opacity)
    return vol, index_to_world, view, proj, style


def test_a_plane_halves_the_samples_of_a_dvr_slab():
    """DVR of a constant slab: a ray through N samples has opacity 1 - (1 - a)^N. A plane at z = 0.25
    whose normal points down (the side below it kept) leaves the samples with z < 0.25; inverted, the
    others."""
    vol, index_to_world, view, proj, style = dvr_slab()
    a = style.opacity * 0.6
    full, _ = mida.render_volume(vol, index_to_world, style, (0.0, 1.0), view, proj, (8, 8))
    flip = np.diag([1.0, 1.0, -1.0])
    plane = cutters.Cutter("PLANE", translate_scale((0, 0, 0.25), 1.0, flip))
    cut, _ = mida.render_volume(vol, index_to_world, style, (0.0, 1.0), view, proj, (8, 8), cutters=[plane])
    # t from the near plane z = 4: the box spans t in [3, 5]; samples at t = 3 + k 0.1 (no jitter)
    n_full = np.count_nonzero(3.0 + 0.1 * np.arange(40) <= 5.0 + 1e-9)
    n_cut = np.count_nonzero((3.0 + 0.1 * np.arange(40) <= 5.0 + 1e-9) & (3.0 + 0.1 * np.arange(40) > 3.75))
    assert np.allclose(full[..., 3], 1 - (1 - a) ** n_full, atol=1e-6)
    assert np.allclose(cut[..., 3], 1 - (1 - a) ** n_cut, atol=1e-6)
    inverted = cutters.Cutter("PLANE", plane.world_to_unit, invert=True)
    kept_above, _ = mida.render_volume(vol, index_to_world, style, (0.0, 1.0), view, proj, (8, 8),
                                       cutters=[inverted])
    assert np.allclose(kept_above[..., 3], 1 - (1 - a) ** (n_full - n_cut), atol=1e-6)


def test_a_capped_cut_shows_the_value_on_the_plane_and_its_depth():
    """A grey cap over the window [0, 1.2]: a constant 0.6 reads 0.5, the plane faces the view (shade 1)."""
    vol, index_to_world, view, proj, style = dvr_slab()
    flip = np.diag([1.0, 1.0, -1.0])
    plane = cutters.Cutter("PLANE", translate_scale((0, 0, 0.25), 1.0, flip), cap="GREY", cap_low=0.0, cap_high=1.2)
    rgba, depth = mida.render_volume(vol, index_to_world, style, (0.0, 1.0), view, proj, (8, 8), cutters=[plane])
    assert np.allclose(rgba[..., :3], 0.5) and np.allclose(rgba[..., 3], 1.0)
    assert np.allclose(depth, 5.0 - 0.25)
    # a window above the value leaves the cut open (as air below a soft-tissue window)
    open_cut = cutters.Cutter("PLANE", plane.world_to_unit, cap="GREY", cap_low=0.7, cap_high=1.9)
    rgba, _ = mida.render_volume(vol, index_to_world, style, (0.0, 1.0), view, proj, (8, 8), cutters=[open_cut])
    cut, _ = mida.render_volume(vol, index_to_world, style, (0.0, 1.0), view, proj, (8, 8),
                                cutters=[cutters.Cutter("PLANE", plane.world_to_unit)])
    assert np.array_equal(rgba, cut) and rgba[..., 3].max() < 0.5


# ---- the GPU against the twin ------------------------------------------------------------------

def assert_close(gpu, ref):
    """99% of the channels within 2/255: the others are rays that graze a cut or the box's edges, where
    float32 and float64 disagree on which side a sample lies."""
    test_gpu_vs_reference.assert_close(gpu, ref, TOL, quantile=0.99, max_tol=0.3)


def scene_with_volume(tmp_path, shape=(16, 16, 12), seed=1, low=0.3, high=0.9, **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, seed), voxel_size=(0.1, 0.1, 0.1))
    obj = helpers.add_volume(path, low=low, high=high, **style)
    obj.location = (-0.75, -0.75, -0.55)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


def add_cutter(volume_obj, display='CUBE', size=0.5, location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0), **settings):
    import bpy
    empty = bpy.data.objects.new(f"Cutter.{display}", None)
    empty.empty_display_type = display
    empty.empty_display_size = size
    empty.location = location
    empty.rotation_euler = rotation
    bpy.context.scene.collection.objects.link(empty)
    entry = volume_obj.mida_cut.cutters.add()
    entry.object = empty
    for key, value in settings.items():
        setattr(entry, key, value)
    return empty, entry


def frame_cutters(obj):
    import bpy
    from mida_paint.engine import snapshot
    depsgraph = bpy.context.evaluated_depsgraph_get()
    return snapshot.volume_cutters(obj.evaluated_get(depsgraph), depsgraph)


def compare(obj, scene, expect_cut=True):
    """GPU and twin agree, and the cutters changed the picture."""
    gpu, _ = helpers.render_frame()
    found = frame_cutters(obj)
    assert found, "the snapshot should see the cutters"
    ref, _ = helpers.reference_frame(obj, scene, cutters=found)
    assert_close(gpu, ref)
    if expect_cut:
        assert ref[..., 3].max() > 0.2, "the view should show the volume"
        uncut, _ = helpers.reference_frame(obj, scene)
        assert np.abs(uncut - ref).max() > 0.2, "the cutters should change the picture"
    return gpu, ref


@pytest.mark.parametrize("invert", [False, True], ids=["plain", "inverted"])
@pytest.mark.parametrize("display", ["SINGLE_ARROW", "CUBE", "SPHERE", "CIRCLE"],
                         ids=["plane", "box", "sphere", "cylinder"])
def test_each_shape_hides_as_the_twin_says(empty_scene, tmp_path, display, invert):
    obj, scene = scene_with_volume(tmp_path, gamma=0.0, opacity=0.8)
    add_cutter(obj, display, 0.45, location=(0.1, -0.1, 0.05), rotation=(0.4, 0.3, 0.2), invert=invert)
    compare(obj, scene)


def inside_style(obj):
    inside = obj.data.mida.inside
    inside.base_color, inside.gamma, inside.range_low, inside.range_high = (1.0, 0.2, 0.1), 0.5, 0.35, 0.9
    inside.opacity = 0.9


@pytest.mark.parametrize("surface", [0.0, 0.6], ids=["per_sample", "surface"])
@pytest.mark.parametrize("combine", ["UNION", "INTERSECT", "DIFFERENCE"])
def test_inside_cutters_combine_with_the_envelope(empty_scene, tmp_path, combine, surface):
    """A box cutter makes the inside region with a painted ball: by union, intersection or difference;
    with the envelope's surface drawn (crossings as events) and without (per-sample classification)."""
    obj, scene = scene_with_volume(tmp_path, gamma=0.0, opacity=0.6, base_color=(0.3, 0.6, 1.0))
    inside_style(obj)
    helpers.add_envelope(obj, [((0.25, 0.0, 0.1), 0.55)], opacity=surface)
    add_cutter(obj, 'CUBE', 0.35, location=(-0.2, 0.1, 0.0), rotation=(0.0, 0.3, 0.5), action='INSIDE',
               combine=combine)
    gpu, ref = compare(obj, scene)
    helpers.save_png_if_asked(f"cutters_inside_{combine}_{surface}", gpu)


def test_a_hiding_sphere_hides_the_envelope_surface_and_an_inverted_one_keeps_it(empty_scene, tmp_path):
    obj, scene = scene_with_volume(tmp_path, gamma=0.0, opacity=0.5)
    inside_style(obj)
    helpers.add_envelope(obj, [((0.1, 0.0, 0.1), 0.5)], opacity=0.7)
    add_cutter(obj, 'SPHERE', 0.45, location=(0.3, -0.3, 0.3))
    add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, -0.3), rotation=(math.pi, 0.0, 0.0), invert=True)
    compare(obj, scene)


def test_caps_grey_and_ramp_against_the_twin(empty_scene, tmp_path):
    """A plane's grey cap (window and level) and a sphere's hole capped with the DVR style's ramp."""
    obj, scene = scene_with_volume(tmp_path, gamma=0.0, opacity=0.6)
    # the arrow (the kept side) points down and away from the camera: it looks at the cut face
    _, plane = add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, 0.15), rotation=(math.pi + 0.3, -0.4, 0.0),
                          cap='GREY')
    plane.cap_level, plane.cap_window = 0.6, 0.5
    gpu, ref = compare(obj, scene)
    capped = ref[..., 3] >= 0.999
    assert capped.mean() > 0.1, "the cap should cover much of the cut"
    helpers.save_png_if_asked("cutters_cap_grey", gpu)
    plane.cap = 'NONE'
    style = obj.data.mida.outside
    style.mode, style.base_color = 'dvr', (1.0, 0.5, 0.2)     # DVR's ramp: the base colour, opacity rising
    add_cutter(obj, 'SPHERE', 0.5, location=(0.5, -0.4, 0.4), cap='RAMP')
    gpu, ref = compare(obj, scene)
    capped = ref[..., 3] >= 0.999
    assert capped.any() and np.all(ref[capped][:, 0] >= ref[capped][:, 2])   # in the ramp's orange
    helpers.save_png_if_asked("cutters_cap_ramp", gpu)


def test_a_keyframed_plane_sweeps_through_the_volume(empty_scene, tmp_path):
    """The cutter's own keyframes move the cut: each frame as the twin says, and they differ."""
    import bpy
    obj, scene = scene_with_volume(tmp_path, gamma=0.0, opacity=0.8)
    plane, _ = add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, -0.6), rotation=(math.pi, 0.0, 0.0),
                          cap='GREY', cap_level=0.6, cap_window=0.6)
    from bpy_extras import anim_utils
    plane.keyframe_insert("location", frame=1)
    plane.location = (0.0, 0.0, 0.6)
    plane.keyframe_insert("location", frame=11)
    for curve in anim_utils.animdata_get_channelbag_for_assigned_slot(plane.animation_data).fcurves:
        for key in curve.keyframe_points:
            key.interpolation = 'LINEAR'
    frames = []
    for number in (3, 7):
        scene.frame_set(number)
        gpu, ref = compare(obj, scene)
        frames.append(gpu)
        # the plane's height, linear between its keys; its unit z is down (the arrow turned over)
        assert np.isclose(frame_cutters(obj)[0].world_to_unit[2, 3], -0.6 + 1.2 * (number - 1) / 10)
    assert np.abs(frames[0] - frames[1]).max() > 0.2


def test_no_cutter_adds_no_define_and_an_interval_cutter_adds_no_events(empty_scene, tmp_path):
    """Without cutters the march variant is the one before them (frames stay bit-identical); planes
    and inverted shapes that only hide compile no events; a hole or an INSIDE cutter does; caps compile
    CUTTER_CAPS and never events (the ray's cap is found before the march); the count is a define."""
    from types import SimpleNamespace
    from mida_paint.engine import frame
    plane = cutters.Cutter("PLANE", np.eye(4))
    vol = SimpleNamespace(draw=SimpleNamespace(cutters=()))
    assert frame.cutter_defines(vol) == {}
    vol.draw.cutters = (plane, cutters.Cutter("BOX", np.eye(4), invert=True))
    assert frame.cutter_defines(vol) == {"WITH_CUTTERS": "", "CUTTER_COUNT": "2"}
    for events in (cutters.Cutter("SPHERE", np.eye(4)), cutters.Cutter("BOX", np.eye(4), action="INSIDE")):
        vol.draw.cutters = (plane, events)
        assert frame.cutter_defines(vol) == {"WITH_CUTTERS": "", "CUTTER_COUNT": "2", "CUTTER_EVENTS": ""}
        vol.draw.cutters = (cutters.Cutter("PLANE", np.eye(4), cap="GREY"), events)
        assert frame.cutter_defines(vol) == {"WITH_CUTTERS": "", "CUTTER_COUNT": "2", "CUTTER_EVENTS": "",
                                             "CUTTER_CAPS": ""}
    vol.draw.cutters = (plane, cutters.Cutter("PLANE", np.eye(4), cap="GREY"))
    assert frame.cutter_defines(vol) == {"WITH_CUTTERS": "", "CUTTER_COUNT": "2", "CUTTER_CAPS": ""}
    vol.draw.cutters = (cutters.Cutter("SPHERE", np.eye(4), cap="GREY"),)
    assert frame.cutter_defines(vol) == {"WITH_CUTTERS": "", "CUTTER_COUNT": "1", "CUTTER_EVENTS": "",
                                         "CUTTER_CAPS": ""}


def test_empty_space_skipping_stays_exact_with_holes_and_caps(empty_scene, tmp_path):
    """Bright blobs in air (most cells skipped) cut by a capped sphere and an inverted box."""
    n = 32
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    vol = np.zeros((n, n, n), np.float32)
    for centre, radius, value in (((10, 12, 16), 5.0, 0.7), ((22, 20, 12), 6.0, 0.9), ((20, 8, 22), 4.0, 0.5)):
        r = np.sqrt((i - centre[0]) ** 2 + (j - centre[1]) ** 2 + (k - centre[2]) ** 2)
        vol = np.maximum(vol, value * np.clip(radius - r, 0.0, 1.0))
    path = helpers.write_vdb(tmp_path / "blobs.vdb", vol, voxel_size=(0.05,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=1.0, gamma=-0.5, opacity=0.9)
    obj.location = (-0.8, -0.8, -0.8)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    add_cutter(obj, 'SPHERE', 0.4, location=(-0.25, -0.2, 0.0), cap='GREY', cap_level=0.5, cap_window=0.6)
    add_cutter(obj, 'CUBE', 0.6, location=(0.1, 0.1, 0.0), invert=True)
    compare(obj, scene)


def test_labels_bricks_and_meshes_with_cutters(empty_scene, tmp_path):
    """Labels as the inside region reshaped by an INSIDE cutter; the same frame from bricks; a
    half-transparent mesh in front of a capped cut."""
    import test_bricks
    import test_label_regions
    import test_meshes
    obj, scene, mask = test_label_regions.label_scene(tmp_path)
    add_cutter(obj, 'SPHERE', 0.4, location=(0.0, 0.2, 0.0), action='INSIDE', combine='DIFFERENCE')
    add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, 0.2), rotation=(0.5, 0.0, 0.0), cap='GREY',
               cap_level=0.55, cap_window=0.6)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene, cutters=frame_cutters(obj), labels=mask)
    assert_close(gpu, ref)
    with test_bricks.largest_texture(texture_bytes=24 * 24 * 16 * 4 // 2):
        bricked, _ = helpers.render_frame()
    np.testing.assert_allclose(bricked, gpu, atol=2e-3)
    centre, size, rgba = (0.9, -0.9, 0.5), 0.5, (0.2, 0.9, 0.3, 0.5)
    test_meshes.add_cube(centre, size, rgba)
    gpu, _ = helpers.render_frame()
    meshes, hit = test_meshes.cube_layers(scene, centre, size, rgba)
    assert hit.any()
    ref, _ = helpers.reference_frame(obj, scene, cutters=frame_cutters(obj), labels=mask, meshes=meshes)
    test_meshes.compare(gpu, ref, hit)


@pytest.mark.parametrize("mode", ["mip", "minip", "iso", "dvr", "hidden"])
def test_every_mode_draws_the_cut(empty_scene, tmp_path, mode):
    """A hole and a grey cap in each mode (the cap is the cutter's: Hidden shows it alone)."""
    obj, scene = scene_with_volume(tmp_path)
    obj.data.mida.outside.mode = mode
    add_cutter(obj, 'SPHERE', 0.5, location=(0.2, -0.2, 0.2))
    add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, -0.2), rotation=(math.pi - 0.3, 0.0, 0.0), cap='GREY',
               cap_level=0.6, cap_window=0.6)
    gpu, ref = compare(obj, scene)
    assert (ref[..., 3] >= 0.999).mean() > 0.1, "the cap faces the camera"


# ---- the snapshot, the operators -----------------------------------------------------------------

def test_the_snapshot_fits_each_object(empty_scene, tmp_path):
    """An Empty cube of size 0.3: its corners are the unit box's; a plane mesh (flat along z) is a
    plane through it; a mesh cube's box; a cutter scaled to nothing, disabled or without an object cuts
    nothing; the evaluated transform (a parent's) counts."""
    import bpy
    obj, _ = scene_with_volume(tmp_path)
    empty, _ = add_cutter(obj, 'CUBE', 0.3, location=(0.2, 0.1, -0.1), rotation=(0.0, 0.0, math.pi / 2))
    bpy.ops.mesh.primitive_plane_add(size=2.0, location=(0.0, 0.0, 0.4))
    plane_mesh = bpy.context.active_object
    obj.mida_cut.cutters.add().object = plane_mesh
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(-0.3, 0.0, 0.0))
    cube_mesh = bpy.context.active_object
    sphere_entry = obj.mida_cut.cutters.add()
    sphere_entry.object, sphere_entry.shape = cube_mesh, 'SPHERE'
    flat, _ = add_cutter(obj, 'SPHERE', 0.3)
    flat.scale = (1.0, 0.0, 1.0)
    add_cutter(obj, 'SPHERE', 0.3, enabled=False)
    obj.mida_cut.cutters.add()                                     # no object
    parent = bpy.data.objects.new("Parent", None)
    bpy.context.scene.collection.objects.link(parent)
    parent.location = (0.0, 0.0, 1.0)
    empty.parent = parent
    found = frame_cutters(obj)
    assert [c.shape for c in found] == ["BOX", "PLANE", "SPHERE"]
    corner = np.array([0.2 - 0.3, 0.1 + 0.3, -0.1 + 1.0 + 0.3, 1.0])   # rotated 90 degrees about z
    assert np.allclose(found[0].world_to_unit @ corner, [1.0, 1.0, 1.0, 1.0])
    assert np.allclose(found[1].world_to_unit[2] @ [0.5, -0.7, 0.9, 1.0], 0.5)    # z - 0.4
    assert np.allclose(found[2].world_to_unit @ [-0.3, 0.25, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0], atol=1e-6)


def test_add_and_remove_cutters_with_the_operators(empty_scene, tmp_path):
    """mida.cutter_add makes an Empty of the shape at the volume's box centre, sized to it, with the grey
    cap's window from the visible range; an existing object is taken as it is; bad input changes nothing."""
    import bpy
    obj, _ = scene_with_volume(tmp_path)
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    assert bpy.ops.mida.cutter_add(shape='BOX') == {'FINISHED'}
    entry = obj.mida_cut.cutters[0]
    box = entry.object
    assert box.type == 'EMPTY' and box.empty_display_type == 'CUBE'
    # the grid's box (16 voxels of 0.1 along each axis: the .vdb's leaves) from (-0.8, -0.8, -0.6):
    # the Empty at its centre, half of it across
    assert np.allclose(box.matrix_world.translation, (0.0, 0.0, 0.2), atol=1e-6)
    assert np.allclose(box.matrix_world.to_scale(), (0.4, 0.4, 0.4))
    assert np.isclose(entry.cap_level, 0.6) and np.isclose(entry.cap_window, 0.6)
    assert bpy.ops.mida.cutter_add(shape='PLANE') == {'FINISHED'}
    plane = obj.mida_cut.cutters[1].object
    assert plane.empty_display_type == 'SINGLE_ARROW' and obj.mida_cut.active == 1
    other = bpy.data.objects.new("Knife", None)
    bpy.context.scene.collection.objects.link(other)
    assert bpy.ops.mida.cutter_add(object_name="Knife") == {'FINISHED'}
    assert obj.mida_cut.cutters[2].object == other
    objects = len(bpy.data.objects)
    for bad in (dict(object_name="Nothing"), dict(object_name=obj.name), dict(object_name="Camera")):
        with pytest.raises(RuntimeError, match="no object named|cannot cut"):
            bpy.ops.mida.cutter_add(**bad)
    assert len(obj.mida_cut.cutters) == 3 and len(bpy.data.objects) == objects
    assert bpy.ops.mida.cutter_remove() == {'FINISHED'}
    assert [c.object for c in obj.mida_cut.cutters] == [box, plane] and "Knife" in bpy.data.objects
    with pytest.raises(RuntimeError, match="has no cutter 7"):
        bpy.ops.mida.cutter_remove(index=7)
    from mida_paint.operators import cutter_ops
    assert all('UNDO' in op.bl_options for op in cutter_ops.classes)


def test_removing_a_cutter_object_leaves_no_dangling_pointer(empty_scene, tmp_path):
    """The cutters live on the volume object, whose pointers Blender clears when their object goes
    (a Volume datablock's would dangle: engine/envelope_data.py): the frame renders uncut."""
    import bpy
    obj, scene = scene_with_volume(tmp_path, gamma=0.0, opacity=0.8)
    before, _ = helpers.render_frame()
    empty, entry = add_cutter(obj, 'SPHERE', 0.5)
    cut, _ = helpers.render_frame()
    assert np.abs(cut - before).max() > 0.2
    bpy.data.objects.remove(empty)
    assert obj.mida_cut.cutters[0].object is None
    after, _ = helpers.render_frame()
    assert np.array_equal(after, before)


def test_a_grey_cap_shows_values_the_style_does_not_see(empty_scene, tmp_path):
    """A style that sees only the brightest values (a small visible box of cells) and a capped plane
    whose window starts far below them: the cap covers the face wherever the value is in the window,
    far outside the style's cells, as the twin says."""
    obj, scene = scene_with_volume(tmp_path, low=0.8, high=1.0, gamma=0.0, opacity=0.8)
    add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, 0.1), rotation=(math.pi - 0.2, 0.1, 0.0), cap='GREY',
               cap_level=0.5, cap_window=0.6)
    gpu, ref = compare(obj, scene)
    assert (ref[..., 3] >= 0.999).mean() > 0.2
