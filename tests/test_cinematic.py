"""The cinematic mode (Monte Carlo volumetric path tracing) against independent truth: closed forms
(the white furnace, a homogeneous slab's transmittance and single scattering under a sun), the error
falling as 1 / sqrt(N), the numpy Monte Carlo twin (reference/modes/cinematic.py) within confidence
intervals, and frames that depend on their frame number alone. Fixed seeds (the shader's streams are
a function of pixel, frame and sample), small volumes, no retries."""

import math

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random

from mida_paint import gpu_shaders, modes
from mida_paint.reference.modes import cinematic as twin
from mida_paint.reference.style import Light, RegionStyle

W = H = 16


def add_sun(direction, energy, color=(1.0, 1.0, 1.0)):
    """A sun shining along direction (world)."""
    import bpy
    from mathutils import Vector
    data = bpy.data.lights.new("Sun", 'SUN')
    data.energy, data.color = energy, color
    obj = bpy.data.objects.new("Sun", data)
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_euler = Vector(direction).to_track_quat('-Z', 'Y').to_euler()
    return obj


def set_world(color):
    import bpy
    world = bpy.data.worlds.new("World")
    world.color = color
    bpy.context.scene.world = world


def slab_scene(tmp_path, shape=(24, 24, 4), voxel=0.1, density=2.0, albedo=(1.0, 1.0, 1.0), samples=16,
               transparent=True, **style):
    """A homogeneous slab (value 1 everywhere: ramp opacity 1, albedo its base colour) of shape voxels,
    centred on the origin, seen along -z by an orthographic camera that sees only its middle."""
    values = np.ones(shape, np.float32)
    values[0, 0, 0] = 0.0         # a constant volume has no range to import; one corner voxel off it
    path = helpers.write_vdb(tmp_path / "slab.vdb", values, voxel_size=(voxel,) * 3)
    obj = helpers.add_volume(path, low=0.0, high=1.0, mode="cinematic", base_color=albedo, density=density,
                             **style)
    obj.location = tuple(-0.5 * voxel * (n - 1) for n in shape)
    scene = helpers.setup_render(W, H, transparent=transparent, jitter=True, samples=samples)
    helpers.add_camera((0.0, 0.0, 5.0), ortho_scale=0.4 * voxel * min(shape[:2]))
    return obj, scene


def test_the_mode_takes_over_the_ray_through_its_entry_alone():
    """A tracing mode is an entry property: the march sees none of its samples, the dispatch calls its
    trace, and a pass without it compiles neither."""
    assert [m for m in modes.NAMES if modes.MODES[m].traces_ray] == ["cinematic"]
    mixed = gpu_shaders.region_dispatch("dvr", "cinematic")
    assert "return inside ? false : dvr_sees(s, min_max);" in mixed
    assert "return inside ? 0.0 : dvr_accumulate(acc, s, v, x);" in mixed
    assert "t = min(t, cinematic_trace(acc, ray, full_px));" in mixed
    assert "return inside ? true : false;" in mixed
    plain = gpu_shaders.raymarch_source("dvr", "dvr")
    assert "cinematic" not in plain and "return false;" in gpu_shaders.region_dispatch("dvr", "dvr")


def test_majorants_bound_the_ramp_everywhere():
    """Each part's majorant bounds the interpolated ramp's opacity over the part (dense sampling)."""
    rng = np.random.default_rng(3)
    style = RegionStyle(mode="cinematic", ramp=tuple((x, 1.0, 1.0, 1.0, a) for x, a in
                                                     zip(np.linspace(0, 1, 9), rng.random(9) ** 3)))
    s = twin.style(style, (0.0, 1.0))
    table = s.table
    bounds = modes.MODES["cinematic"].pack(style, (0.0, 1.0))["majorant"] / style.density
    f = np.linspace(0.0, 1.0, 200001)
    opacity = twin.ramp_table.at(table, f)[:, 3]
    part = np.minimum((f * len(bounds)).astype(int), len(bounds) - 1)
    assert np.all(opacity <= bounds[part])
    assert np.all(bounds <= table[:, 3].max() * 1.001)     # and not looser than the whole ramp's


def pixels_mean_and_error(values):
    """Mean over pixels and its standard error (pixels of one expectation are independent samples)."""
    values = np.asarray(values, np.float64).ravel()
    return values.mean(), values.std(ddof=1) / math.sqrt(values.size)


def test_white_furnace(empty_scene, tmp_path):
    """A scattering-only medium (albedo 1) under a uniform World of radiance L gives every pixel L,
    within the Monte Carlo error; the medium is thick enough that most paths scatter, several times."""
    world = (0.6, 0.4, 0.25)
    obj, scene = slab_scene(tmp_path, shape=(16, 16, 16), density=2.0, samples=32, transparent=False,
                            max_bounces=1024, anisotropy=0.3)
    set_world(world)
    color, _ = helpers.render_frame()
    for channel, radiance in enumerate(world):
        mean, error = pixels_mean_and_error(color[..., channel])
        assert abs(mean - radiance) < 4.0 * error + 1e-6, (channel, mean, radiance, error)
        spread = color[..., channel].std()
        assert np.all(np.abs(color[..., channel] - radiance) < 5.0 * spread + 1e-6)
        assert error < 0.015 * radiance                     # the check is tight
    # it is the medium that holds the light up: with absorption (albedo 0.5) the pixels darken
    obj.data.mida.outside.base_color = (0.5, 0.5, 0.5)
    dark, _ = helpers.render_frame()
    assert dark[..., 0].mean() < 0.8 * world[0]
