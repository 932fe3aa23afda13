"""Colour ramps (1D transfer functions) edited with Blender's ColorRamp: on the style's ramp
texture, baked to the pass's lookup texture; the GPU against the reference, edits and keyframes
change the render, the ramp survives a saved .blend."""

import bpy
import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

W, H = 32, 24


def ramp_scene(tmp_path, **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 4), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.2, high=0.95, **style)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


def new_ramp(obj, region="OUTSIDE"):
    result = bpy.ops.mida.style_ramp_new(volume=obj.data.name, region=region)
    assert result == {'FINISHED'}
    return getattr(obj.data.mida, region.lower()).ramp


def three_colour_ramp(texture):
    """Transparent blue at the low end, a half-opaque red band, opaque yellow at the top."""
    elements = texture.color_ramp.elements
    elements[0].color = (0.1, 0.2, 1.0, 0.0)
    middle = elements.new(0.5)
    middle.color = (1.0, 0.1, 0.1, 0.5)
    elements[2].color = (1.0, 1.0, 0.2, 1.0)


def test_dvr_with_a_colour_ramp_matches_the_reference(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, mode="dvr", absorption=5.0)
    default_ramp, _ = helpers.render_frame()
    texture = new_ramp(obj)
    assert texture.users >= 1 and obj.data.mida.outside.ramp == texture
    same, _ = helpers.render_frame()
    assert np.abs(same - default_ramp).max() < 2e-3       # the new ramp starts as the one drawn without it
    three_colour_ramp(texture)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    assert np.abs(gpu - default_ramp).max() > 0.1
    drawn = gpu[..., 3] > 0.2
    assert (gpu[drawn, 0] > gpu[drawn, 2]).mean() > 0.5   # red and yellow, not the cream base colour


def test_mida_colours_by_value_from_its_ramp(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, gamma=0.0)
    plain, _ = helpers.render_frame()
    texture = new_ramp(obj)
    assert obj.data.mida.outside.use_ramp
    three_colour_ramp(texture)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    # the ramp changes the colour, not MIDA's opacity (the accumulation)
    assert np.abs(gpu[..., 3] - plain[..., 3]).max() < 2e-3
    assert np.abs(gpu[..., :3] - plain[..., :3]).max() > 0.1
    obj.data.mida.outside.use_ramp = False
    off, _ = helpers.render_frame()
    assert np.abs(off - plain).max() < 2e-3


def test_a_keyframed_ramp_changes_the_render_at_its_frame(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, mode="dvr", absorption=5.0)
    texture = new_ramp(obj)
    texture.color_ramp.elements[0].color = (0.5, 0.5, 0.5, 0.0)     # grey: neither red nor blue
    top = texture.color_ramp.elements[1]
    top.color = (1.0, 0.2, 0.1, 1.0)
    texture.keyframe_insert("color_ramp.elements[1].color", frame=1)
    top.color = (0.1, 0.3, 1.0, 1.0)
    texture.keyframe_insert("color_ramp.elements[1].color", frame=11)
    frames = {}
    for frame in (1, 6, 11):
        scene.frame_set(frame)
        frames[frame], _ = helpers.render_frame()
        if frame == 6:
            ref, _ = helpers.reference_frame(obj, scene)
            assert_close(frames[6], ref)
    drawn = frames[1][..., 3] > 0.2
    # red minus blue per pixel: red at frame 1, blue at 11, in between at 6 
    red = {f: frames[f][drawn, 0] - frames[f][drawn, 2] for f in frames}
    assert red[1].min() > 0.02 and red[11].max() < 0.0
    assert np.all((red[6] < red[1]) & (red[6] > red[11]))
    scene.frame_set(1)
    again, _ = helpers.render_frame()
    assert np.abs(again - frames[1]).max() < 1e-6


def test_the_ramp_survives_a_saved_blend(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, mode="dvr", absorption=5.0)
    three_colour_ramp(new_ramp(obj, "INSIDE"))
    obj.data.mida.inside.mode = "dvr"
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.6)])
    before, _ = helpers.render_frame()
    path, name = str(tmp_path / "ramp.blend"), obj.data.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    style = bpy.data.volumes[name].mida.inside
    assert style.ramp is not None and len(style.ramp.color_ramp.elements) == 3
    after, _ = helpers.render_frame()
    assert np.abs(after - before).max() < 1e-6


def test_copying_a_style_copies_its_ramp(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, mode="dvr")
    texture = new_ramp(obj)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mida.copy_style(action='OUTSIDE_TO_INSIDE') == {'FINISHED'}
    inside = obj.data.mida.inside.ramp
    assert inside is not None and inside != texture and obj.data.mida.inside.mode == "dvr"
    inside.color_ramp.elements[0].color = (1, 0, 0, 1)
    assert tuple(texture.color_ramp.elements[0].color) != (1, 0, 0, 1)


def test_a_ramp_for_no_volume_is_refused_and_changes_nothing(empty_scene):
    textures = len(bpy.data.textures)
    try:
        result = bpy.ops.mida.style_ramp_new(volume="no such volume")
    except RuntimeError as exc:
        assert "no volume" in str(exc)
    else:
        assert result == {'CANCELLED'}
    assert len(bpy.data.textures) == textures


# -- 2D transfer functions (value x gradient magnitude) --------------------------------------------

def test_dvr2d_matches_the_reference_and_separates_boundaries(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, mode="dvr2d", absorption=8.0)
    style = obj.data.mida.outside
    assert len(style.tf2d) == 1                     # the rectangle the mode starts with
    assert bpy.ops.mida.tf_rectangle_add(volume=obj.data.name, region="OUTSIDE") == {'FINISHED'}
    flat, edge = style.tf2d
    flat.value_low, flat.value_high, flat.gradient_low, flat.gradient_high = 0.4, 0.8, 0.0, 0.15
    flat.color = (0.2, 0.4, 1.0, 0.6)
    edge.value_low, edge.value_high, edge.gradient_low, edge.gradient_high = 0.3, 0.95, 0.15, 1.0
    edge.color = (1.0, 0.6, 0.2, 0.9)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    assert gpu[..., 3].max() > 0.3
    edge.color = (1.0, 0.6, 0.2, 0.0)              # the boundaries' rectangle off: a different image
    flat_only, _ = helpers.render_frame()
    assert np.abs(flat_only - gpu).max() > 0.1
    assert bpy.ops.mida.tf_rectangle_remove(volume=obj.data.name) == {'FINISHED'}
    assert len(style.tf2d) == 1


def test_dvr2d_constant_slab_closed_forms():
    """A constant slab has no gradient: a rectangle at gradient >= 0.1 draws nothing, one at 0
    lets exp(-mu opacity L) through."""
    from test_render_modes import slab_render
    from mida_paint.reference.style import RegionStyle
    boundary = RegionStyle(low=0.0, high=1.0, mode="dvr2d", absorption=2.0,
                           tf2d=((0.0, 1.0, 0.1, 1.0, 1.0, 1.0, 1.0, 1.0),))
    assert slab_render(boundary).max() == 0.0
    interior = RegionStyle(low=0.0, high=1.0, mode="dvr2d", absorption=2.0,
                           tf2d=((0.0, 1.0, 0.0, 0.05, 1.0, 1.0, 1.0, 0.5),))
    rgba = slab_render(interior)
    expected = 1.0 - np.exp(-2.0 * 0.5 * 1.2)
    assert np.all(np.abs(rgba[..., 3] - expected) <= 2.0 * 0.5 * 0.1)


def test_dvr2d_rectangles_survive_a_saved_blend_and_bad_calls_change_nothing(empty_scene, tmp_path):
    obj, scene = ramp_scene(tmp_path, mode="dvr2d", absorption=8.0)
    obj.data.mida.outside.tf2d.clear()              # the one the mode starts with: replaced by the operator's
    assert bpy.ops.mida.tf_rectangle_add(volume=obj.data.name) == {'FINISHED'}
    before, _ = helpers.render_frame()
    path, name = str(tmp_path / "tf2d.blend"), obj.data.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    style = bpy.data.volumes[name].mida.outside
    assert len(style.tf2d) == 1
    after, _ = helpers.render_frame()
    assert np.abs(after - before).max() < 1e-6
    for call in (lambda: bpy.ops.mida.tf_rectangle_add(volume="nope"),
                 lambda: bpy.ops.mida.tf_rectangle_remove(volume=name, region='INSIDE')):
        try:
            assert call() == {'CANCELLED'}
        except RuntimeError:
            pass
    assert len(style.tf2d) == 1 and len(bpy.data.volumes[name].mida.inside.tf2d) == 0


def test_choosing_dvr2d_starts_it_with_a_rectangle_over_the_visible_range(empty_scene, tmp_path):
    """Without a rectangle DVR 2D draws nothing: the mode, once chosen, starts with one over the range,
    at every gradient, in the base colour; the GPU draws it as the reference does."""
    from mida_paint.constants import TF2D_GRADIENT_MAX
    obj, scene = ramp_scene(tmp_path, absorption=8.0, base_color=(0.9, 0.5, 0.3))
    style = obj.data.mida.outside
    assert len(style.tf2d) == 0
    style.mode = "dvr2d"
    (rect,) = style.tf2d
    assert rect.as_tuple() == pytest.approx((0.2, 0.95, 0.0, TF2D_GRADIENT_MAX, 0.9, 0.5, 0.3, 0.5))
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    assert gpu[..., 3].max() > 0.5 and (gpu[..., 3] > 0.05).mean() > 0.2
    style.tf2d.clear()                              # as it was: nothing drawn
    empty, _ = helpers.render_frame()
    assert empty[..., 3].max() == 0.0
    # a style that has rectangles keeps them; coming back to the mode adds none
    style.mode = "dvr"
    style.mode = "dvr2d"
    assert len(style.tf2d) == 1
    style.mode = "dvr"
    style.mode = "dvr2d"
    assert len(style.tf2d) == 1
    # copying a style copies its rectangles, none included
    target = obj.data.mida.inside
    target.set_values(dict(style.values(), tf2d=[]))
    assert target.mode == "dvr2d" and len(target.tf2d) == 0


def test_dvr2d_on_a_ct_whose_range_is_the_histograms_draws_the_body(empty_scene, tmp_path):
    """A CT whose ranges were never chosen is drawn with the histogram's range: the first rectangle
    covers that range (not the properties' unset 0 to 1, which would draw nothing of a CT in HU)."""
    import scan_files
    from mida_paint.engine import snapshot, volume_cache
    values = scan_files.phantom((20, 18, 12)).astype(np.float32)
    path = helpers.write_vdb(tmp_path / "ct.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path)
    obj.location = (-1.0, -0.9, -0.6)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.6, -2.2, 1.6))
    assert not snapshot.ranges_chosen(obj.data)
    obj.data.mida.outside.absorption = 8.0
    obj.data.mida.outside.mode = "dvr2d"
    low, high = volume_cache.get(str(path), "").default_range
    assert low > -1000 and high > 100            # the soft tissue and bone, not the air
    (rect,) = obj.data.mida.outside.tf2d
    assert (rect.value_low, rect.value_high) == pytest.approx((low, high))
    assert not snapshot.ranges_chosen(obj.data)   # choosing the mode chose no range
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref, quantile=0.99)       # a few silhouette rays of the 1900 HU step differ by ~2%
    assert (gpu[..., 3] > 0.3).mean() > 0.1
