"""The paint operators through execute() with explicit arguments (invoke/modal need a window)."""

import math

import numpy as np
import pytest

import helpers
from test_painting import look_at, perspective, sphere_phantom

from mida_paint.envelope import field


@pytest.fixture
def sphere_volume(empty_scene, tmp_path):
    import bpy
    vol, c, radius = sphere_phantom(n=40, radius=12.0, noise=0.05)
    path = helpers.write_vdb(tmp_path / "sphere.vdb", vol.astype(np.float32), voxel_size=(0.05,) * 3)
    obj = helpers.add_volume(path, low=0.5, high=2.0)
    obj.location = tuple(-19.5 * 0.05 for _ in range(3))     # sphere centre (voxel 19.5) at the world origin
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    return obj


def envelope(volume_obj):
    from mida_paint.engine import envelope_data
    return envelope_data.envelope_of(volume_obj)


def stroke(points):
    from mida_paint.paint.operators import stroke_entry
    return [stroke_entry(location=p, radius=r) for p, r in points]


def test_stroke_operator_adds_elements_every_spacing(sphere_volume):
    import bpy
    path = [((x, 0.0, 0.0), 0.2) for x in np.linspace(-0.5, 0.5, 11)]       # 1.0 long, radius 0.2
    assert bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=stroke(path), spacing=0.25) == {'FINISHED'}
    env = envelope(sphere_volume)
    assert len(env.data.elements) == 21                 # every 0.05 = a quarter of the radius
    world = [np.array(env.matrix_world) @ np.append(e.co, 1.0) for e in env.data.elements]
    assert np.allclose(world[0][:3], (-0.5, 0, 0)) and np.allclose(world[-1][:3], (0.5, 0, 0))
    # 0.2 is the enclosed radius: the element is larger by 1 / sqrt(1 - (threshold / stiffness)^(1/3))
    expected = 0.2 / math.sqrt(1 - (0.6 / 2.0) ** (1 / 3))
    assert env.data.elements[0].radius * env.matrix_world.to_scale()[0] == pytest.approx(expected, rel=1e-6)
    assert 'UNDO' in bpy.types.MIDA_OT_paint_stroke.bl_options   # each stroke is one undo step


def test_click_places_one_element_and_the_negative_brush_erases(sphere_volume):
    import bpy
    from mida_paint.engine import snapshot
    bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=stroke([((0.0, 0.0, 0.0), 0.4)]))
    bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=stroke([((0.0, 0.0, 0.0), 0.4)]), negative=True)
    env = envelope(sphere_volume)
    assert len(env.data.elements) == 2 and env.data.elements[1].use_negative
    depsgraph = bpy.context.evaluated_depsgraph_get()
    els = snapshot.envelope_of(sphere_volume.evaluated_get(depsgraph).data.mida, sphere_volume.name,
                               depsgraph).elements
    assert abs(field.field(els, [[0.0, 0.0, 0.0], [0.2, 0.1, 0.0]])).max() < 1e-6


def test_flat_brush_aligns_with_the_surface_normal(sphere_volume):
    import bpy
    normal = np.array([0.0, 0.6, 0.8])
    from mida_paint.paint.operators import stroke_entry
    point = stroke_entry(location=normal * 0.6, normal=normal, radius=0.2)
    sphere_volume.rotation_euler = (0.3, 0.0, 0.4)        # the envelope's space is rotated too
    bpy.context.view_layer.update()
    bpy.ops.mida.paint_stroke(mode='SURFACE', stroke=[point], flat=True, height=0.25)
    env = envelope(sphere_volume)
    e = env.data.elements[0]
    assert e.type == 'ELLIPSOID' and e.size_z == pytest.approx(0.25)
    local_z = field.quaternion_matrix(np.array(tuple(e.rotation))) @ np.array([0, 0, 1.0])
    world_z = np.array(env.matrix_world.to_3x3().normalized()) @ local_z
    assert np.allclose(world_z / np.linalg.norm(world_z), normal, atol=1e-5)


def test_screen_mode_adds_2d_strokes(sphere_volume):
    import bpy
    from mida_paint.paint.operators import stroke_entry
    points = [stroke_entry(frame=(u, 0.5), radius=0.1) for u in np.linspace(0.3, 0.7, 5)]
    assert bpy.ops.mida.paint_stroke(mode='SCREEN', stroke=points, spacing=0.5) == {'FINISHED'}
    strokes = bpy.context.scene.mida.screen_strokes
    assert len(strokes) == 9 and tuple(strokes[0].location) == pytest.approx((0.3, 0.5))


def test_tip_free_hand_default_depth_and_surface_pick(sphere_volume):
    from mida_paint.paint import pick
    brush = type("Brush", (), dict(mode='FREEHAND', use_scene_radius=False, radius=10, scene_radius=0.1,
                                   depth=0.0, penetration=0.0))()
    view = look_at((0.0, -5.0, 0.0), (0.0, 0.0, 0.0))
    proj = perspective(40, 1.0, 0.1, 100)
    tip = pick.tip_for_view(sphere_volume, (100, 100), brush, view, proj, 200, 200)
    location, radius = tip.location, tip.radius
    # box spans y = -1 .. 1: the tip is in front of it by about its own radius, on the view axis
    assert -1.0 - 1.1 * radius < location[1] < -1.0 - 0.9 * radius
    assert abs(location[0]) < 1e-6 and abs(location[2]) < 1e-6
    brush.mode, brush.penetration = 'SURFACE', 0.1
    tip = pick.tip_for_view(sphere_volume, (100, 100), brush, view, proj, 200, 200)
    location, radius, normal = tip.location, tip.radius, tip.normal
    # the sphere's surface faces the camera at y = -0.6 (radius 12 voxels of 0.05); the tip is 0.1 below it
    assert location[1] == pytest.approx(-0.6 + 0.1, abs=0.025 + 1e-3)
    assert normal @ np.array([0, -1.0, 0]) > math.cos(math.radians(5))
    # depth cue: the footprint where the tip sphere enters the surface
    centre, foot_normal, foot_radius = tip.cursor.footprint
    assert centre[1] == pytest.approx(-0.6, abs=0.025)
    assert foot_radius == pytest.approx(math.sqrt(radius ** 2 - 0.1 ** 2))


def test_envelope_to_mesh_and_range_eyedropper(sphere_volume):
    import bpy
    bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=stroke([((0.0, 0.0, 0.0), 0.4)]))
    assert bpy.ops.mida.envelope_to_mesh() == {'FINISHED'}
    mesh_obj = [o for o in bpy.data.objects if o.type == 'MESH'][0]
    verts = np.array([mesh_obj.matrix_world @ v.co for v in mesh_obj.data.vertices])
    # the stroke radius is what the ball encloses: Blender's own polygonised surface is there
    assert np.median(np.linalg.norm(verts, axis=1)) == pytest.approx(0.4, rel=0.05)
    assert bpy.ops.mida.pick_range(location=(0.0, 0.0, 0.0)) == {'FINISHED'}
    style = sphere_volume.data.mida.outside
    assert style.range_low < 1.0 < style.range_high
    assert style.range_high - style.range_low < 1.0


def test_the_picks_see_what_each_region_draws(sphere_volume):
    """The brush's surface pick, Pick Range and the Grow Label click (pick.first_visible, and the
    tip through the same visibility) ask the mode registry what a region draws, not its range. A
    ray along +y meets the sphere (values 1 inside, noise 0.05 in the air) at y = -0.6; the box
    starts at y = -1."""
    import bpy
    from mida_paint.paint import pick
    settings = sphere_volume.data.mida
    entry, index_to_world = pick.volume_geometry(sphere_volume)

    def hit_y():
        point = pick.first_visible(sphere_volume, entry.grid.values, index_to_world, np.array([0.0, -5.0, 0.0]),
                                   np.array([0.0, 1.0, 0.0]), 10.0)
        return None if point is None else point[1]

    assert hit_y() == pytest.approx(-0.6, abs=0.03)                   # MIDA, range 0.5 .. 2
    settings.outside.range_low, settings.outside.range_high = -1.0, 2.0
    assert hit_y() < -0.95                                            # a range that holds the air
    # an isosurface draws its iso value and above, whatever its range
    settings.outside.mode, settings.outside.iso_value = 'iso', 0.5
    assert hit_y() == pytest.approx(-0.6, abs=0.03)
    settings.outside.iso_value = 1.5                                  # above every value: nothing
    assert hit_y() is None
    # DVR with a ramp transparent up to 0.35 (0.45 of the range -1 .. 2), opaque from 0.65
    settings.outside.mode = 'dvr'
    settings.outside.set_ramp([(0.0, 1, 1, 1, 0.0), (0.45, 1, 1, 1, 0.0), (0.55, 1, 1, 1, 1.0),
                               (1.0, 1, 1, 1, 1.0)])
    assert hit_y() == pytest.approx(-0.6, abs=0.05)
    # a Hidden inside region in front of the sphere (a ball enclosing 0.3 at y = -0.6) is looked
    # through: the pick meets the sphere where the ball ends, at y = -0.3, and so does the brush tip
    settings.outside.mode = settings.inside.mode = 'mida'
    settings.outside.range_low = 0.5
    helpers.add_envelope(sphere_volume, [((0.0, -0.6, 0.0), field.element_radius(0.3, 0.6, 2.0))])
    assert hit_y() == pytest.approx(-0.6, abs=0.03)                   # drawn as the outside is
    settings.inside.mode = 'hidden'
    assert hit_y() == pytest.approx(-0.3, abs=0.01)
    brush = type("Brush", (), dict(mode='SURFACE', use_scene_radius=True, radius=10, scene_radius=0.1,
                                   depth=0.0, penetration=0.0))()
    view, proj = look_at((0.0, -5.0, 0.0), (0.0, 0.0, 0.0)), perspective(40, 1.0, 0.1, 100)
    tip = pick.tip_for_view(sphere_volume, (100, 100), brush, view, proj, 200, 200)
    assert tip.location[1] == pytest.approx(-0.3, abs=0.01)
