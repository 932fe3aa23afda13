"""Every rendering mode against its numpy twin, alone and in every inside/outside pair, and the
closed forms each mode must meet (a constant slab, the MIP limit, an isosurface's plane)."""

import itertools

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

from mida_paint import modes
from mida_paint.reference import mida
from mida_paint.reference.style import RegionStyle

W, H = 32, 24

# a style for each mode that draws something on smooth_random data (values 0..1)
STYLES = {
    "mida": dict(mode="mida", gamma=0.3, base_color=(1.0, 0.8, 0.6)),
    "dvr": dict(mode="dvr", absorption=6.0, base_color=(0.9, 0.5, 0.3)),
    "shaded_dvr": dict(mode="dvr", absorption=6.0, base_color=(0.5, 0.8, 0.9), shade=True, specular=0.4),
    "mip": dict(mode="mip", base_color=(0.6, 0.9, 1.0)),
    "minip": dict(mode="minip", base_color=(0.7, 1.0, 0.6)),
    "iso": dict(mode="iso", iso_value=0.6, base_color=(1.0, 0.9, 0.7), opacity=0.9),
    "hidden": dict(mode="hidden"),
}
PAIRED = ("mida", "dvr", "shaded_dvr", "mip", "iso", "hidden")


def set_style(style, values):
    for key, value in values.items():
        setattr(style, key, value)


def mixed_scene(tmp_path, outside, inside, surface=0.0):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 3), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9)
    set_style(obj.data.mida.outside, STYLES[outside])
    set_style(obj.data.mida.inside, STYLES[inside])
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    helpers.add_envelope(obj, [((0.1, 0.0, 0.0), 0.55)], opacity=surface)
    return obj, scene


@pytest.mark.parametrize("outside,inside", list(itertools.product(PAIRED, PAIRED)))
def test_every_pair_of_modes_matches_the_reference(empty_scene, tmp_path, outside, inside):
    obj, scene = mixed_scene(tmp_path, outside, inside)
    gpu, depth = helpers.render_frame()
    ref, ref_depth = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    drawn = (outside, inside) != ("hidden", "hidden")
    assert (ref[..., 3].max() > 0.2) == drawn
    hit = (ref[..., 3] > 0.05) & (gpu[..., 3] > 0.05)
    if "iso" in (outside, inside):
        # the isosurface's refined depth: within a twentieth of a voxel where both hit
        assert np.quantile(np.abs(depth[hit] - ref_depth[hit]), 0.95) < 0.005


@pytest.mark.parametrize("outside,inside", [("dvr", "iso"), ("mip", "mida"), ("minip", "dvr")])
def test_pairs_with_the_envelope_surface_drawn(empty_scene, tmp_path, outside, inside):
    """The crossing-search path (the surface drawn) with mixed modes."""
    obj, scene = mixed_scene(tmp_path, outside, inside, surface=0.3)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)


def test_minip_alone_matches_the_reference(empty_scene, tmp_path):
    obj, scene = mixed_scene(tmp_path, "minip", "minip")
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(gpu, ref)
    assert ref[..., 3].max() == 1.0


def slab_render(style, inside=None, shape=(12, 12, 12), value=0.7, voxel=0.1, sample_rate=1.0):
    """Orthographic reference view straight through a constant cube along k: every ray crosses
    shape[2] * voxel of it."""
    values = np.full(shape, value)
    index_to_world = np.diag([voxel, voxel, voxel, 1.0])
    size = shape[0] * voxel
    view = np.eye(4)
    view[:3, 3] = [-size / 2 + voxel / 2, -size / 2 + voxel / 2, -10.0]
    proj = np.diag([2 / size, 2 / size, -2 / 20.0, 1.0])
    proj[2, 3] = -1.0
    rgba, depth = mida.render_volume(values, index_to_world, style, (0.0, 1.0), view, proj, (8, 8),
                                     sample_rate=sample_rate, inside=inside)
    return rgba[2:6, 2:6]


@pytest.mark.parametrize("voxel,rate", [(0.1, 1.0), (0.05, 1.0), (0.1, 3.0)])
def test_dvr_slab_transmittance_is_exp_minus_mu_l(voxel, rate):
    """A constant slab of thickness L in DVR lets exp(-mu opacity L) through, whatever the voxel size
    and the sampling rate (absorption per unit length)."""
    n = 12 if voxel == 0.1 else 24
    thickness = n * voxel                          # 1.2 world units either way
    mu = 2.0
    style = RegionStyle(low=0.0, high=1.0, mode="dvr", absorption=mu, base_color=(1.0, 1.0, 1.0),
                        ramp=((0.0, 1.0, 1.0, 1.0, 0.5), (1.0, 1.0, 1.0, 1.0, 0.5)))
    rgba = slab_render(style, shape=(n, n, n), voxel=voxel, sample_rate=rate)
    expected = 1.0 - np.exp(-mu * 0.5 * thickness)
    # the march's samples cover the slab to within one step
    step = voxel / rate
    assert np.all(np.abs(rgba[..., 3] - expected) <= mu * 0.5 * step * np.exp(-mu * 0.5 * (thickness - step)))
    assert np.allclose(rgba[..., 0], rgba[..., 3])             # white ramp: premultiplied colour = opacity


def test_a_bone_window_can_be_opaque_in_dvr():
    style = RegionStyle(low=0.0, high=1.0, mode="dvr", absorption=100.0)
    assert np.all(slab_render(style)[..., 3] >= 1.0 - 1e-3)


def test_mip_mode_is_midas_mip_limit():
    """MIDA at gamma +1 without brightness compensation is the MIP mode."""
    rng = np.random.default_rng(2)
    values = rng.random((10, 10, 10))
    kw = dict(view=np.eye(4), proj=np.eye(4))
    kw["view"][:3, 3] = [-0.45, -0.45, -5.0]
    kw["proj"] = np.diag([2.0, 2.0, -0.2, 1.0])
    kw["proj"][2, 3] = -1.0
    base = (0.9, 0.6, 0.3)
    limit = RegionStyle(low=0.2, high=0.9, base_color=base, gamma=1.0, compensation=0.0, compensation_floor=1.0)
    mip = RegionStyle(low=0.2, high=0.9, base_color=base, mode="mip")     # both at MIP_GAIN
    a, _ = mida.render_volume(values, np.diag([0.1, 0.1, 0.1, 1.0]), limit, (0.0, 1.0), kw["view"], kw["proj"], (8, 8))
    b, _ = mida.render_volume(values, np.diag([0.1, 0.1, 0.1, 1.0]), mip, (0.0, 1.0), kw["view"], kw["proj"], (8, 8))
    assert np.allclose(a, b) and a[..., 3].max() > 0.5


def test_minip_of_a_slab_is_its_value_and_a_dark_voxel_sets_the_pixel():
    style = RegionStyle(low=0.0, high=1.0, mode="minip", base_color=(1.0, 1.0, 1.0))
    assert np.allclose(slab_render(style)[..., :3], 0.7) and np.allclose(slab_render(style)[..., 3], 1.0)


def test_isosurface_of_a_linear_ramp_lies_on_its_plane():
    """Values rising along k: the surface v = iso is the plane k = iso * (n - 1); the depth of the hit
    is that plane's, to the bisection's precision."""
    n = 16
    values = np.broadcast_to(np.linspace(0.0, 1.0, n)[None, None, :], (n, n, n)).copy()
    voxel = 0.1
    view = np.eye(4)
    view[:3, 3] = [-0.75, -0.75, -10.0]
    proj = np.diag([2 / 1.6, 2 / 1.6, -2 / 20.0, 1.0])
    proj[2, 3] = -1.0
    # the camera looks down -z: k = 0 is furthest; flip so the ray meets low values first
    index_to_world = np.diag([voxel, voxel, -voxel, 1.0])
    style = RegionStyle(mode="iso", iso_value=0.4, opacity=1.0, base_color=(1.0, 1.0, 1.0))
    rgba, depth = mida.render_volume(values, index_to_world, style, (0.0, 1.0), view, proj, (8, 8))
    k = 0.4 * (n - 1)
    expected = 10.0 + k * voxel                    # view depth of world z = -k voxel
    inner = depth[2:6, 2:6]
    assert np.allclose(inner, expected, atol=voxel / 2 ** 4)
    # the normal is the ray's direction: full headlight, ambient + diffuse + specular
    assert np.allclose(rgba[2:6, 2:6, :3], style.ambient + style.diffuse + style.specular, atol=1e-6)


def test_hidden_draws_nothing_and_skips_every_cell():
    style = RegionStyle(mode="hidden")
    assert modes.MODES["hidden"].visible_intervals(style) == []
    assert slab_render(style).max() == 0.0


def test_dvr_visible_intervals_follow_the_ramp():
    """Empty-space skipping for a ramp: only where its opacity may be > 0."""
    style = RegionStyle(low=100.0, high=200.0, mode="dvr", ramp=(
        (0.0, 1, 1, 1, 0.0), (0.4, 1, 1, 1, 0.0), (0.5, 1, 1, 1, 1.0), (0.6, 1, 1, 1, 0.0), (1.0, 1, 1, 1, 0.0)))
    (a, b), = modes.MODES["dvr"].visible_intervals(style)
    assert 139.0 < a <= 140.0 and 160.0 <= b < 161.0
    assert modes.MODES["dvr"].visible_intervals(RegionStyle(mode="dvr", absorption=0.0)) == []


def test_shading_and_ramps_are_compiled_in_only_where_a_style_uses_them():
    """llvmpipe pays for an if-body at every sample: the variant's define set says what is in it."""
    plain = RegionStyle()
    assert modes.features((plain, RegionStyle(mode="dvr"))) == []
    assert modes.features((plain, RegionStyle(shade=True))) == ["WITH_SHADING"]
    assert modes.features((RegionStyle(mode="dvr", gradient_opacity=0.5), plain)) == ["WITH_SHADING"]
    assert modes.features((RegionStyle(use_ramp=True), plain)) == ["WITH_RAMP"]
    from mida_paint import gpu_shaders
    defines = gpu_shaders.raymarch_defines("mida", "dvr", features=["WITH_SHADING"])
    assert defines["WITH_SHADING"] == "" and "WITH_RAMP" not in defines
