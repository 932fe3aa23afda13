"""Traps a scripting user fell into (issue 9, item 7): a range set from a script must render,
and the brush radius must be the radius that one click encloses."""

import math

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random

from mida_paint.envelope import field
from mida_paint.paint import geometry

W, H = 24, 20


def scene_with_volume(tmp_path, name="v.vdb"):
    path = helpers.write_vdb(tmp_path / name, smooth_random((16, 16, 8), 3), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path)                   # no range given: the histogram default
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


def snapshot_volume():
    import bpy
    from mida_paint.engine import snapshot
    return snapshot.take(bpy.context.evaluated_depsgraph_get()).volumes[0]


@pytest.mark.parametrize("region", ["outside", "inside"])
def test_a_range_set_from_a_script_is_what_renders(empty_scene, tmp_path, region):
    obj, scene = scene_with_volume(tmp_path)
    histogram, _ = helpers.render_frame()
    obj.data.mida.outside.base_color = (0.9, 0.5, 0.4)           # not a range: the histogram stays
    assert not obj.data.mida.ranges_initialized and not snapshot_volume().ranges_initialized
    style = getattr(obj.data.mida, region)
    style.range_low = 0.55                                       # either bound, either style
    assert obj.data.mida.ranges_initialized
    obj.data.mida.outside.range_low, obj.data.mida.outside.range_high = 0.55, 0.8
    scripted, _ = helpers.render_frame()
    drawn = snapshot_volume()
    assert drawn.ranges_initialized and (drawn.outside.low, drawn.outside.high) == pytest.approx((0.55, 0.8))
    assert np.abs(scripted - histogram).max() > 0.05, "the scripted range changes the picture"
    # the same range chosen the old way (flag set by hand) in a fresh scene renders the same
    import bpy
    bpy.ops.wm.read_homefile(use_empty=True)
    obj, scene = scene_with_volume(tmp_path, "w.vdb")
    obj.data.mida.ranges_initialized = True
    obj.data.mida.outside.base_color = (0.9, 0.5, 0.4)
    obj.data.mida.outside.range_low, obj.data.mida.outside.range_high = 0.55, 0.8
    if region == "inside":
        obj.data.mida.inside.range_low = 0.55
    explicit, _ = helpers.render_frame()
    np.testing.assert_array_equal(scripted, explicit)


def test_the_histogram_path_and_an_animated_range(empty_scene, tmp_path):
    import bpy
    from mida_paint.operators.volume_ops import set_ranges_from_histogram
    obj, scene = scene_with_volume(tmp_path)
    assert set_ranges_from_histogram(obj.data) == "" and obj.data.mida.ranges_initialized
    histogram_low = obj.data.mida.outside.range_low
    obj.data.mida.ranges_initialized = False
    style = obj.data.mida.outside
    for frame, low in ((1, 0.2), (5, 0.6)):                     # keyframed from a script, flag untouched
        style.range_low = low
        style.keyframe_insert("range_low", frame=frame)
    frames = []
    for frame in (1, 3, 5):
        scene.frame_set(frame)                 # F-curves write the range: nothing may break
        frames.append(helpers.render_frame()[0])
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.mida
        assert evaluated.outside.range_low == pytest.approx({1: 0.2, 3: 0.4, 5: 0.6}[frame], abs=0.02)
        assert snapshot_volume().outside.low == pytest.approx(evaluated.outside.range_low)
    assert obj.data.mida.ranges_initialized and histogram_low != pytest.approx(0.2, abs=0.02)
    assert all(np.abs(a - b).max() > 0.01 for a, b in zip(frames, frames[1:]))


def test_keyframes_made_without_setting_the_value_render_too(empty_scene, tmp_path):
    """F-curves write ranges without the update that marks an edit: an animated range counts as chosen."""
    import bpy
    obj, scene = scene_with_volume(tmp_path)
    histogram, _ = helpers.render_frame()
    volume = obj.data
    assert volume.keyframe_insert("mida.outside.range_low", frame=1)      # the default value, 0.0
    fcurve = next(fc for fc in _fcurves(volume) if fc.data_path == "mida.outside.range_low")
    fcurve.keyframe_points[0].co.y = 0.6
    fcurve.update()
    scene.frame_set(1)
    assert not volume.mida.ranges_initialized and snapshot_volume().ranges_initialized
    assert snapshot_volume().outside.low == pytest.approx(0.6)
    animated, _ = helpers.render_frame()
    assert np.abs(animated - histogram).max() > 0.05


def _fcurves(id_data):
    from bpy_extras import anim_utils
    return anim_utils.animdata_get_channelbag_for_assigned_slot(id_data.animation_data).fcurves


def surface_radius(elements, centre, threshold, direction):
    """Where the field along a ray from centre falls to the threshold (bisection)."""
    lo, hi = 0.0, float(elements.radius.max())
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if field.field(elements, [np.asarray(centre) + mid * direction])[0] > threshold:
            lo = mid
        else:
            hi = mid
    return lo


@pytest.mark.parametrize("threshold, stiffness, scale", [(0.6, 2.0, 1.0), (0.3, 3.5, 0.5)])
def test_one_click_encloses_the_brush_radius(empty_scene, tmp_path, monkeypatch, threshold, stiffness, scale):
    import types
    import bpy
    from test_painting import look_at, perspective
    from mida_paint.engine import envelope_data, preview as engine_preview, snapshot
    from mida_paint.operators import envelope_ops
    from mida_paint.paint import operators as paint_ops, preview, tool
    obj, scene = scene_with_volume(tmp_path)
    obj.scale = (scale,) * 3                     # the envelope lives in the volume's (scaled) space
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    envelope_ops.ensure_envelope(obj).data.threshold = threshold
    r = 0.3
    view, proj = look_at((0.0, -5.0, 0.0), (0.0, 0.0, 0.0)), perspective(40, 1.0, 0.1, 100)
    monkeypatch.setattr(paint_ops, "region_view", lambda context: (view, proj, 200, 200))
    context = types.SimpleNamespace(scene=scene)     # what the hover operator's context gives
    brush = scene.mida.brush
    brush.mode, brush.scene_radius, brush.radius = 'FREEHAND', r, 25
    for locked in (True, False):
        brush.use_scene_radius = locked
        location, _, radius, _ = paint_ops.update_preview(context, obj, (100, 100))
        # the cursor circle shows the enclosed radius: its pixels cover `radius` at the tip's depth
        depth = geometry.view_depth(location, view)
        per_pixel = geometry.world_radius(100, 100, 1.0, depth, view, proj, 200, 200)
        assert preview.cursor().radius_px * per_pixel == pytest.approx(radius, rel=1e-6)
        assert radius == pytest.approx(r) if locked else preview.cursor().radius_px == pytest.approx(25)
        ring = tool.cursor_ring()
        assert np.linalg.norm(ring - (100, 100), axis=1) == pytest.approx(preview.cursor().radius_px)
        # the 3D tip the tool draws is the enclosed ball, and so is the previewed element's surface
        for ring in tool.tip_rings():
            assert np.linalg.norm(ring - location, axis=1) == pytest.approx(radius, rel=1e-5)
        preview_r = surface_radius(engine_preview.element_for(obj.name), location, threshold, np.array([1.0, 0, 0]))
        assert preview_r == pytest.approx(radius, rel=1e-4)
        preview.clear()
    # one click of radius r: Blender's field equals the threshold at distance r from the centre
    centre = (0.1, 0.0, -0.05)
    assert bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=[paint_ops.stroke_entry(location=centre, radius=r)],
                                     stiffness=stiffness) == {'FINISHED'}
    depsgraph = bpy.context.evaluated_depsgraph_get()
    elements = snapshot.envelope_of(obj.evaluated_get(depsgraph).data.mida, obj.name, depsgraph).elements
    for direction in np.eye(3):
        assert surface_radius(elements, centre, threshold, direction) == pytest.approx(r, rel=1e-4)
    # and Blender's own polygonised surface lies there, within 1%
    env = envelope_data.envelope_of(obj)
    env.data.resolution = 0.012 / scale
    bpy.context.view_layer.update()
    mesh = bpy.data.meshes.new_from_object(env.evaluated_get(bpy.context.evaluated_depsgraph_get()))
    world = np.array(env.matrix_world)
    verts = np.array([v.co for v in mesh.vertices]) @ world[:3, :3].T + world[:3, 3]
    distances = np.linalg.norm(verts - centre, axis=1)
    assert len(verts) > 100 and np.median(distances) == pytest.approx(r, rel=0.01)
    assert math.isclose(field.enclosed_radius(field.element_radius(r, threshold, stiffness), threshold, stiffness), r)


def test_a_brush_that_encloses_nothing_is_refused(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import envelope_data
    from mida_paint.operators import envelope_ops
    from mida_paint.paint import operators as paint_ops
    obj, scene = scene_with_volume(tmp_path)
    bpy.context.view_layer.objects.active = obj
    envelope_ops.ensure_envelope(obj).data.threshold = 3.0      # above the stiffness: no surface at all
    with pytest.raises(RuntimeError, match="encloses nothing"):
        bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=[paint_ops.stroke_entry(radius=0.2)], stiffness=2.0)
    assert len(envelope_data.envelope_of(obj).data.elements) == 0
