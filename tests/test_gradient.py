"""The gradient texture (issue 19.6: shaded samples read one precomputed gradient instead of six volume
fetches; engine/volume_cache.py gradient_texture, gpu_shaders/gradient.comp, march_common.glsl
index_gradient): its texels equal their numpy twin bit for bit, whatever the values' span; the
interpolated voxel-centre differences equal the six-fetch central differences of the interpolated
volume, face voxels included; frames drawn with it match the reference and the six-fetch march; it
is built once per volume and format, not per frame; too large a volume falls back to the six
fetches. And the scene lights' loop is compiled in only where a style is lit by them."""

import numpy as np
import pytest

import helpers
from test_bricks import largest_texture
from test_envelope_render import read_3d_texture
from test_gpu_vs_reference import assert_close, smooth_random

from mida_paint import modes
from mida_paint.engine import volume_cache
from mida_paint.reference import shading
from mida_paint.reference.style import RegionStyle
from mida_paint.volume.sampling import trilinear

W, H = 32, 24
SHADED = dict(mode="dvr", shade=True, absorption=5.0, specular=0.6, shininess=12.0, gradient_opacity=0.5)


def six_fetch_gradient(values, p):
    """The march's gradient without the texture: f(p + e) - f(p - e) of the clamped interpolation."""
    return np.stack([trilinear(values, p + e) - trilinear(values, p - e) for e in np.eye(3)], -1)


def test_interpolated_centre_differences_equal_the_six_fetches_everywhere_in_the_box():
    # whole numbers of small span: the half floats hold every difference exactly, so the twin's
    # gradient must equal the six-fetch one to float64 rounding, in the outer half voxel too
    rng = np.random.default_rng(3)
    for shape in [(5, 7, 3), (2, 6, 4), (9, 8, 6)]:
        values = rng.integers(0, 100, shape).astype(np.float32)
        p = rng.uniform(-0.5, np.array(shape) - 0.5, (5000, 3))
        p[:500, 0] = rng.uniform(-0.5, 0.0, 500)          # the faces' outer half voxels
        p[500:1000, 1] = rng.uniform(shape[1] - 1.0, shape[1] - 0.5, 500)
        expected = six_fetch_gradient(values.astype(np.float64), p)
        assert np.abs(shading.index_gradient(values, p) - expected).max() < 1e-9
    # without the face factor the outer half voxel would differ (the test can fail)
    texels, e = shading.voxel_gradients(values)
    clamped = np.stack([trilinear(np.ldexp(texels[..., a].astype(np.float64), -e), p) for a in range(3)], -1)
    assert np.abs(clamped - expected).max() > 1.0


def test_voxel_gradients_scale_any_span_into_half_floats():
    base = smooth_random((8, 8, 8), 2)
    for scale, exponent in ((1.0, 14), (1e6, -6), (1e-4, 27), (40000.0, -2)):
        texels, e = shading.voxel_gradients(base * np.float32(scale))
        assert e == exponent
        assert np.isfinite(texels).all()
        exact = np.stack([np.gradient(base.astype(np.float64) * scale, axis=a) * 2 for a in range(3)], -1)
        inner = (slice(1, -1),) * 3
        # the inside voxels' central differences, to half precision relative to the span
        assert np.abs(np.ldexp(texels.astype(np.float64), -e)[inner] - exact[inner]).max() <= 2e-3 * scale


def captured_gradient():
    """Render a frame; returns it, the voxels the engine drew (the file's leaf box) and the gradient
    texture's four channels as the GPU built them (None where it made none)."""
    read = {}

    def grab(color, depth):
        entry = next(iter(volume_cache._entries.values()))
        tex = volume_cache.cached_gradient(entry)
        read["values"] = entry.grid.values
        read["texels"] = None if tex is None else \
            np.stack([read_3d_texture(tex, entry.grid.shape, "RGBA16F", c) for c in range(4)], -1)
    frame, _ = helpers.render_frame_with(grab)
    return frame, read["values"], read["texels"]


def shaded_scene(tmp_path, values, fmt='R32F', **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.1,) * 3)
    low, high = float(values.min()), float(values.max())
    obj = helpers.add_volume(path, low=low + 0.25 * (high - low), high=low + 0.9 * (high - low),
                             **{**SHADED, **style})
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H, fmt=fmt)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


@pytest.mark.parametrize("scale", [1.0, 3.0e5, 2.0e-3], ids=["unit", "wide-span", "narrow-span"])
def test_the_gpu_gradient_texture_equals_its_twin_bit_for_bit(empty_scene, tmp_path, scale):
    values = smooth_random((12, 10, 8), 5) * np.float32(scale) + np.float32(scale)
    shaded_scene(tmp_path, values)
    _, drawn, texels = captured_gradient()
    twin, exponent = shading.voxel_gradients(drawn)
    assert texels is not None, "the shaded frame should have made the gradient texture"
    assert np.array_equal(texels[..., :3], twin.astype(np.float32))
    assert (texels[..., 3] == exponent).all()


@pytest.mark.parametrize("fmt", ['R32F', 'R16F'])
def test_frames_with_the_texture_match_the_reference_and_the_six_fetches(empty_scene, tmp_path, monkeypatch, fmt):
    obj, scene = shaded_scene(tmp_path, smooth_random((16, 16, 8), 6), fmt=fmt)
    builds = volume_cache.counters["gradient_builds"]
    gpu, _ = helpers.render_frame()
    assert volume_cache.counters["gradient_builds"] == builds + 1
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    monkeypatch.setattr(volume_cache, "gradient_texture", lambda entry, fmt: None)
    six, _ = helpers.render_frame()
    assert np.abs(six - gpu).max() < 2e-3          # the half floats' rounding alone
    assert_close(six, ref)


def test_built_once_per_volume_and_format(empty_scene, tmp_path):
    obj, scene = shaded_scene(tmp_path, smooth_random((16, 16, 8), 6))
    builds = volume_cache.counters["gradient_builds"]
    helpers.render_frame()
    scene.camera.location.x += 0.3                     # a camera move reuses it
    obj.data.mida.outside.specular = 0.1               # and so does a style change
    helpers.render_frame()
    assert volume_cache.counters["gradient_builds"] == builds + 1
    scene.mida.texture_format = 'R16F'                 # other voxels: built again
    helpers.render_frame()
    assert volume_cache.counters["gradient_builds"] == builds + 2


def test_unshaded_styles_make_no_gradient_texture(empty_scene, tmp_path):
    shaded_scene(tmp_path, smooth_random((16, 16, 8), 6), shade=False, gradient_opacity=0.0)
    builds = volume_cache.counters["gradient_builds"]
    helpers.render_frame()
    assert volume_cache.counters["gradient_builds"] == builds


def test_a_gradient_over_the_largest_texture_falls_back_to_six_fetches(empty_scene, tmp_path):
    values = smooth_random((16, 16, 8), 6)
    obj, scene = shaded_scene(tmp_path, values)
    builds = volume_cache.counters["gradient_builds"]
    # room for the R32F voxels (4 bytes each) in one texture, not for their RGBA16F gradient (8)
    with largest_texture(texture_bytes=values.size * 6):
        gpu, _, texels = captured_gradient()
        assert texels is None and volume_cache.counters["gradient_builds"] == builds
        ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)


def test_scene_lights_compiled_in_only_where_a_style_is_lit_by_them():
    assert "WITH_SCENE_LIGHTS" not in modes.features((RegionStyle(mode="dvr", shade=True),))
    assert "WITH_SCENE_LIGHTS" in modes.features((RegionStyle(mode="dvr", shade=True, light_source="SCENE"),))
    assert "WITH_SCENE_LIGHTS" in modes.features((RegionStyle(mode="iso", light_source="SCENE"),))
    assert "WITH_SCENE_LIGHTS" not in modes.features((RegionStyle(mode="dvr", light_source="SCENE"),))  # unshaded
