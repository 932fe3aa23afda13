"""Shadows and ambient occlusion (issue 19.1, 19.5): the illumination volume the GPU builds against its
numpy twin (reference/illumination.py) and against closed forms (a homogeneous slab's transmittance
exp(-sigma L) under a sun, volumetric obscurance in a homogeneous medium), and in frames: a plate
between the sun and a floor leaves the floor dark, a window carved into the plate (its inside region
Hidden) lets the light through; camera moves reuse the volume, a style change rebuilds it; the defaults
leave the frames as they were."""

import math

import bpy
import numpy as np
import pytest

import helpers
from test_envelope_render import read_3d_texture
from test_gpu_vs_reference import smooth_random
from test_shading import add_light

from mida_paint import modes
from mida_paint.engine import illumination, snapshot, volume_cache
from mida_paint.envelope import field
from mida_paint.reference import illumination as twin, mida
from mida_paint.reference.style import Light, RegionStyle

W, H = 32, 24
TOL = 2e-4          # float32 against float64 over a sweep of a few dozen slices


def captured_illumination(obj):
    """Render a frame; returns (frame, {"light": (m..., 4), "extinction": (m..., 2)}) as the GPU built them."""
    read = {}

    def grab(color, depth):
        found = next(iter(illumination.cached().values()))
        read["light"] = np.stack([read_3d_texture(found.texture, found.grid, "RGBA32F", c) for c in range(4)], -1)
        read["extinction"] = np.stack([read_3d_texture(found.extinction, found.grid, "RG32F", c)
                                       for c in range(2)], -1)
        read["builds"] = found.builds
    frame, _ = helpers.render_frame_with(grab)
    return frame, read


def twin_of(obj, labels=None, cutters=()):
    """The twin's illumination volume from what the engine was given: the voxels, the styles' media,
    the regions (the envelope's numpy bake, or a label mask), the lights, the AO radii."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    settings = obj.evaluated_get(depsgraph).data.mida
    outside, inside = settings.outside.to_style(), settings.inside.to_style()
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    voxel_edge = float(np.linalg.norm(index_to_world[:3, :3], axis=0).min())
    tables, params = modes.extinction_rows(outside, inside, voxel_edge)
    inside_at = None
    env = snapshot.envelope_of(settings, obj.name, depsgraph, final_render=True)
    if env is not None:
        grid = field.FieldGrid(entry.grid.shape, index_to_world, env.resolution)
        lookup = mida._field_lookup(mida.EnvelopeInput(grid.bake(env.elements), env.threshold),
                                    np.array(entry.grid.shape, np.float64))
        inside_at = lambda p: lookup(p) > env.threshold
    elif labels is not None:
        inside_at = mida.label_lookup(labels)
    lights = illumination.shadowed_lights((outside, inside), snapshot.take(depsgraph).lights)
    return twin.illumination(entry.grid.values, index_to_world, tables, params, lights,
                             illumination.occlusion_radii((outside, inside)), inside_at,
                             cutters=cutters), (outside, inside)


def scene(tmp_path, shape=(24, 16, 16), seed=4, **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, seed), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9, **style)
    obj.location = (-1.0, -0.8, -0.6)
    helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.5))
    return obj


LIT = dict(mode="dvr", shade=True, light_source='SCENE', absorption=8.0, shadow_strength=1.0)


@pytest.mark.parametrize("case", ["sun", "soft-sun", "point-outside", "point-inside", "spot-gradient", "ao"])
def test_the_gpu_volume_matches_its_twin(empty_scene, tmp_path, case):
    style = dict(LIT)
    if case == "spot-gradient":
        style.update(gradient_opacity=0.7)
    if case == "ao":
        style.update(shadow_strength=0.0, ao_strength=1.0, ao_radius=0.25)
    obj = scene(tmp_path, **style)
    if case in ("sun", "soft-sun", "ao"):
        add_light('SUN', (0, 0, 0), 2.0, target=(0.7, 0.3, -1.0), angle=0.3 if case == "soft-sun" else 0.0)
    if case == "point-outside":
        add_light('POINT', (0.4, 1.9, 0.8), 200.0, shadow_soft_size=0.2)
        add_light('SUN', (0, 0, 0), 1.0, target=(-1.0, 0.2, -0.3))       # a second channel, another axis
    if case == "point-inside":
        add_light('POINT', (0.07, -0.13, 0.03), 50.0, shadow_soft_size=0.0)    # not on a texel plane
    if case == "spot-gradient":
        add_light('SPOT', (2.0, -1.0, 1.0), 300.0, spot_size=1.2)
    _, gpu = captured_illumination(obj)
    expected, (outside, _) = twin_of(obj)
    assert gpu["light"].shape == expected.shape
    assert np.allclose(gpu["extinction"][..., 0], twin.extinction_volume(
        volume_cache.get(snapshot.volume_file(obj.data)).grid.values, expected.shape[:3],
        *modes.extinction_rows(outside, outside, 0.1))[0], rtol=1e-5, atol=1e-4)
    err = np.abs(gpu["light"] - expected)
    assert err.max() <= TOL, f"max error {err.max():.2e} at {np.unravel_index(err.argmax(), err.shape)}"
    channel = 3 if case == "ao" else 0
    assert expected[..., channel].min() < 0.8 and expected[..., channel].max() > 0.95   # not a constant


def test_a_window_in_the_envelope_lets_light_through_and_hidden_casts_nothing(empty_scene, tmp_path):
    obj = scene(tmp_path, **LIT)
    obj.data.mida.inside.mode = "hidden"
    helpers.add_envelope(obj, [((0.0, 0.0, 0.3), 0.35)])
    add_light('SUN', (0, 0, 3), 2.0, target=(0.0, 0.0, -1.0))
    _, gpu = captured_illumination(obj)
    expected, _ = twin_of(obj)
    assert np.abs(gpu["light"] - expected).max() <= TOL
    inside = gpu["extinction"][..., 1] > 0.5
    assert inside.any() and np.all(gpu["extinction"][..., 0][inside] == 0.0)
    # straight down the window's axis, below it, more light than beside it at the same depth
    column, beside = gpu["light"][10, 8, :, 0], gpu["light"][2, 2, :, 0]
    assert column[0] > beside[0] + 0.2


@pytest.mark.parametrize("kind", ["hiding_plane", "inside_box"])
def test_cutters_cut_the_medium_away_and_reshape_its_regions(empty_scene, tmp_path, kind):
    """A plane hiding the volume's upper part casts no shadow: the light below the cut is what a volume
    without that part lets through, as the twin says; an INSIDE box whose style is hidden lets the light
    through it (its medium is the hidden style's: none)."""
    import math
    from test_cutters import add_cutter, frame_cutters
    obj = scene(tmp_path, **LIT)
    add_light('SUN', (0, 0, 3), 2.0, target=(0.0, 0.0, -1.0))          # straight down the volume's k axis
    _, uncut = captured_illumination(obj)
    if kind == "hiding_plane":      # the arrow (the side kept) points down: z above 0.3 is cut away
        add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, 0.3), rotation=(math.pi, 0.0, 0.0))
    else:
        obj.data.mida.inside.mode = "hidden"
        add_cutter(obj, 'CUBE', 0.35, location=(0.0, 0.0, 0.5), action='INSIDE')
    _, gpu = captured_illumination(obj)
    expected, _ = twin_of(obj, cutters=frame_cutters(obj))
    err = np.abs(gpu["light"] - expected).max()
    assert err <= TOL, f"max error {err:.2e}"
    below = gpu["light"][..., :4, 0]          # the lowest slices, under the cut part
    assert below.mean() > 1.2 * uncut["light"][..., :4, 0].mean(), "less in the way: more light below"
    if kind == "hiding_plane":
        # texels above the plane hold no medium, and light reaches the cut face undimmed
        top = gpu["extinction"][..., -3:, 0]
        assert np.all(top == 0.0) and uncut["extinction"][..., -3:, 0].max() > 0.0


def test_labels_as_the_inside_region(empty_scene, tmp_path):
    obj = scene(tmp_path, **LIT)
    mask = np.zeros((24, 16, 16), bool)
    mask[6:14, 4:12, 4:12] = True
    obj.data.mida.inside.mode = "hidden"
    from test_label_regions import add_label
    add_label(obj, mask, "Box")
    obj.data.mida.region_source = 'LABELS'
    add_light('SUN', (0, 0, 3), 2.0, target=(0.3, 0.2, -1.0))
    _, gpu = captured_illumination(obj)
    expected, _ = twin_of(obj, labels=mask)
    assert np.array_equal(gpu["extinction"][..., 1] > 0.5, mask)
    assert np.abs(gpu["light"] - expected).max() <= TOL


def test_a_homogeneous_slab_transmits_exp_minus_sigma_length(empty_scene, tmp_path):
    """DVR at a constant value: sigma = absorption x ramp opacity; a sun along -k leaves exp(-sigma L) at
    depth L below the slab's first texel, along an oblique sun exp(-sigma L / cos)."""
    values = np.full((16, 16, 24), 0.5, np.float32)      # whole leaves of 8: the grid is the array
    path = helpers.write_vdb(tmp_path / "slab.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.0, high=1.0, **dict(LIT, absorption=2.0))
    helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.5))
    add_light('SUN', (0, 0, 3), 2.0, target=(0.0, 0.0, -1.0))
    add_light('SUN', (0, 0, 0), 2.0, target=(0.0, 0.5, -1.0))
    _, gpu = captured_illumination(obj)
    sigma = 2.0 * 0.5                                          # the default ramp: opacity f at f = 0.5
    assert np.allclose(gpu["extinction"][..., 0], sigma, rtol=1e-5)
    depth = (23 - np.arange(24)) * 0.1                         # from the top texel's centre
    assert np.allclose(gpu["light"][8, 8, :, 0], np.exp(-sigma * depth), rtol=1e-4)
    cos = 1.0 / math.sqrt(1.25)
    # the oblique ray leaves the slab's side for texels near it: look at those its light reaches from the top
    k = np.arange(14, 24)
    assert np.allclose(gpu["light"][8, 13, k, 1], np.exp(-sigma * depth[k] / cos), rtol=1e-4)


def test_occlusion_in_a_homogeneous_medium_is_volumetric_obscurance(empty_scene, tmp_path):
    values = np.full((24, 24, 24), 0.5, np.float32)
    path = helpers.write_vdb(tmp_path / "fog.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.0, high=1.0, mode="dvr", shade=True, absorption=4.0,
                             ao_strength=1.0, ao_radius=0.3)
    helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.5))
    _, gpu = captured_illumination(obj)
    ao = gpu["light"][..., 3]
    sigma = 4.0 * 0.5
    occupancy = 1.0 - math.exp(-sigma * 0.3)
    assert np.allclose(ao[3:-3, 3:-3, 3:-3], math.exp(-sigma * 0.3), atol=1e-5)     # 1 - occupancy
    # at a face 3 of the box's 7 slabs lie outside, at a corner (4/7)^3 of it lies inside: less occluded
    assert np.isclose(ao[0, 12, 12], 1.0 - occupancy * 4 / 7, atol=1e-5)
    assert np.isclose(ao[0, 0, 0], 1.0 - occupancy * (4 / 7) ** 3, atol=1e-5)
    assert np.all(gpu["light"][..., :3] == 1.0)                # no shadowed light


def plate_scene(tmp_path, **style):
    """A plate above a floor, iso surfaces, a sun straight down, the camera between them looking at the
    floor: without shadows the floor's top is lit, with them it lies in the plate's shadow."""
    values = np.zeros((24, 24, 24), np.float32)
    values[:, :, 17:20] = 1.0
    values[:, :, 2:5] = 1.0
    path = helpers.write_vdb(tmp_path / "plates.vdb", values, voxel_size=(0.1,) * 3, origin=(-1.2, -1.2, -1.2))
    obj = helpers.add_volume(path, low=0.0, high=1.0, mode="iso", iso_value=0.5, light_source='SCENE',
                             ambient=0.2, diffuse=0.8, specular=0.0, **style)
    helpers.setup_render(W, H)
    helpers.add_camera((3.2, 0.0, -0.1), target=(0.0, 0.0, -0.9))
    add_light('SUN', (0, 0, 3), 1.0, angle=0.0).rotation_euler = (0.0, 0.0, 0.0)     # a point sun straight down
    return obj


def test_a_plate_shades_the_floor_and_a_window_lets_the_sun_in(empty_scene, tmp_path):
    obj = plate_scene(tmp_path)
    plain, _ = helpers.render_frame()
    obj.data.mida.outside.shadow_strength = 1.0
    shadowed, _ = helpers.render_frame()
    lit = plain[..., 0] > 0.9                # the floor's top, lit straight down: ambient + diffuse
    assert lit.sum() > 20
    assert np.all(shadowed[..., 0][lit] < 0.2 + 0.8 * 0.002)      # ambient alone: the plate is opaque
    obj.data.mida.outside.shadow_strength = 0.5
    half, _ = helpers.render_frame()
    assert np.allclose(half[..., 0][lit], 0.2 + 0.8 * 0.5, atol=0.01)
    obj.data.mida.outside.shadow_strength = 1.0
    obj.data.mida.inside.mode = "hidden"
    obj.data.mida.inside.iso_value = 0.5
    helpers.add_envelope(obj, [((0.0, 0.0, 0.6), 0.45)])          # through the plate only
    window, _ = helpers.render_frame()
    through = lit & (window[..., 0] > 0.9)
    assert 3 <= through.sum() < lit.sum()                           # a patch of sun on the floor
    helpers.save_png_if_asked("plates_window", window)


def test_camera_moves_reuse_the_volume_and_a_style_change_rebuilds_it(empty_scene, tmp_path):
    obj = scene(tmp_path, **LIT)
    add_light('SUN', (0, 0, 3), 2.0, target=(0.7, 0.3, -1.0))
    _, first = captured_illumination(obj)
    bpy.context.scene.camera.location.x += 0.3
    _, moved = captured_illumination(obj)
    assert first["builds"] == moved["builds"] == 1
    obj.data.mida.outside.absorption = 3.0
    _, changed = captured_illumination(obj)
    assert changed["builds"] == 2 and not np.allclose(changed["light"], first["light"])


def test_defaults_compile_nothing_in_and_shadows_need_scene_lights():
    style = RegionStyle(mode="dvr", shade=True)
    assert "WITH_ILLUMINATION" not in modes.features((style, style))
    assert "WITH_ILLUMINATION" not in modes.features((RegionStyle(mode="dvr", shade=True, shadow_strength=1.0),))
    assert "WITH_ILLUMINATION" in modes.features((RegionStyle(mode="dvr", shade=True, shadow_strength=1.0,
                                                              light_source="SCENE"),))
    assert "WITH_ILLUMINATION" in modes.features((RegionStyle(mode="iso", ao_strength=0.5),))
    assert "WITH_ILLUMINATION" not in modes.features((RegionStyle(mode="dvr", ao_strength=0.5),))  # unshaded
    packed = modes.pack_region("outside", RegionStyle(mode="iso", ao_strength=0.5, shadow_strength=0.7), (0, 1))
    assert packed["outside_illumination"] == [0.0, 0.5, 0.0, 0.0]      # shadows from the headlight: none


def test_each_mode_absorbs_as_it_draws():
    """The media against each mode's own opacity: DVR's absorption x ramp opacity, MIDA's and the
    isosurface's opacity per voxel edge, MIP and Hidden nothing."""
    edge = 0.1
    dvr = RegionStyle(mode="dvr", low=0.2, high=0.6, absorption=7.0)
    tables, params = modes.extinction_rows(dvr, RegionStyle(mode="mip"), edge)
    assert tables.shape == (2, 1, 256) and np.allclose(tables[0, 0], 7.0 * np.linspace(0, 1, 256), rtol=1e-6)
    assert np.allclose(params[0], [0.2, 2.5, 0.0, 0.0]) and not tables[1].any()
    tables, params = modes.extinction_rows(RegionStyle(mode="mida", opacity=0.5),
                                           RegionStyle(mode="iso", iso_value=0.4, opacity=1.0), edge)
    assert np.allclose(tables[0, 0, -1], -math.log(0.5) / edge, rtol=1e-6)
    assert np.allclose(tables[1], math.log(1024) / edge, rtol=1e-6) and params[1][2] == tables[1, 0, 0]
    tables, _ = modes.extinction_rows(RegionStyle(mode="dvr", absorption=1.0, gradient_opacity=1.0),
                                      RegionStyle(mode="hidden"), edge)
    assert tables.shape[1] == 64 and tables[0, 0, -1] == 0.0 and np.isclose(tables[0, -1, -1], 1.0)
    assert not tables[1].any()


def test_a_bricked_volume_builds_the_same_medium_brick_by_brick(empty_scene, tmp_path):
    """Each brick's dispatch writes the texels whose sample it holds: the same volume as one texture
    (the gradient, which is not needed here, would read past a brick's edge)."""
    from test_bricks import largest_texture
    obj = scene(tmp_path, shape=(40, 32, 32), **LIT)
    add_light('SUN', (0, 0, 0), 2.0, target=(0.6, -0.3, -1.0))
    _, one = captured_illumination(obj)
    illumination.release()                 # the same content: built again, from the bricks
    with largest_texture(texture_bytes=45056):
        _, bricked = captured_illumination(obj)
        from mida_paint.engine import volume_bricks
        entry = volume_cache.get(snapshot.volume_file(obj.data))
        assert volume_bricks.plan_for(entry, 'R32F').count > 1
    assert bricked["builds"] == 1
    assert np.allclose(bricked["extinction"], one["extinction"], rtol=1e-5, atol=1e-5)
    assert np.allclose(bricked["light"], one["light"], atol=1e-5)
    expected, _ = twin_of(obj)
    assert np.abs(bricked["light"] - expected).max() <= TOL


def test_a_mesh_casts_its_shadow_onto_the_volume(empty_scene, tmp_path):
    """An opaque plane mesh over half the floor, a sun straight down: the meshes' surfaces join the
    medium (engine/illumination.py mesh_medium, volume/occupancy.py), the GPU volume as the twin says,
    the floor under the plane in its shadow and the other half lit; a camera move reuses the volume,
    moving the mesh rebuilds it."""
    values = np.zeros((24, 24, 24), np.float32)
    values[:, :, 2:5] = 1.0
    values[:, :, 23] = 1e-3             # below the iso value: the box reaches up past the plane
    path = helpers.write_vdb(tmp_path / "floor.vdb", values, voxel_size=(0.1,) * 3, origin=(-1.2, -1.2, -1.2))
    obj = helpers.add_volume(path, low=0.0, high=1.0, mode="iso", iso_value=0.5, light_source='SCENE',
                             ambient=0.2, diffuse=0.8, specular=0.0, shadow_strength=1.0)
    helpers.setup_render(W, H)
    helpers.add_camera((2.2, 0.0, 0.3), target=(-0.4, 0.0, -0.9))      # under the plane, down at the floor
    add_light('SUN', (0, 0, 3), 1.0, angle=0.0).rotation_euler = (0.0, 0.0, 0.0)
    bpy.ops.mesh.primitive_plane_add(size=1.2, location=(-0.6, 0.0, 0.5))
    plane = bpy.context.active_object
    frame, gpu = captured_illumination(obj)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    snap = snapshot.take(depsgraph)
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    grid = illumination.grid_shape(entry.grid.shape)
    t2w = index_to_world @ illumination.texel_to_index(entry.grid.shape, grid)
    meshes_sigma = illumination.mesh_medium(snap.meshes, t2w, grid).sigma
    style = obj.data.mida.outside.to_style()
    tables, params = modes.extinction_rows(style, style, 0.1)
    expected = twin.illumination(entry.grid.values, index_to_world, tables, params,
                                 illumination.shadowed_lights((style, style), snap.lights), (0.0, 0.0),
                                 meshes_sigma=meshes_sigma)
    assert np.abs(gpu["light"] - expected).max() <= TOL
    # above the floor's top (k = 5): under the plane (x < 0) the sun is gone, beside it not
    assert gpu["light"][3, 12, 5, 0] < 0.01 and gpu["light"][20, 12, 5, 0] > 0.99
    assert gpu["light"][3, 12, 22, 0] > 0.99                       # above the plane: lit
    plane.hide_render = True
    plain, _ = helpers.render_frame()
    helpers.save_png_if_asked("mesh_shadow", frame)
    helpers.save_png_if_asked("mesh_shadow_hidden", plain)
    lit, shadowed = plain[..., 0] > 0.9, frame[..., 0] > 0.9
    assert lit.sum() > 20 and 0.2 * lit.sum() < shadowed.sum() < 0.8 * lit.sum()
    plane.hide_render = False
    plane.visible_shadow = False                    # Object > Visibility > Shadow off: it casts nothing
    off, _ = captured_illumination(obj)
    assert np.array_equal(off[..., 3], frame[..., 3]) and (off[..., 0] > 0.9).sum() == lit.sum()
    plane.visible_shadow = True
    _, again = captured_illumination(obj)
    bpy.context.scene.camera.location.y += 0.3
    _, moved = captured_illumination(obj)
    assert moved["builds"] == again["builds"] and np.array_equal(moved["light"], gpu["light"])
    plane.location.x += 0.4
    _, rebuilt = captured_illumination(obj)
    assert rebuilt["builds"] == again["builds"] + 1 and rebuilt["light"][3, 12, 5, 0] > 0.99
