"""Engine behaviour through real renders: geometry, passes, background, border, several volumes, bad input."""

import math
import os

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random

from mida_paint.reference import mida

W, H = 48, 40


def box_hit_mask(obj, scene):
    """Pixels whose centre ray hits the box Blender itself reports for the object (obj.bound_box)."""
    import bpy
    from mida_paint.engine import snapshot, render_engine
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    corners = np.array([tuple(c) for c in obj.bound_box])          # object space
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    origin, direction, length, _, _ = mida.pixel_rays(np.linalg.inv(proj @ view), full, rect)
    to_object = np.linalg.inv(np.array(obj.matrix_world))
    o = origin @ to_object[:3, :3].T + to_object[:3, 3]
    d = direction @ to_object[:3, :3].T
    t0, t1 = mida.box_interval(o, d, lo, hi)
    return np.maximum(t0, 0) < np.minimum(t1, length)


def test_volume_renders_where_blender_draws_its_bounding_box(empty_scene, tmp_path):
    """0.7 x 0.7 x 2.5 mm voxels, rotated and translated: the footprint is Blender's bounding box."""
    values = np.full((16, 16, 8), 0.8, np.float32)
    path = helpers.write_vdb(tmp_path / "aniso.vdb", values, voxel_size=(0.7, 0.7, 2.5), origin=(3.0, -2.0, 1.0))
    obj = helpers.add_volume(path, low=0.0, high=1.0, opacity=1.0)
    obj.scale = (0.05, 0.05, 0.05)
    obj.rotation_euler = (math.radians(30), math.radians(10), math.radians(-40))
    obj.location = (0.2, -0.3, 0.1)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.0, -2.2, 1.5), target=(0.3, -0.2, 0.6))
    rgba, _ = helpers.render_frame()
    expected = box_hit_mask(obj, scene)
    assert 0.1 < expected.mean() < 0.9
    rendered = rgba[..., 3] > 0.01
    assert np.array_equal(rendered, expected)


def test_background_world_colour_and_transparency(empty_scene, tmp_path):
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 2), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H, transparent=False)
    scene.world = bpy.data.worlds.new("W")
    scene.world.color = (0.2, 0.3, 0.4)
    helpers.add_camera((2.2, -1.8, 1.3))
    opaque, _ = helpers.render_frame()
    scene.render.film_transparent = True
    clear, _ = helpers.render_frame()
    assert np.allclose(opaque[..., 3], 1.0)
    assert np.allclose(opaque[0, 0], (0.2, 0.3, 0.4, 1.0))
    assert np.allclose(clear[0, 0], 0.0)
    bg = np.array([0.2, 0.3, 0.4])
    assert np.allclose(opaque[..., :3], clear[..., :3] + (1 - clear[..., 3:4]) * bg, atol=1e-5)


def test_resolution_percentage_and_border(empty_scene, tmp_path):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 4), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(80, 64)
    helpers.add_camera((2.2, -1.8, 1.3))
    full, _ = helpers.render_frame()
    scene.render.resolution_percentage = 50
    half, _ = helpers.render_frame()
    assert full.shape == (64, 80, 4) and half.shape == (32, 40, 4)
    scene.render.resolution_percentage = 100
    scene.render.use_border = True
    scene.render.border_min_x, scene.render.border_max_x = 0.25, 0.75
    scene.render.border_min_y, scene.render.border_max_y = 0.5, 1.0
    part, _ = helpers.render_frame()
    assert part.shape == (32, 40, 4)
    # the border rect is exactly the same pixels as the full frame (same rays, same jitter)
    assert np.allclose(part, full[32:64, 20:60], atol=1e-6)


def test_depth_pass_is_view_depth_of_first_visible_sample(empty_scene, tmp_path):
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 5), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.4, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    bpy.context.view_layer.use_pass_z = True
    helpers.add_camera((2.2, -1.8, 1.3))
    _, depth = helpers.render_frame()
    _, ref_depth = helpers.reference_frame(obj, scene)
    hit = ref_depth < 1e9
    assert hit.mean() > 0.2
    assert np.quantile(np.abs(depth[hit] - ref_depth[hit]), 0.99) < 1e-3
    assert np.all(depth[~hit & (depth > 1e9)] == pytest.approx(mida.FAR_DEPTH))


def test_several_volumes_composite_back_to_front(empty_scene, tmp_path):
    near_path = helpers.write_vdb(tmp_path / "a.vdb", smooth_random((16, 16, 8), 6), voxel_size=(0.1,) * 3)
    far_path = helpers.write_vdb(tmp_path / "b.vdb", smooth_random((16, 16, 8), 7), voxel_size=(0.1,) * 3)
    near = helpers.add_volume(near_path, name="Near", low=0.5, high=0.9, base_color=(1.0, 0.2, 0.2), opacity=0.5)
    far = helpers.add_volume(far_path, name="Far", low=0.3, high=0.9, base_color=(0.2, 0.4, 1.0))
    near.location = (-0.8, -1.2, -0.4)
    far.location = (-0.6, 0.4, -0.3)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((0.3, -4.0, 0.6), target=(0.0, 0.5, 0.0))
    rgba, _ = helpers.render_frame()
    ref_near, _ = helpers.reference_frame(near, scene)
    ref_far, _ = helpers.reference_frame(far, scene)
    expected = mida.over(ref_near, ref_far)
    overlap = (ref_near[..., 3] > 0.05) & (ref_far[..., 3] > 0.05)
    assert overlap.mean() > 0.05
    assert np.quantile(np.abs(rgba - expected), 0.995) < 2 / 255


def test_hidden_and_excluded_volumes_are_not_rendered(empty_scene, tmp_path):
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 8), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    shown, _ = helpers.render_frame()
    assert shown[..., 3].max() > 0.5
    obj.hide_render = True
    hidden, _ = helpers.render_frame()
    assert not hidden.any()
    obj.hide_render = False
    collection = bpy.data.collections.new("Excluded")
    scene.collection.children.link(collection)
    scene.collection.objects.unlink(obj)
    collection.objects.link(obj)
    bpy.context.view_layer.layer_collection.children["Excluded"].exclude = True
    excluded, _ = helpers.render_frame()
    assert not excluded.any()


def test_keyframed_range_renders_three_different_frames(empty_scene, tmp_path):
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 9), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.2, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H, transparent=False)
    helpers.add_camera((2.2, -1.8, 1.3))
    style = obj.data.mida.outside
    for frame, low in ((1, 0.2), (3, 0.7)):
        style.range_low = low
        style.keyframe_insert("range_low", frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.image_settings.file_format = 'PNG'
    scene.render.filepath = str(tmp_path / "frame_")
    with helpers.FrameCapture() as cap:
        bpy.ops.render.render(animation=True)
    files = sorted(p for p in os.listdir(tmp_path) if p.startswith("frame_"))
    assert files == ["frame_0001.png", "frame_0002.png", "frame_0003.png"]
    blobs = [open(tmp_path / f, "rb").read() for f in files]
    assert len(set(blobs)) == 3
    assert len(cap.frames) == 3
    # the middle frame uses the interpolated range, as the reference does at frame 2
    scene.frame_set(2)
    assert obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.mida.outside.range_low == pytest.approx(0.45)
    ref, _ = helpers.reference_frame(obj, scene)
    bg = (1 - ref[..., 3:4]) * np.array(scene.world.color if scene.world else (0, 0, 0))
    assert np.quantile(np.abs(cap.frames[1][0][..., :3] - (ref[..., :3] + bg)), 0.995) < 2 / 255


@pytest.mark.parametrize("case", ["missing", "vector", "empty", "garbage", "wrong_grid"])
def test_bad_volume_is_reported_and_the_rest_still_renders(empty_scene, tmp_path, case):
    import bpy
    from mida_paint.engine import status
    ovdb = helpers.openvdb()
    bad = tmp_path / f"{case}.vdb"
    grid_name = ""
    if case == "vector":
        grid = ovdb.Vec3SGrid()
        grid.copyFromArray(np.ones((4, 4, 4, 3), np.float32))
        grid.name = "velocity"
        ovdb.write(str(bad), grids=[grid])
    elif case == "empty":
        grid = ovdb.FloatGrid()
        grid.name = "density"
        ovdb.write(str(bad), grids=[grid])
    elif case == "garbage":
        bad.write_bytes(b"not a vdb file at all" * 10)
    elif case == "wrong_grid":
        helpers.write_vdb(bad, np.ones((4, 4, 4), np.float32))
        grid_name = "temperature"
    good_path = helpers.write_vdb(tmp_path / "good.vdb", smooth_random((16, 16, 8), 10), voxel_size=(0.1,) * 3)
    good = helpers.add_volume(good_path, name="Good", low=0.3, high=0.9)
    good.location = (-0.8, -0.8, -0.4)
    broken = helpers.add_volume(bad, name="Broken", low=0.0, high=1.0)
    broken.data.mida.grid_name = grid_name
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    rgba, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(good, scene)
    assert np.quantile(np.abs(rgba - ref), 0.995) < 2 / 255
    message = status.error_for("Broken")
    expected_words = {"missing": "not found", "vector": "no grid of one number a voxel", "empty": "empty",
                      "garbage": "cannot read", "wrong_grid": "temperature"}[case]
    assert expected_words in message
    assert status.error_for("Good") == ""


@pytest.mark.parametrize("case", ["one_value", "half_float"])
def test_a_volume_that_draws_black_says_why_in_f12(empty_scene, tmp_path, case):
    """What the command line refuses (engine/drawable.py), F12 draws black and says, with what to do
    in the panels; a volume that draws has no such note."""
    from mida_paint.engine import status
    values = np.full((8, 8, 8), 5.0, np.float32) if case == "one_value" else \
        np.linspace(0.0, 1.0e5, 512, dtype=np.float32).reshape(8, 8, 8)
    obj = helpers.add_volume(helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.1,) * 3), name="Odd",
                             low=0.0, high=1.0 if case == "one_value" else 1.0e5)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    if case == "half_float":
        scene.mida.texture_format = 'R16F'
    rgba, _ = helpers.render_frame()
    note = status.note_for("Odd")
    expected = {"one_value": ("every voxel holds 5, which neither region's style draws",
                              "set a style's range around that value"),
                "half_float": ("do not fit the R16F texture format", "set Volume Precision to Float")}[case]
    assert note.startswith("draws nothing: ") and all(words in note for words in expected), note
    if case == "one_value":
        assert rgba[..., :3].max() == 0.0
    if case == "one_value":                     # now it draws
        obj.data.mida.outside.range_low, obj.data.mida.outside.range_high = 4.0, 6.0
    scene.mida.texture_format = 'R32F'
    rgba, _ = helpers.render_frame()
    assert status.note_for("Odd") == "" and rgba[..., 3].max() > 0.1


def test_cache_frees_volumes_that_left_the_scene(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import volume_cache
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 12), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    helpers.setup_render(16, 16)
    helpers.add_camera((2.2, -1.8, 1.3))
    helpers.render_frame()
    key = volume_cache.cache_key(str(path), "")
    assert key in volume_cache.cached_keys()
    entry = volume_cache.get(str(path))
    assert set(entry.textures) == {'R32F'}
    bpy.context.scene.mida.texture_format = 'R16F'
    helpers.render_frame()
    assert set(entry.textures) == {'R16F'}
    bpy.data.objects.remove(obj)
    helpers.render_frame()
    assert key not in volume_cache.cached_keys()


def test_edited_file_is_reloaded(empty_scene, tmp_path):
    """The cache key holds the file's modification time: rewriting the file shows the new voxels."""
    import os
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 13), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    before, _ = helpers.render_frame()
    helpers.write_vdb(path, smooth_random((16, 16, 8), 14), voxel_size=(0.1,) * 3)
    stat = os.stat(path)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    after, _ = helpers.render_frame()
    assert np.abs(after - before).max() > 0.1


def test_ranges_default_to_the_histogram(empty_scene, tmp_path):
    """An uninitialised volume renders with the 2nd..99.5th percentile range, and the operator stores it."""
    import bpy
    values = smooth_random((16, 16, 8), 15) * 2000.0 - 500.0
    path = helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    auto, _ = helpers.render_frame()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mida.range_from_histogram() == {'FINISHED'}
    style = obj.data.mida.outside
    lo, hi = np.percentile(values, [2.0, 99.5])
    assert style.range_low == pytest.approx(lo, rel=1e-4) and style.range_high == pytest.approx(hi, rel=1e-4)
    stored, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert np.allclose(auto, stored, atol=1e-4)   # the property stores the range as float32
    assert np.quantile(np.abs(stored - ref), 0.995) < 2 / 255


def test_script_edits_reach_the_next_render(empty_scene, tmp_path):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 16), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    helpers.render_frame()
    obj.data.mida.outside.base_color = (0.1, 0.9, 0.2)
    scene.mida.use_jitter = True
    green, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert np.quantile(np.abs(green - ref), 0.995) < 2 / 255
    lit = green[..., 3] > 0.2
    assert green[lit][:, 1].mean() > 3 * green[lit][:, 0].mean()


def test_a_new_style_is_the_references_default_style(empty_scene):
    """props.py's style properties take their defaults from reference/style.py's RegionStyle: a new
    volume's style converts to the default RegionStyle wherever the two hold the same setting."""
    import bpy
    import dataclasses
    from mida_paint.reference.style import RegionStyle
    from mida_paint.envelope import field
    volume = bpy.data.volumes.new("Defaults")
    new = volume.mida.outside.to_style()
    default = RegionStyle()
    shared = {f.name for f in dataclasses.fields(RegionStyle)} - {"base_color"}   # a warm white in the UI
    for name in sorted(shared):
        want = getattr(default, name)
        assert getattr(new, name) == (pytest.approx(want, rel=1e-6) if isinstance(want, float) else want), name
    assert bpy.context.scene.mida.screen_threshold == pytest.approx(field.DEFAULT_THRESHOLD)
    bpy.data.volumes.remove(volume)
