"""Fly-through cameras and style sweeps: the bpy-free paths (closed forms) and the operators
(framing checked through Blender's own camera projection)."""

import math

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random


# -- bpy-free -------------------------------------------------------------------------------

def test_easing_ends_monotonic_and_symmetric(addon):
    from mida_paint.engine import camera_paths
    u = np.linspace(0, 1, 101)
    for kind in camera_paths.EASINGS:
        eased = np.array([camera_paths.ease(x, kind) for x in u])
        assert eased[0] == 0.0 and eased[-1] == 1.0
        assert np.all(np.diff(eased) >= 0)
    both = np.array([camera_paths.ease(x, "EASE_IN_OUT") for x in u])
    assert np.allclose(both + both[::-1], 1.0)                  # symmetric about the middle
    assert camera_paths.ease(0.1, "EASE_IN") < 0.1 < camera_paths.ease(0.1, "EASE_OUT")
    with pytest.raises(ValueError):
        camera_paths.ease(0.5, "BOUNCE")


def test_fit_distance_is_tangent_to_the_narrow_side(addon):
    from mida_paint.engine import framing
    fov = 40.0
    for aspect in (0.5, 1.0, 16 / 9):
        d = framing.fit_distance(1.0, fov, aspect)
        half_long = math.radians(fov) / 2
        half_narrow = math.atan(math.tan(half_long) / max(aspect, 1 / aspect))
        # the sphere's tangent cone from the camera has half-angle asin(r / d): the narrow half-angle
        assert math.isclose(math.asin(1.0 / d), half_narrow, rel_tol=1e-12)


def test_turntable_circle_direction_and_loop(addon):
    from mida_paint.engine import camera_paths
    corners = np.array([[x, y, z] for x in (0, 2) for y in (0, 4) for z in (0, 2)], float)
    centre = np.array([1.0, 2.0, 1.0])
    path = camera_paths.turntable(corners, 8, elevation_deg=0.0, start_deg=0.0)
    positions = np.array([m[:3, 3] for m in path])
    distances = np.linalg.norm(positions - centre, axis=1)
    assert np.allclose(distances, distances[0])
    assert np.allclose(positions[0], centre + [0, -distances[0], 0])        # azimuth 0: from -Y
    assert np.allclose(positions[2], centre + [distances[0], 0, 0])         # a quarter turn: from +X
    assert not np.allclose(positions[-1], positions[0])                     # the loop does not repeat frame 1
    for m in path:                                                          # looking at the centre
        forward = -m[:3, 2]
        assert np.allclose(forward, (centre - m[:3, 3]) / np.linalg.norm(centre - m[:3, 3]))
    clockwise = camera_paths.turntable(corners, 8, elevation_deg=0.0, clockwise=True)
    assert np.allclose(clockwise[2][:3, 3], centre + [-distances[0], 0, 0])


def test_orbit_dolly_ends_at_the_target(addon):
    from mida_paint.engine import camera_paths
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    target = np.array([0.8, 0.3, 0.5])
    path = camera_paths.orbit_dolly(corners, target, 10, start_deg=0.0, orbit_deg=90.0, elevation_deg=10.0,
                                    end_distance=0.05)
    end = path[-1]
    assert math.isclose(np.linalg.norm(end[:3, 3] - target), 0.05, rel_tol=1e-9)
    assert np.allclose(-end[:3, 2], (target - end[:3, 3]) / 0.05)
    distances = [np.linalg.norm(m[:3, 3] - (corners.min(0) + corners.max(0)) / 2) for m in path[:2]]
    assert distances[1] < distances[0]
    near, far = camera_paths.clip_range(path, corners)
    assert 0 < near < 0.05 and far > np.linalg.norm(path[0][:3, 3] - corners.mean(0)) + 0.8


# -- operators --------------------------------------------------------------------------------

@pytest.fixture
def volume_scene(empty_scene, tmp_path):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((20, 12, 10), 2) * 1000.0, voxel_size=(1.0, 1.0, 2.0))
    obj = helpers.add_volume(path, low=300, high=900)
    obj.location = (3.0, -1.0, 2.0)
    helpers.setup_render(64, 32)
    import bpy
    bpy.context.view_layer.objects.active = obj
    return obj


def _projected(scene, points):
    """NDC of world points through the scene camera, Blender's own projection."""
    import bpy
    from mida_paint.engine import render_engine, snapshot
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, _ = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    points = np.asarray(points, np.float64)
    clip = (proj @ view @ np.c_[points, np.ones(len(points))].T).T
    return clip[:, :2] / clip[:, 3:4]


def visible_voxel_corners(obj, low, high):
    """World corners of the voxels whose value lies in [low, high] (the numpy truth of what is drawn)."""
    from mida_paint.engine import snapshot, volume_cache
    entry = volume_cache.get(snapshot.volume_file(obj.data), "")
    ijk = np.argwhere((entry.grid.values >= low) & (entry.grid.values <= high)).astype(np.float64)
    corners = (ijk[:, None, :] + 0.5 * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                                                  for sz in (-1, 1)])[None]).reshape(-1, 3)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    return corners @ index_to_world[:3, :3].T + index_to_world[:3, 3]


@pytest.mark.parametrize("size", [(64, 32), (24, 64)])
def test_turntable_frames_the_visible_content_whole_around_one_centre(volume_scene, size):
    import bpy
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = size
    assert bpy.ops.mida.flythrough(mode='TURNTABLE', frames=12, frame_start=5, elevation=25.0,
                                   easing='EASE_IN_OUT') == {'FINISHED'}
    assert (scene.frame_start, scene.frame_end) == (5, 16)
    cam = scene.camera
    assert cam.name == "MIDA Fly-through Camera"
    truth = visible_voxel_corners(volume_scene, 300, 900)
    reach, aims = [], []
    for frame in range(5, 17):
        scene.frame_set(frame)
        ndc = _projected(scene, truth)
        assert np.abs(ndc).max() < 1.0                              # whole: every visible voxel in the frame
        reach.append(np.abs(ndc).max())
        m = np.array(cam.matrix_world)
        aims.append((m[:3, 3], -m[:3, 2]))
    assert max(reach) > 0.8                                          # and not lost in the distance
    # one centre for the whole turn, the same distance from it
    (p0, d0), (p1, d1) = aims[0], aims[3]
    t = np.linalg.lstsq(np.c_[d0, -d1], p1 - p0, rcond=None)[0]
    centre = p0 + t[0] * d0
    assert np.allclose(centre, p1 + t[1] * d1, atol=1e-4)
    for p, d in aims:
        assert np.allclose(d, (centre - p) / np.linalg.norm(centre - p), atol=1e-5)
        assert np.isclose(np.linalg.norm(centre - p), t[0], rtol=1e-5)


def test_flythrough_undoable_and_refusals_change_nothing(volume_scene):
    import bpy
    from mida_paint.operators.flythrough_ops import MIDA_OT_flythrough, MIDA_OT_style_sweep
    assert {'REGISTER', 'UNDO'} <= MIDA_OT_flythrough.bl_options
    assert {'REGISTER', 'UNDO'} <= MIDA_OT_style_sweep.bl_options
    objects = set(bpy.data.objects.keys())
    with pytest.raises(RuntimeError, match="no curve object named 'Nope'"):
        bpy.ops.mida.flythrough(mode='FOLLOW_CURVE', curve="Nope")
    with pytest.raises(RuntimeError, match="no volume object named"):
        bpy.ops.mida.flythrough(mode='TURNTABLE', volume="Nothing")
    with pytest.raises(RuntimeError, match="no window preset named 'Fog'"):
        bpy.ops.mida.style_sweep(to_preset="Fog")
    assert set(bpy.data.objects.keys()) == objects
    assert volume_scene.data.animation_data is None
    menu = bpy.types.VIEW3D_MT_camera_add
    assert any(getattr(f, "__name__", "") == "_camera_menu" for f in menu._dyn_ui_initialize())


def test_orbit_dolly_flies_into_the_target(volume_scene):
    import bpy
    scene = bpy.context.scene
    target = (8.0, 4.0, 6.0)
    bpy.ops.mida.flythrough(mode='ORBIT_DOLLY', frames=10, target=target, end_distance=0.1, orbit_angle=60.0)
    scene.frame_set(scene.frame_end)
    cam = scene.camera
    offset = np.array(target) - np.array(cam.matrix_world.translation)
    assert np.allclose(-np.array(cam.matrix_world)[:3, 2], offset / np.linalg.norm(offset), atol=1e-5)
    scene.frame_set(scene.frame_start)
    start = np.linalg.norm(np.array(target) - np.array(cam.matrix_world.translation))
    assert np.linalg.norm(offset) < 0.2 * start
    assert cam.data.clip_start < np.linalg.norm(offset)


def test_follow_curve_moves_along_it_looking_at_the_target(volume_scene):
    import bpy
    curve = bpy.data.curves.new("Path", 'CURVE')
    curve.dimensions = '3D'
    spline = curve.splines.new('POLY')
    spline.points.add(2)
    for point, co in zip(spline.points, [(-30, -30, 5), (0, -40, 10), (30, -30, 5)]):
        point.co = (*co, 1.0)
    path = bpy.data.objects.new("Path", curve)
    bpy.context.scene.collection.objects.link(path)
    aim = bpy.data.objects.new("Aim", None)
    aim.location = (10, 6, 10)
    bpy.context.scene.collection.objects.link(aim)
    assert bpy.ops.mida.flythrough(mode='FOLLOW_CURVE', frames=5, curve="Path", look_at='TARGET',
                                   look_target="Aim") == {'FINISHED'}
    scene, cam = bpy.context.scene, bpy.context.scene.camera
    seen = []
    for frame in range(1, 6):
        scene.frame_set(frame)
        location = np.array(cam.matrix_world.translation)
        seen.append(location)
        to_aim = np.array(aim.location) - location
        assert np.allclose(-np.array(cam.matrix_world)[:3, 2], to_aim / np.linalg.norm(to_aim), atol=1e-5)
    assert np.allclose(seen[0], (-30, -30, 5), atol=1e-4) and np.allclose(seen[-1], (30, -30, 5), atol=1e-4)
    assert np.allclose(seen[2], (0, -40, 10), atol=1e-3)       # halfway by length: the middle point


def test_style_sweep_keys_current_to_preset(volume_scene):
    import bpy
    scene = bpy.context.scene
    style = volume_scene.data.mida.outside
    assert bpy.ops.mida.style_sweep(from_preset='CURRENT', to_preset="CT Bone", frame_start=1, frames=9,
                                    easing='LINEAR') == {'FINISHED'}
    values = []
    for frame in (1, 5, 9):
        scene.frame_set(frame)
        values.append((style.range_low, style.range_high))
    assert values[0] == pytest.approx((300.0, 900.0))
    assert values[2] == pytest.approx((250.0, 2000.0))          # presets/windows/CT Bone.py
    assert values[1] == pytest.approx((275.0, 1450.0), rel=1e-3)    # linear: halfway
    assert volume_scene.data.mida.inside.range_high == pytest.approx(900.0)     # the other region untouched
    assert scene.frame_end >= 9


def test_style_sweep_between_presets_keys_mode_shading_and_ramp(volume_scene):
    import bpy
    scene = bpy.context.scene
    style = volume_scene.data.mida.outside
    volumes, textures = len(bpy.data.volumes), len(bpy.data.textures)
    with pytest.raises(RuntimeError):
        bpy.ops.mida.style_sweep(from_preset="CT Skin", to_preset="Fog")
    assert (len(bpy.data.volumes), len(bpy.data.textures)) == (volumes, textures)     # no probe left
    assert style.ramp is None and style.mode == 'mida'
    assert bpy.ops.mida.style_sweep(from_preset="CT Skin", to_preset="CT Bone", frame_start=1, frames=5,
                                    easing='LINEAR') == {'FINISHED'}
    assert len(bpy.data.volumes) == volumes and len(bpy.data.textures) == textures + 1     # the style's ramp
    samples = {}
    for frame in (1, 3, 5):
        scene.frame_set(frame)
        elements = style.ramp.color_ramp.elements
        samples[frame] = (style.mode, style.range_low, style.absorption, elements[1].position, elements[2].color[3])
    assert samples[1] == pytest.approx(('dvr', -400.0, 2000.0, 0.4, 0.7))     # presets/windows/CT Skin.py
    assert samples[5] == pytest.approx(('dvr', 250.0, 3000.0, 0.06, 0.6))     # presets/windows/CT Bone.py
    assert samples[3] == pytest.approx(('dvr', -75.0, 2500.0, 0.23, 0.65))    # linear: halfway
