"""Style presets through Blender's preset system: each applies a whole style (mode, colour ramp,
shading) to either region, renders as the reference does, and survives a saved .blend."""

import bpy
import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close

from mida_paint.operators import window_presets

W, H = 40, 32
WHOLE_STYLE = {"CT Skin": "dvr", "CT Bone": "dvr", "CT Vessels (Contrast)": "dvr", "CT Lung": "dvr",
               "CT Soft Tissue": "mida", "MR Brain": "mida", "MR Head": "dvr"}


def ct_head():
    """A smooth CT-like head: air, soft tissue, a bone shell, HU."""
    idx = np.indices((24, 24, 20), dtype=np.float64)
    centre = (np.array((24, 24, 20)) - 1) / 2
    r = np.sqrt(sum(((idx[a] - centre[a]) / (0.42 * 24)) ** 2 for a in range(3)))
    values = -1000 + 1040 / (1 + np.exp((r - 1.0) * 25)) + 860 * np.exp(-((r - 0.85) / 0.06) ** 2)
    return values.astype(np.float32)


# the presets that take ambient occlusion (docs/looks.md: judged on a real chest CT): (strength, radius)
OCCLUDED = {"CT Bone": (1.0, 0.012)}


def head_scene(tmp_path):
    path = helpers.write_vdb(tmp_path / "ct.vdb", ct_head(), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=-400.0, high=200.0)
    obj.location = (-0.92, -0.92, -0.76)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    return obj, scene


def test_every_builtin_preset_sets_a_whole_style_on_either_region(empty_scene):
    volume = bpy.data.volumes.new("V")
    assert set(WHOLE_STYLE) <= set(window_presets.preset_names())
    for name, mode in WHOLE_STYLE.items():
        for style in (volume.mida.outside, volume.mida.inside):
            style.range_low, style.range_high = 11.0, 22.0
            assert window_presets.apply_window_preset(style, name)
            assert style.mode == mode and style.shade, name
            if mode == "dvr":
                assert style.ramp is not None and len(style.ramp.color_ramp.elements) >= 3
                opacity = [e.color[3] for e in style.ramp.color_ramp.elements]
                assert opacity[0] == 0.0 and max(opacity) > 0.5       # transparent at the low end
            if name.startswith("MR"):
                assert (style.range_low, style.range_high) == (11.0, 22.0)   # MR keeps its range
            # shadows and occlusion are part of the whole style: what the region had before goes
            style.shadow_strength = style.ao_strength = 0.77
            assert window_presets.apply_window_preset(style, name)
            strength, radius = OCCLUDED.get(name, (0.0, None))
            assert style.ao_strength == pytest.approx(strength) and style.shadow_strength == 0.0, name
            if radius is not None:
                assert style.ao_radius == pytest.approx(radius), name
    assert volume.mida.outside.ramp != volume.mida.inside.ramp     # each region its own ramp
    assert not window_presets.apply_window_preset(volume.mida.outside, "No Such Preset")


@pytest.mark.parametrize("outside,inside", [("CT Skin", "CT Bone"), ("CT Soft Tissue", "CT Vessels (Contrast)")])
def test_presets_render_as_the_reference(empty_scene, tmp_path, outside, inside):
    obj, scene = head_scene(tmp_path)
    assert window_presets.apply_window_preset(obj.data.mida.outside, outside)
    assert window_presets.apply_window_preset(obj.data.mida.inside, inside)
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        style.ao_strength = 0.0     # the twin frame has no illumination volume (test_illumination checks it)
    helpers.add_envelope(obj, [((0.5, -0.5, 0.3), 0.6)])
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    assert gpu[..., 3].max() > 0.9


def test_presets_survive_a_saved_blend(empty_scene, tmp_path):
    obj, scene = head_scene(tmp_path)
    window_presets.apply_window_preset(obj.data.mida.outside, "CT Skin")
    window_presets.apply_window_preset(obj.data.mida.inside, "CT Bone")
    helpers.add_envelope(obj, [((0.5, -0.5, 0.3), 0.6)])
    before, _ = helpers.render_frame()
    values = obj.data.mida.inside.values()
    ramp = [tuple(e.color) + (e.position,) for e in obj.data.mida.inside.ramp.color_ramp.elements]
    path, name = str(tmp_path / "presets.blend"), obj.data.name
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    inside = bpy.data.volumes[name].mida.inside
    assert {k: v for k, v in inside.values().items() if k != "ramp"} == \
        {k: v for k, v in values.items() if k != "ramp"}
    assert [tuple(e.color) + (e.position,) for e in inside.ramp.color_ramp.elements] == ramp
    after, _ = helpers.render_frame()
    assert np.abs(after - before).max() < 1e-6


def test_a_preset_with_occlusion_darkens_and_only_darkens(empty_scene, tmp_path):
    """Occlusion scales the ambient and headlight terms by mix(1, AO, strength) <= 1: the preset's
    frame is nowhere brighter than the same style without it, nor more or less opaque, and darker
    where the bone shell hides its own inside."""
    obj, scene = head_scene(tmp_path)
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        assert window_presets.apply_window_preset(style, "CT Bone")
        style.ao_radius = 0.3       # the preset's 12 mm at 0.001 units per mm; this head is 1.9 units across
    occluded, _ = helpers.render_frame()
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        style.ao_strength = 0.0
    plain, _ = helpers.render_frame()
    assert np.abs(occluded[..., 3] - plain[..., 3]).max() < 1e-5
    assert (occluded[..., :3] <= plain[..., :3] + 1e-5).all()
    covered = plain[..., 3] > 0.5
    assert covered.sum() > 50
    assert (plain[..., :3] - occluded[..., :3])[covered].mean() > 0.01
