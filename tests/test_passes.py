"""MIDA's render passes (engine/passes.py) against the numpy reference, their cost when disabled,
premultiplied alpha over a background, and final renders' bit-exact envelope field."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random, assert_close

W, H = 48, 40
PASS_NAMES = ("Envelope", "Inside Mask", "Inside Only", "Outside Only")


def volume_scene(tmp_path, seed=31, shape=(24, 24, 16)):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, seed), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9, base_color=(0.9, 0.9, 0.9))
    obj.location = (-0.96, -0.96, -0.64)
    inside = obj.data.mida.inside
    inside.base_color, inside.gamma, inside.range_low = (1.0, 0.2, 0.1), -0.5, 0.4
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.7)], opacity=0.4)
    return obj, scene


def enable_passes(scene, names=PASS_NAMES):
    from mida_paint.engine import passes
    settings = scene.view_layers[0].mida
    for p in passes.PASSES:
        setattr(settings, p.toggle, p.name in names)


class PassCapture:
    def __enter__(self):
        from mida_paint.engine import render_engine
        self.frames = []
        render_engine.PASS_HOOKS.append(self.frames.append)
        return self

    def __exit__(self, *exc):
        from mida_paint.engine import render_engine
        render_engine.PASS_HOOKS.remove(self.frames.append)


def render_with_passes():
    with PassCapture() as cap:
        color, depth = helpers.render_frame()
    return color, cap.frames[-1]


def reference_with(obj, scene, outside_mode=None, inside_mode=None, envelope_opacity=None):
    """The numpy reference with the pass's style replacement made in Blender's data (undone after)."""
    settings = obj.data.mida
    saved = settings.outside.mode, settings.inside.mode, settings.envelope_opacity
    try:
        if outside_mode:
            settings.outside.mode = outside_mode
        if inside_mode:
            settings.inside.mode = inside_mode
        if envelope_opacity is not None:
            settings.envelope_opacity = envelope_opacity
        return helpers.reference_frame(obj, scene)[0]
    finally:
        settings.outside.mode, settings.inside.mode, settings.envelope_opacity = saved


def test_passes_match_the_reference_with_the_other_region_hidden(empty_scene, tmp_path):
    obj, scene = volume_scene(tmp_path)
    scene.render.film_transparent = False          # the passes are premultiplied on a transparent film anyway
    enable_passes(scene)
    combined, extra = render_with_passes()
    assert set(extra) == set(PASS_NAMES)
    assert extra["Inside Only"].shape == (H, W, 4) and extra["Inside Mask"].shape == (H, W, 1)
    assert np.all(combined[..., 3] == 1.0)

    inside_ref = reference_with(obj, scene, outside_mode="hidden", envelope_opacity=0.0)
    outside_ref = reference_with(obj, scene, inside_mode="hidden", envelope_opacity=0.0)
    envelope_ref = reference_with(obj, scene, outside_mode="hidden", inside_mode="hidden", envelope_opacity=1.0)
    scene.render.film_transparent = True
    assert inside_ref[..., 3].max() > 0.3 and outside_ref[..., 3].max() > 0.3, "both regions should show"
    assert_close(extra["Inside Only"], inside_ref)
    assert_close(extra["Inside Mask"][..., 0], inside_ref[..., 3])
    assert_close(extra["Outside Only"], outside_ref)
    assert_close(extra["Envelope"][..., 0], envelope_ref[..., 3])
    # the Envelope pass is the surface's coverage: 1 where the ray meets the ball, 0 elsewhere
    assert 0.03 < (extra["Envelope"] > 0.99).mean() < 0.9
    # the inside is red, the outside grey: the regions really are separated
    inside, outside = extra["Inside Only"], extra["Outside Only"]
    lit_inside, lit_outside = inside[..., 3] > 0.2, outside[..., 3] > 0.2
    assert np.all(inside[..., 0][lit_inside] > 2.0 * inside[..., 2][lit_inside])
    assert np.abs(outside[..., 0] - outside[..., 2])[lit_outside].max() < 0.02
    for name, values in extra.items():
        helpers_png(f"/tmp/pass_{name.replace(' ', '_').lower()}.png", values)


def helpers_png(path, values):
    """Save a pass for looking at (mask passes as grey)."""
    import bpy
    rgba = values if values.shape[-1] == 4 else np.concatenate([np.repeat(values, 3, -1), np.ones_like(values)], -1)
    img = bpy.data.images.new("look", rgba.shape[1], rgba.shape[0], alpha=True, float_buffer=True)
    img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())
    img.filepath_raw, img.file_format = path, 'PNG'
    img.save()
    bpy.data.images.remove(img)


def test_disabled_passes_cost_no_draw(empty_scene, tmp_path, monkeypatch):
    from mida_paint.engine import frame
    obj, scene = volume_scene(tmp_path)
    calls = []
    original = frame.FrameRenderer.draw

    def counting(self, *args, **kwargs):
        calls.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(frame.FrameRenderer, "draw", counting)
    enable_passes(scene, ())
    _, extra = render_with_passes()
    assert extra == {} and len(calls) == 1
    calls.clear()
    enable_passes(scene, ("Inside Mask", "Inside Only"))     # one variant serves both
    _, extra = render_with_passes()
    assert set(extra) == {"Inside Mask", "Inside Only"} and len(calls) == 2


def test_passes_are_registered_for_the_compositor_and_multilayer_exr(empty_scene, tmp_path):
    import bpy
    obj, scene = volume_scene(tmp_path)
    enable_passes(scene)
    scene.view_layers[0].use_pass_z = True
    out = tmp_path / "frame.exr"
    from mida_paint.operators import cli
    cli.set_output_format(scene, *cli.MULTILAYER)
    scene.render.filepath = str(out)
    bpy.ops.render.render(write_still=True)
    # the compositor's Render Layers node offers every pass as an output socket
    tree = bpy.data.node_groups.new("Passes", "CompositorNodeTree")
    node = tree.nodes.new("CompositorNodeRLayers")
    node.scene = scene
    sockets = {s.name for s in node.outputs if s.enabled}
    assert set(PASS_NAMES) <= sockets and "Depth" in sockets
    # and the multilayer EXR's channel list (its header, written by OpenEXR) names them
    header = out.read_bytes()[:20000]
    for name in PASS_NAMES:
        assert f".{name}.".encode() in header, f"{name} missing from the EXR's channels"


def test_film_transparent_combined_alpha_over_equals_the_world_colour_render(empty_scene, tmp_path):
    """Premultiplied: Combined over a constant background (C + (1 - A) bg) equals the render with
    that world colour."""
    import bpy
    obj, scene = volume_scene(tmp_path)
    world = bpy.data.worlds.new("World")
    world.color = (0.2, 0.35, 0.5)
    scene.world = world
    transparent, _ = helpers.render_frame()
    scene.render.film_transparent = False
    opaque, _ = helpers.render_frame()
    assert 0.05 < transparent[..., 3].mean() < 0.95
    over = transparent[..., :3] + (1.0 - transparent[..., 3:4]) * np.array(world.color)
    np.testing.assert_allclose(over, opaque[..., :3], atol=1e-5)


def test_frame_alone_equals_the_frame_in_an_animation_bit_for_bit(empty_scene, tmp_path):
    """A growing envelope: final renders rebake the field from scratch, so frame 3 does not carry
    the round-off of incremental updates from frames 1 and 2."""
    import bpy
    from mida_paint.engine import envelope_gpu
    obj, scene = volume_scene(tmp_path)
    env = helpers.add_envelope(obj, [((0.3, 0.2, 0.1), 0.3)], opacity=0.4)
    growing = env.data.elements[-1]
    for frame, radius in ((1, 0.3), (2, 0.45), (3, 0.6)):
        growing.radius = radius
        growing.keyframe_insert("radius", frame=frame)
    animation = []
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        animation.append(helpers.render_frame()[0])
    envelope_gpu.retain(set())                         # a fresh process: no field baked yet
    scene.frame_set(3)
    alone = helpers.render_frame()[0]
    assert not np.array_equal(animation[1], animation[2]), "the envelope should change the frame"
    assert np.array_equal(alone, animation[2]), f"max difference {np.abs(alone - animation[2]).max():.3g}"
