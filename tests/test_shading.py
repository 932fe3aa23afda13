"""Blinn-Phong shading of MIDA, DVR and the isosurface, by a headlight or the scene's lights, and the
gradient-magnitude opacity modulation: the GPU against the reference; a keyframed light changes
the render at its frame."""

import math

import bpy
import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

from mida_paint.engine import snapshot
from mida_paint.reference import mida, shading
from mida_paint.reference.style import Light, RegionStyle

W, H = 32, 24


def shaded_scene(tmp_path, **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 6), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9, **style)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


def reference_with_lights(obj, scene, monkeypatch):
    """helpers.reference_frame with the scene's lights as the snapshot reads them."""
    lights = snapshot.take(bpy.context.evaluated_depsgraph_get()).lights
    render_volume = mida.render_volume
    monkeypatch.setattr(mida, "render_volume", lambda *a, **k: render_volume(*a, lights=lights, **k))
    try:
        return helpers.reference_frame(obj, scene)
    finally:
        monkeypatch.setattr(mida, "render_volume", render_volume)


def add_light(kind, location, energy, color=(1.0, 1.0, 1.0), target=(0.0, 0.0, 0.0), **settings):
    from mathutils import Vector
    data = bpy.data.lights.new(kind.title(), kind)
    data.energy, data.color = energy, color
    for key, value in settings.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(kind.title(), data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = (Vector(target) - Vector(location)).to_track_quat('-Z', 'Y').to_euler()
    return obj


@pytest.mark.parametrize("style", [
    dict(mode="mida", shade=True, gamma=0.0),
    dict(mode="mida", shade=True, gamma=-1.0, gradient_opacity=0.8),
    dict(mode="dvr", shade=True, absorption=5.0, specular=0.6, shininess=12.0),
    dict(mode="dvr", absorption=5.0, gradient_opacity=1.0),
    dict(mode="iso", iso_value=0.55, ambient=0.1, diffuse=0.9),
], ids=["mida", "mida-dvr-gradient", "dvr", "dvr-gradient-only", "iso"])
def test_shaded_modes_match_the_reference_under_the_headlight(empty_scene, tmp_path, style):
    obj, scene = shaded_scene(tmp_path, **style)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    for key in ("shade", "gradient_opacity"):        # and the shading is not a no-op
        if style.get(key):
            setattr(obj.data.mida.outside, key, type(style[key])(0))
    plain, _ = helpers.render_frame()
    assert np.abs(plain - gpu).max() > 0.05 or style["mode"] == "iso"


def test_scene_lights_sun_point_and_spot(empty_scene, tmp_path, monkeypatch):
    obj, scene = shaded_scene(tmp_path, mode="dvr", shade=True, light_source='SCENE', absorption=5.0,
                              specular=0.5)
    obj.data.mida.inside.mode = "iso"              # and the isosurface, inside the envelope
    obj.data.mida.inside.light_source = 'SCENE'
    obj.data.mida.inside.iso_value = 0.6
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.6)])
    headlight, _ = helpers.render_frame()
    add_light('SUN', (0.0, -3.0, 3.0), 2.0, color=(1.0, 0.8, 0.6))
    add_light('POINT', (1.0, 1.0, 0.8), 300.0, color=(0.4, 0.6, 1.0))
    add_light('SPOT', (-1.5, -1.5, 1.5), 800.0, spot_size=math.radians(40.0), spot_blend=0.3)
    gpu, _ = helpers.render_frame()
    ref, _ = reference_with_lights(obj, scene, monkeypatch)
    assert_close(gpu, ref)
    assert np.abs(gpu - headlight).max() > 0.1


def test_a_hidden_light_does_not_light(empty_scene, tmp_path):
    obj, scene = shaded_scene(tmp_path, mode="iso", iso_value=0.55, light_source='SCENE')
    sun = add_light('SUN', (0.0, -3.0, 3.0), 3.0, color=(1.0, 0.2, 0.2))
    red, _ = helpers.render_frame()
    sun.hide_render = True
    sun.hide_viewport = True
    assert snapshot.take(bpy.context.evaluated_depsgraph_get()).lights == []
    headlight, _ = helpers.render_frame()
    assert np.abs(red - headlight).max() > 0.1


def test_a_keyframed_light_changes_the_render_at_its_frame(empty_scene, tmp_path, monkeypatch):
    obj, scene = shaded_scene(tmp_path, mode="iso", iso_value=0.55, light_source='SCENE')
    sun = add_light('SUN', (0.0, -3.0, 3.0), 1.0)
    sun.data.keyframe_insert("energy", frame=1)
    sun.data.energy = 4.0
    sun.data.keyframe_insert("energy", frame=9)
    renders = {}
    for frame in (1, 5, 9):
        scene.frame_set(frame)
        renders[frame], _ = helpers.render_frame()
    ref, _ = reference_with_lights(obj, scene, monkeypatch)     # at frame 9
    assert_close(renders[9], ref)
    hit = renders[1][..., 3] > 0.5
    brightness = {f: renders[f][hit, :3].mean() for f in renders}
    assert brightness[1] < brightness[5] < brightness[9]
    scene.frame_set(1)
    again, _ = helpers.render_frame()
    assert np.abs(again - renders[1]).max() < 1e-6


def test_blinn_phong_closed_forms():
    """Facing a sun along the normal: ambient + diffuse + specular; a point light at distance d:
    power / (4 pi^2 d^2); outside a spot's cone: ambient only."""
    c = np.array([[0.5, 0.5, 0.5]])
    n = np.array([[0.0, 0.0, 1.0]])
    pos = np.zeros((1, 3))
    ray = np.array([[0.0, 0.0, -1.0]])
    k = (0.2, 0.6, 0.3, 10.0)
    sun = Light('SUN', (0, 0, 5), (0, 0, -1), (1, 1, 1), 2.0)
    assert np.allclose(shading.blinn_phong(c, n, pos, ray, k, [sun]), 0.1 + 2.0 * (0.3 + 0.3))
    point = Light('POINT', (0, 0, 2), (0, 0, -1), (1, 1, 1), 100.0)
    e = 100.0 / (4 * math.pi ** 2 * 4.0)
    assert np.allclose(shading.blinn_phong(c, n, pos, ray, k, [point]), 0.1 + e * (0.3 + 0.3))
    spot = Light('SPOT', (3, 0, 2), (0, 0, -1), (1, 1, 1), 100.0, spot_size=math.radians(30), spot_blend=0.1)
    assert np.allclose(shading.blinn_phong(c, n, pos, ray, k, [spot]), 0.1)
    # the headlight: the same as a sun behind the camera of strength 1
    assert np.allclose(shading.blinn_phong(c, n, pos, ray, k, []), 0.1 + 0.3 + 0.3)
    # two-sided: a normal facing away is turned towards the viewer
    assert np.allclose(shading.blinn_phong(c, -n, pos, ray, k, []), 0.1 + 0.3 + 0.3)
