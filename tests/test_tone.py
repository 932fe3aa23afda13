"""Tone (issue 19.7): the view transform a scene's styles want (modes/tone.py), where MIDA Paint sets it
and where it leaves the user's own (operators/view_transform.py), the CLI's --view-transform and
--exposure, and that Blender's colour management reaches what the engine renders: a background
render's PNG is the OCIO view transform of the linear frame the engine wrote (the closed-form sRGB
encoding under Standard), so a sun's highlights clip under Standard and roll off under AgX."""

import os

import bpy
import numpy as np
import pytest

import helpers
from test_cli import error_line, png_pixels, run_main
from test_presets import ct_head
from test_shading import add_light

from mida_paint.modes import tone
from mida_paint.operators import view_transform, window_presets
from mida_paint.reference.style import RegionStyle

W, H = 48, 40
TF2D_RECT = ((0.2, 0.8, 0.0, 10.0, 1.0, 0.9, 0.8, 0.6),)


# -- the rule ------------------------------------------------------------------

@pytest.mark.parametrize("style, wanted", [
    (dict(mode="mida"), "Standard"),
    (dict(mode="mida", shade=True), "Standard"),                       # the headlight: about [0, 1]
    (dict(mode="mida", shade=True, light_source="SCENE"), "AgX"),
    (dict(mode="dvr", light_source="SCENE"), "Standard"),              # scene lights, but unshaded
    (dict(mode="dvr", shade=True, light_source="SCENE"), "AgX"),
    (dict(mode="dvr2d", shade=True, light_source="SCENE", tf2d=TF2D_RECT), "AgX"),
    (dict(mode="iso", light_source="SCENE"), "AgX"),                   # always shaded: no switch
    (dict(mode="iso"), "Standard"),
    (dict(mode="mip", shade=True, light_source="SCENE"), "Standard"),  # no shading capability
    (dict(mode="minip", shade=True, light_source="SCENE"), "Standard"),
    (dict(mode="cinematic"), "AgX"),                                   # traces rays: the World, bounces
    (dict(mode="cinematic", low=0.5, high=0.5), "Standard"),           # an empty range draws nothing
    (dict(mode="hidden", shade=True, light_source="SCENE"), "Standard"),
], ids=["mida", "mida-headlight", "mida-scene", "dvr-unshaded-scene", "dvr-scene", "dvr2d-scene", "iso-scene",
        "iso-headlight", "mip", "minip", "cinematic", "cinematic-empty", "hidden"])
def test_the_view_transform_each_kind_of_style_wants(style, wanted):
    assert tone.view_transform([RegionStyle(**style)]) == wanted
    # one lit style among unlit ones is enough: its highlights would clip
    assert tone.view_transform([RegionStyle(mode="mida"), RegionStyle(**style), RegionStyle(mode="mip")]) == wanted
    assert tone.view_transform([]) == "Standard"


# -- where MIDA Paint sets it, and where it does not ------------------------------

def lit_ct_scene(tmp_path, light_source='SCENE', view='Standard'):
    """The CT-like head in CT Skin (DVR, shaded) lit by a sun of strength 3."""
    path = helpers.write_vdb(tmp_path / "ct.vdb", ct_head(), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=-400.0, high=200.0)
    obj.location = (-0.92, -0.92, -0.76)
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        assert window_presets.apply_window_preset(style, "CT Skin")
        style.light_source = light_source
    scene = helpers.setup_render(W, H, transparent=False)
    scene.view_settings.view_transform = view
    scene.render.dither_intensity = 0.0       # Blender's dither would add noise to the 8-bit PNG
    helpers.add_camera((2.4, -2.0, 1.4))
    add_light('SUN', (1.0, -3.0, 3.0), 3.0)
    return obj, scene


def test_a_scene_follows_its_styles_only_while_it_has_the_transform_mida_chose(empty_scene, tmp_path):
    obj, scene = lit_ct_scene(tmp_path, light_source='HEADLIGHT', view='AgX')
    assert view_transform.follow_styles(scene) is None      # a scene MIDA Paint never set keeps its own
    assert scene.view_settings.view_transform == 'AgX'
    assert view_transform.set_by_styles(scene) == 'Standard'    # as when MIDA Paint builds the scene
    assert scene[view_transform.RECORD_KEY] == 'Standard'
    obj.data.mida.outside.light_source = 'SCENE'
    assert view_transform.follow_styles(scene) == 'AgX'
    assert (scene.view_settings.view_transform, scene.view_settings.look) == ('AgX', 'None')
    scene.view_settings.view_transform = 'Filmic'           # the user's choice
    obj.data.mida.outside.light_source = 'HEADLIGHT'
    assert view_transform.follow_styles(scene) is None
    assert scene.view_settings.view_transform == 'Filmic'
    view_transform.set_by_user(scene, 'Khronos PBR Neutral')    # a name asked for: no longer followed
    assert view_transform.RECORD_KEY not in scene
    with pytest.raises(ValueError, match="unknown view transform 'Nope'.*use auto or one of Standard"):
        view_transform.set_by_user(scene, 'Nope')
    assert scene.view_settings.view_transform == 'Khronos PBR Neutral'
    assert {'Standard', 'AgX', 'Filmic'} <= set(view_transform.names(scene))


def test_applying_a_preset_from_the_menu_follows_the_styles(empty_scene, tmp_path):
    obj, scene = lit_ct_scene(tmp_path, light_source='HEADLIGHT')
    view_transform.set_by_styles(scene)
    preset = tmp_path / "Lit Skin.py"
    preset.write_text("import bpy\nstyle = bpy.context.mida_style\nstyle.shade = True\n"
                      "style.light_source = 'SCENE'\n")

    def apply_from_menu(style):
        with bpy.context.temp_override(mida_style=style):
            assert bpy.ops.script.execute_preset(filepath=str(preset), menu_idname="MIDA_MT_window_presets") \
                == {'FINISHED'}
    apply_from_menu(obj.data.mida.outside)
    assert obj.data.mida.outside.light_source == 'SCENE'
    assert scene.view_settings.view_transform == 'AgX'
    scene.view_settings.view_transform = 'Standard'         # the user's: a later preset leaves it
    apply_from_menu(obj.data.mida.inside)
    assert scene.view_settings.view_transform == 'Standard'


# -- the CLI -----------------------------------------------------------------------

@pytest.fixture
def head_vdb(tmp_path, addon):
    return helpers.write_vdb(tmp_path / "head.vdb", ct_head(), voxel_size=(0.8, 0.8, 0.8))


@pytest.mark.parametrize("options, wanted, recorded", [
    ([], 'Standard', True),                                      # the import's looks: unlit or headlit
    (["--mode", "cinematic"], 'AgX', True),                      # path-traced: auto
    (["--mode", "iso", "--view-transform", "auto"], 'Standard', True),
    (["--view-transform", "Filmic"], 'Filmic', False),
], ids=["default", "cinematic", "auto", "named"])
def test_the_cli_chooses_the_view_transform(capsys, tmp_path, head_vdb, options, wanted, recorded):
    code, out, err = run_main(capsys, "render", head_vdb, "-o", tmp_path / "x.png", "--size", 8, 8, *options)
    assert code == 0, err
    scene = bpy.context.scene
    assert scene.view_settings.view_transform == wanted
    assert (view_transform.RECORD_KEY in scene) == recorded
    assert scene.view_settings.exposure == 0.0


def test_a_blend_keeps_its_own_view_transform_unless_mida_chose_it(capsys, tmp_path, head_vdb):
    saved = tmp_path / "scene.blend"
    code, _, err = run_main(capsys, "render", head_vdb, "-o", tmp_path / "a.png", "--size", 8, 8,
                            "--save-blend", saved, "--exposure", -1.5)
    assert code == 0, err
    code, _, err = run_main(capsys, "render", saved, "-o", tmp_path / "b.png", "--size", 8, 8, "--mode", "cinematic")
    assert code == 0, err
    assert bpy.context.scene.view_settings.view_transform == 'AgX'     # MIDA's choice follows the styles
    assert bpy.context.scene.view_settings.exposure == -1.5
    bpy.context.scene.view_settings.view_transform = 'Filmic'          # a user's .blend
    bpy.ops.wm.save_as_mainfile(filepath=str(saved))
    code, _, err = run_main(capsys, "render", saved, "-o", tmp_path / "c.png", "--size", 8, 8, "--mode", "mida")
    assert code == 0, err
    assert bpy.context.scene.view_settings.view_transform == 'Filmic'


@pytest.mark.parametrize("options, message", [
    (["--view-transform", "Nope"], "argument --view-transform: expected auto or one of Standard, "),
    (["--exposure", "40"], "argument --exposure: must be from -32 to 32, got 40"),
    (["--exposure", "nan"], "argument --exposure: expected a finite number"),
])
def test_the_cli_refuses_bad_tone_options(capsys, tmp_path, head_vdb, options, message):
    output = tmp_path / "x.png"
    code, _, err = run_main(capsys, "render", head_vdb, "-o", output, *options)
    assert message in error_line(code, err)
    assert not output.exists()


# -- Blender's colour management reaches the engine's frames ------------------------------

def ocio_view(linear, view):
    """The display colour of scene-linear RGB through Blender's OCIO config (display sRGB, the view),
    applied by the OpenColorIO library: Blender's colour management, reached by another path."""
    bpy.utils.expose_bundled_modules()
    import PyOpenColorIO as ocio
    config = ocio.Config.CreateFromFile(os.path.join(bpy.utils.resource_path('LOCAL'), "datafiles",
                                                     "colormanagement", "config.ocio"))
    transform = ocio.DisplayViewTransform(src=ocio.ROLE_SCENE_LINEAR, display="sRGB", view=view)
    rgb = np.ascontiguousarray(linear[..., :3], np.float32).reshape(-1, 3)
    config.getProcessor(transform).getDefaultCPUProcessor().applyRGB(rgb)
    return np.clip(rgb, 0.0, 1.0).reshape(linear.shape[:-1] + (3,))     # (Standard passes values above 1 on)


def srgb_encode(linear):
    """The sRGB transfer function (IEC 61966-2-1), what Standard is."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def render_png(scene, path):
    scene.render.filepath = str(path)
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    with helpers.FrameCapture() as capture:
        bpy.ops.render.render(write_still=True)
    return capture.frames[-1][0], png_pixels(path)[..., :3]


def test_a_lit_ct_clips_under_standard_and_rolls_off_under_agx(empty_scene, tmp_path):
    obj, scene = lit_ct_scene(tmp_path)
    assert view_transform.set_by_styles(scene) == 'AgX'
    linear, agx = render_png(scene, tmp_path / "agx.png")
    scene.view_settings.view_transform = 'Standard'
    linear_again, standard = render_png(scene, tmp_path / "standard.png")
    np.testing.assert_array_equal(linear, linear_again)     # the engine's frame is the same: only the display changes
    assert np.all(linear[..., 3] == 1.0)
    helpers.save_png_if_asked("tone_agx", np.dstack([agx, np.ones(agx.shape[:2])]))
    helpers.save_png_if_asked("tone_standard", np.dstack([standard, np.ones(standard.shape[:2])]))
    # the PNGs are Blender's view transforms of the engine's linear frame, to 8-bit rounding
    assert np.abs(standard - srgb_encode(linear[..., :3])).max() <= 1.0 / 255 + 1e-6
    assert np.abs(agx - ocio_view(linear, "AgX")).max() <= 1.0 / 255 + 1e-6
    assert np.abs(standard - ocio_view(linear, "Standard")).max() <= 1.0 / 255 + 1e-6
    # the sun lights the skin above 1: white under Standard, shades kept under AgX
    hot = linear[..., :3].min(axis=-1) > 1.05
    assert hot.mean() > 0.05, hot.mean()
    assert np.all(standard[hot] == 1.0)
    assert agx[hot].max() < 1.0
    brightness = linear[..., :3].sum(axis=-1)[hot]
    assert np.corrcoef(brightness, agx[hot].sum(axis=-1))[0, 1] > 0.9     # brighter stays brighter
    shades = [len(np.unique(np.round(png[hot] * 255).astype(int), axis=0)) for png in (standard, agx)]
    assert shades[0] == 1 and shades[1] >= 20, shades


def test_an_unlit_frame_stays_exact_under_the_transform_the_rule_picks(empty_scene, tmp_path):
    obj, scene = lit_ct_scene(tmp_path, light_source='HEADLIGHT', view='AgX')
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        style.mode, style.shade = 'mida', False
    assert view_transform.set_by_styles(scene) == 'Standard'
    linear, png = render_png(scene, tmp_path / "mida.png")
    assert linear[..., :3].max() > 0.3
    assert np.abs(png - srgb_encode(linear[..., :3])).max() <= 1.0 / 255 + 1e-6
