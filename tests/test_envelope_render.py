"""The envelope in the GPU ray march against the numpy reference, and its behaviours."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random, assert_close

W, H = 48, 40


def volume_scene(tmp_path, seed=20, shape=(24, 24, 16), **outside):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, seed), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9, **outside)
    obj.location = (-0.96, -0.96, -0.64)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    return obj, scene


def compare(obj, scene, tol=2 / 255):
    gpu_rgba, gpu_depth = helpers.render_frame()
    ref_rgba, ref_depth = helpers.reference_frame(obj, scene)
    assert_close(gpu_rgba, ref_rgba, tol=tol)
    return gpu_rgba, ref_rgba


def test_inside_style_inside_the_envelope(empty_scene, tmp_path):
    obj, scene = volume_scene(tmp_path, base_color=(0.9, 0.9, 0.9))
    inside = obj.data.mida.inside
    inside.base_color, inside.gamma, inside.range_low = (1.0, 0.2, 0.1), 0.5, 0.5
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.7)])
    gpu, ref = compare(obj, scene)
    # red inside the envelope, grey outside: the inside style is really used
    lit = gpu[..., 3] > 0.3
    redness = gpu[..., 0] - gpu[..., 2]
    assert redness[lit].max() > 0.3 and redness[lit].min() < 0.05


def test_carving_shows_the_background(empty_scene, tmp_path):
    """An empty inside range removes what the envelope encloses: rays through it see the background."""
    obj, scene = volume_scene(tmp_path, opacity=1.0)
    obj.data.mida.inside.range_low = obj.data.mida.inside.range_high = 0.5
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 3.0)])    # encloses the whole box
    gpu, ref = compare(obj, scene)
    assert not gpu.any()


def test_empty_outside_range_shows_only_the_enclosed(empty_scene, tmp_path):
    obj, scene = volume_scene(tmp_path, opacity=1.0)
    obj.data.mida.outside.range_low = obj.data.mida.outside.range_high = 0.0
    helpers.add_envelope(obj, [((0.2, 0.1, 0.0), 0.5)])
    gpu, ref = compare(obj, scene)
    lit = gpu[..., 3] > 0.01
    assert 0.02 < lit.mean() < 0.5


def test_negative_element_removes_its_region(empty_scene, tmp_path):
    obj, scene = volume_scene(tmp_path, opacity=1.0)
    obj.data.mida.outside.range_low = obj.data.mida.outside.range_high = 0.0
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.9)])
    whole, _ = compare(obj, scene)
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.9, True)])
    erased, _ = compare(obj, scene)
    assert whole[..., 3].max() > 0.5
    assert not erased.any()                  # the same ball subtracted: nothing left inside


def test_envelope_crossing_the_box_edge_and_surface(empty_scene, tmp_path):
    """A ball centred on a box corner, with its surface at half opacity: only the part in the box
    counts, and no surface is drawn where the envelope is cut open by the box."""
    obj, scene = volume_scene(tmp_path)
    obj.data.mida.inside.base_color = (0.1, 1.0, 0.2)
    helpers.add_envelope(obj, [((0.96, -0.96, 0.64), 0.9)], opacity=0.5)
    compare(obj, scene, tol=3 / 255)


def test_surface_is_shaded_and_in_depth_order(empty_scene, tmp_path):
    obj, scene = volume_scene(tmp_path, opacity=0.15)
    obj.data.mida.envelope_color = (1.0, 0.8, 0.2)
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.6), ((0.4, 0.3, 0.2), 0.4)], opacity=0.6)
    gpu, ref = compare(obj, scene, tol=3 / 255)
    _, depth = helpers.render_frame()
    assert (depth < 1e9).mean() > 0.2


def test_preview_element_is_classified_but_not_stored(empty_scene, tmp_path):
    from mida_paint.engine import preview
    obj, scene = volume_scene(tmp_path)
    obj.data.mida.inside.base_color = (1.0, 0.1, 0.1)
    obj.data.mida.inside.range_low = 0.45
    helpers.add_envelope(obj, [])
    before, _ = helpers.render_frame()
    preview.set_element(obj.name, (0.1, 0.0, 0.1), 0.6)
    try:
        left_out, _ = helpers.render_frame()       # final renders leave the viewport's preview out
        preview.include_in_final_renders = True
        during, _ = compare(obj, scene)
    finally:
        preview.include_in_final_renders = False
        preview.clear()
    assert np.allclose(left_out, before)
    after, _ = helpers.render_frame()
    assert np.abs(during - before).max() > 0.1
    assert np.allclose(after, before)
    assert len(obj.data.mida.envelope.data.elements) == 0


def test_screen_envelope_applies_along_the_whole_ray_and_stays_on_screen(empty_scene, tmp_path):
    import bpy
    obj, scene = volume_scene(tmp_path, base_color=(0.8, 0.8, 0.8))
    obj.data.mida.inside.base_color = (0.1, 0.3, 1.0)
    obj.data.mida.inside.range_low = 0.55
    stroke = scene.mida.screen_strokes.add()
    stroke.location, stroke.radius = (0.5, 0.5), 0.25
    scene.mida.screen_opacity = 0.2
    gpu, ref = compare(obj, scene)
    # the centre pixel's ray is inside the 2D envelope: blue; a corner pixel is not
    assert gpu[H // 2, W // 2, 2] > gpu[H // 2, W // 2, 0] + 0.1
    # move the camera: the 2D envelope stays at the frame centre
    scene.camera.location = (2.0, -2.4, 0.9)
    bpy.context.view_layer.update()
    moved, ref_moved = compare(obj, scene)
    assert moved[H // 2, W // 2, 2] > moved[H // 2, W // 2, 0] + 0.1
    scene.mida.show_envelope_edges = True
    edges, _ = helpers.render_frame()
    changed = np.abs(edges - moved).max(axis=-1) > 1e-4
    assert 0.0 < changed.mean() < 0.5        # the fill is gone, an outline remains


def test_gpu_bake_equals_numpy_field_and_adds_incrementally(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import envelope_gpu, render_engine
    from mida_paint.envelope import field
    obj, scene = volume_scene(tmp_path)
    obj.data.mida.envelope_resolution = 20
    rng = np.random.default_rng(5)
    balls = [(tuple(rng.uniform(-0.8, 0.8, 3)), float(rng.uniform(0.2, 0.6)), bool(rng.random() < 0.25))
             for _ in range(12)]
    env = helpers.add_envelope(obj, balls)
    mb = env.data
    for kind in ('CAPSULE', 'ELLIPSOID', 'CUBE', 'PLANE'):
        e = mb.elements.new(type=kind)
        e.co, e.radius = tuple(rng.uniform(-0.5, 0.5, 3)), 0.4
        e.size_x, e.size_y, e.size_z = 0.3, 0.5, 0.7
        e.rotation = tuple(rng.normal(size=4))
    read = {}

    def grab(color, depth):
        baked = next(iter(envelope_gpu.cached().values()))
        read["field"] = read_3d_texture(baked.texture, baked.grid.shape)
        read["shape"], read["adds"], read["full"] = baked.grid.shape, baked.element_adds, baked.full_bakes
    render_engine.CAPTURE_HOOKS.append(grab)
    try:
        with envelope_gpu.viewport_bakes():    # the viewport's path: final renders rebake exactly
            helpers.render_frame()
            first_adds = read["adds"]
            e = mb.elements.new(type='BALL')
            e.co, e.radius = (0.1, 0.1, 0.1), 0.3
            mb.update_tag()
            helpers.render_frame()
    finally:
        render_engine.CAPTURE_HOOKS.remove(grab)
    assert read["adds"] == first_adds + 1 and read["full"] == 0    # one element added, no rebake
    depsgraph = bpy.context.evaluated_depsgraph_get()
    from mida_paint.engine import snapshot, volume_cache
    entry = volume_cache.get(snapshot.volume_file(obj.data))
    env_data = snapshot.envelope_of(obj.evaluated_get(depsgraph).data.mida, obj.name, depsgraph)
    grid = field.FieldGrid(entry.grid.shape, np.array(obj.matrix_world) @ entry.grid.index_to_object, 20)
    expected = grid.bake(env_data.elements)
    gpu_field = read["field"]
    assert np.abs(expected).max() > 1.0
    assert np.allclose(gpu_field, expected, atol=1e-4)
    # moving an element is not an addition: full rebake
    mb.elements[0].co.x += 0.1
    mb.update_tag()
    helpers.render_frame_with(grab)
    assert read["full"] == 1


def read_3d_texture(texture, shape, fmt="R32F", channel=0):
    """One channel of a 3D texture (format fmt) as a numpy [i, j, k] array. GPUTexture.read()
    returns one layer of a 3D texture: copy the layers side by side into a 2D texture with a
    compute shader and read that (needs the engine's GPU context)."""
    import gpu
    fi, fj, fk = shape
    info = gpu.types.GPUShaderCreateInfo()
    info.image(0, fmt, "FLOAT_3D", "src", qualifiers={"READ"})
    info.image(1, "R32F", "FLOAT_2D", "dst", qualifiers={"WRITE"})
    info.push_constant("IVEC4", "dims")
    info.local_group_size(4, 4, 4)
    info.compute_source("""
void main() {
  ivec3 t = ivec3(gl_GlobalInvocationID);
  if (any(greaterThanEqual(t, dims.xyz))) { return; }
  imageStore(dst, ivec2(t.x, t.y + dims.y * t.z), vec4(imageLoad(src, t)[dims.w], 0.0, 0.0, 0.0));
}""")
    shader = gpu.shader.create_from_info(info)
    flat = gpu.types.GPUTexture((fk, fj * fi), format='R32F')
    shader.bind()
    shader.image("src", texture)
    shader.image("dst", flat)
    shader.uniform_int("dims", (fk, fj, fi, channel))
    gpu.compute.dispatch(shader, -(-fk // 4), -(-fj // 4), -(-fi // 4))
    data = np.asarray(flat.read(), np.float32).T.reshape(-1)     # Buffer strides, see engine/frame.py
    return data.reshape(fi, fj, fk)


@pytest.mark.parametrize("case", ["no_elements", "zero_radius", "deleted"])
def test_degenerate_envelopes_render_as_empty(empty_scene, tmp_path, case):
    import bpy
    obj, scene = volume_scene(tmp_path)
    plain, _ = helpers.render_frame()
    env = helpers.add_envelope(obj, [] if case == "no_elements" else [((0, 0, 0), 0.5)])
    obj.data.mida.inside.base_color = (1.0, 0.0, 0.0)
    if case == "zero_radius":
        env.data.elements[0].radius = 0.0
        env.data.update_tag()
    if case == "deleted":
        # the user's delete (X): the object leaves the scene, the pointer keeps it alive
        bpy.ops.object.select_all(action='DESELECT')
        env.select_set(True)
        bpy.context.view_layer.objects.active = env
        assert bpy.ops.object.delete() == {'FINISHED'}
    out, _ = helpers.render_frame()
    assert np.allclose(out, plain, atol=1e-6)


def test_envelopes_get_their_own_family_and_a_resolution_in_volume_units(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import envelope_data
    from mida_paint.operators import envelope_ops
    obj, scene = volume_scene(tmp_path)
    obj.scale = (0.01, 0.01, 0.01)                 # a scan in millimetres shown in metres
    other = helpers.add_volume(obj.data.filepath, name="Volume.001")
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mida.envelope_add() == {'FINISHED'}
    bpy.context.view_layer.objects.active = other
    assert bpy.ops.mida.envelope_add() == {'FINISHED'}
    first, second = obj.data.mida.envelope, other.data.mida.envelope
    assert first.type == second.type == 'META' and first.parent == obj
    assert "." not in first.name and "." not in second.name
    assert envelope_data.family_name(first.name) != envelope_data.family_name(second.name)
    # the polygonisation step is in the envelope's (the volume's) units: a 48th of the box
    box = 24 * 0.08
    assert first.data.resolution == pytest.approx(box / 48, rel=1e-3)
    # adding again keeps the existing envelope; clear removes every element in one step
    bpy.context.view_layer.objects.active = obj
    helpers.add_envelope(obj, [((0, 0, 0), 0.005)])
    assert bpy.ops.mida.envelope_add() == {'FINISHED'} and obj.data.mida.envelope == first
    assert bpy.ops.mida.envelope_clear() == {'FINISHED'} and len(first.data.elements) == 0


def test_surface_and_transparent_layers_interleave_in_depth_order(empty_scene, tmp_path):
    """A half-transparent cube inside the volume cuts through the envelope: the march meets
    surface crossings and mesh layers in one depth order, as the reference does."""
    from mida_paint.engine import snapshot, volume_cache, render_engine
    from mida_paint.envelope import field
    from mida_paint.reference import mida
    import bpy
    from test_meshes import add_cube, cube_layers, compare as compare_meshes
    obj, scene = volume_scene(tmp_path, opacity=0.3)
    obj.data.mida.inside.base_color = (0.1, 1.0, 0.2)
    helpers.add_envelope(obj, [((0.2, 0.0, 0.0), 0.5)], opacity=0.5)
    rgba = (1.0, 0.3, 0.1, 0.5)
    add_cube((0.1, -0.1, 0.1), 0.6, rgba)
    gpu, _ = helpers.render_frame()
    meshes, hit = cube_layers(scene, (0.1, -0.1, 0.1), 0.6, rgba)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    entry = volume_cache.get(snapshot.volume_file(obj.data))
    settings = obj.evaluated_get(depsgraph).data.mida
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    env = snapshot.envelope_of(settings, obj.name, depsgraph, final_render=True)
    grid = field.FieldGrid(entry.grid.shape, index_to_world, env.resolution)
    envelope = mida.EnvelopeInput(grid.bake(env.elements), env.threshold, env.color, env.opacity)
    ref, _ = mida.render_volume(entry.grid.values, index_to_world, settings.outside.to_style(),
                                (entry.grid.value_min, entry.grid.value_max), view, proj, full, rect,
                                inside=settings.inside.to_style(), envelope=envelope, meshes=meshes)
    assert 0.05 < hit.mean() < 0.8
    compare_meshes(gpu, ref, hit)


def test_classification_is_the_field_sign_away_from_the_crossings():
    """The surface is the classification boundary, and both follow the field: a sample is classified
    as the field's sign at its position except within one search step of a crossing."""
    from mida_paint.envelope import field
    from mida_paint.reference import mida
    shape = (40, 40, 40)
    grid = field.FieldGrid(shape, np.eye(4), 20)
    rng = np.random.default_rng(4)
    centres, radii = rng.uniform(5, 35, (6, 3)), rng.uniform(6, 12, 6)
    n = len(radii)
    elements = field.make_elements(np.eye(4), centres, np.tile([1.0, 0, 0, 0], (n, 1)), radii, np.full(n, 2.0),
                                   np.full(n, field.BALL), np.ones((n, 3)), np.zeros(n, bool))
    values = grid.bake(elements).astype(np.float64)
    field_at = lambda p: mida.trilinear(values, (p + 0.5) * 20 / 40 - 0.5)
    o = rng.uniform(-0.5, 39.5, (300, 3))
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o -= 60 * d
    t_enter, t_exit = mida.box_interval(o, d, -0.5, 39.5)
    keep = t_enter < t_exit
    o, d, t_enter, t_exit = o[keep], d[keep], t_enter[keep], t_exit[keep]
    h = mida.field_search_step(np.eye(4), shape, grid.shape, 1.0)
    assert h == 2.0
    start, crossings = mida.envelope_crossings(field_at, 0.6, o, d, t_enter, t_exit, h)
    assert np.isfinite(crossings).sum() > 100
    t = t_enter[:, None] + np.linspace(0, 1, 200)[None, :] * (t_exit - t_enter)[:, None]
    inside = start[:, None] ^ (np.sum(crossings[:, None, :] < t[..., None], axis=-1) % 2 == 1)
    sign = field_at((o[:, None, :] + t[..., None] * d[:, None, :]).reshape(-1, 3)).reshape(t.shape) > 0.6
    near = np.min(np.abs(t[..., None] - crossings[:, None, :]), axis=-1) < h
    # elsewhere they differ only on features thinner than the search step along the ray (a ray
    # grazing a ball), which the surface and the classification both leave out
    wrong = (inside != sign) & ~near
    for ray, col in zip(*np.nonzero(wrong)):
        a = b = col
        while a > 0 and wrong[ray, a - 1]:
            a -= 1
        while b < t.shape[1] - 1 and wrong[ray, b + 1]:
            b += 1
        assert t[ray, b] - t[ray, a] < h
    assert (inside != sign).mean() < 0.01
