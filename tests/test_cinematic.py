"""The cinematic mode (Monte Carlo volumetric path tracing) against independent truth: closed forms
(the white furnace, a homogeneous slab's transmittance and single scattering under a sun), the error
falling as 1 / sqrt(N), the numpy Monte Carlo twin (reference/modes/cinematic.py) within confidence
intervals, and frames that depend on their frame number alone. Fixed seeds (the shader's streams are
a function of pixel, frame and sample), small volumes, no retries."""

import math
from types import SimpleNamespace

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
    """A slab of value 1 (ramp opacity 1, albedo its base colour) of shape voxels, centred on the origin,
    seen along -z by an orthographic camera that sees only its middle. The file pads k to 8 voxels
    with zeros: the value falls linearly from 1 to 0 over the voxel after the last, which adds the half
    voxel that the box's clamped first half voxel lacks, so the optical depth along z is density x 4
    voxels (the closed forms below hold for any profile along z)."""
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


def test_cell_majorants_bound_the_medium_of_each_cell():
    """The cells' majorants the tracking reads (modes/cinematic.py cell_majorants) bound the extinction
    of every value a cell's [min, max] holds, in each traced region's style, are 0 in a cell no style
    sees (the march's encoding, +inf and a negative reach) and outside the styles' visible values, and
    are no looser than the styles' largest majorants."""
    from mida_paint.modes import cinematic
    rng = np.random.default_rng(11)
    styles = [RegionStyle(mode="cinematic", low=lo, high=hi, density=d,
                          ramp=tuple((x, 1.0, 1.0, 1.0, a) for x, a in zip(np.linspace(0, 1, 7), rng.random(7) ** 2)))
              for lo, hi, d in ((0.2, 0.7, 40.0), (0.5, 0.95, 90.0))]
    regions = [tuple(np.asarray(modes.pack_region("outside", s, (0.0, 1.0))[f"outside_{m}"], np.float32).ravel()
                     for m in ("range", "color", "majorant")) for s in styles]
    lo = rng.uniform(-0.1, 1.1, 600).astype(np.float32)
    cells = np.stack([lo, lo + rng.uniform(0.0, 0.3, 600).astype(np.float32)], -1).reshape(6, 10, 10, 2)
    cells[0, 0, :3] = (np.inf, -2.0 ** 100)           # cells no style sees
    mu = cinematic.cell_majorants(cells, regions)
    assert mu.shape == (6, 10, 10) and mu.dtype == np.float32 and np.all(mu[0, 0, :3] == 0.0)
    for c in np.ndindex(mu.shape):
        low, high = cells[c]
        if not np.isfinite(low):
            continue
        v = np.linspace(low, high, 257)
        for style in styles:
            s = twin.style(style, (0.0, 1.0))
            rows = np.clip((v - style.low) / (style.high - style.low), 0.0, 1.0)
            sigma = style.density * twin.ramp_table.at(s.table, rows)[:, 3]
            shown = (v >= style.low) & (v <= style.high)
            assert np.all(sigma[shown] <= mu[c] * (1 + 1e-6) + 1e-9), (c, style.low)
    assert mu.max() <= max(float(r[2].max()) for r in regions)
    outside = (cells[..., 1] < 0.2) | (cells[..., 0] > 0.95)     # below and above both ranges
    assert np.all(mu[outside] == 0.0) and (mu > 0).mean() > 0.5


def pixels_mean_and_error(values):
    """Mean over pixels and its standard error (pixels of one expectation are independent samples)."""
    values = np.asarray(values, np.float64).ravel()
    return values.mean(), values.std(ddof=1) / math.sqrt(values.size)


def two_frame_mean(scene):
    """The mean of frames 1 and 2 (independent streams), its variance per pixel and channel,
    E[(A - B)^2] / 4 = var((A + B) / 2), and the two frames."""
    frames = []
    for number in (1, 2):
        scene.frame_set(number)
        frames.append(helpers.render_frame()[0])
    return 0.5 * (frames[0] + frames[1]), (frames[0] - frames[1]) ** 2 / 4.0, frames


def assert_agrees_with_twin(gpu, gpu_var, ref, ref_error):
    """The GPU's mean against the twin's: the squared differences sum to their variance (chi-square over
    all pixels and channels) and each channel's image mean agrees within its confidence interval."""
    total_var = gpu_var + ref_error ** 2
    chi = ((gpu - ref) ** 2)[..., :4].sum() / total_var[..., :4].sum()
    assert 0.7 < chi < 1.35, chi
    for channel in range(4):
        mean_diff = (gpu - ref)[..., channel].mean()
        error = math.sqrt(total_var[..., channel].sum()) / gpu[..., channel].size
        assert abs(mean_diff) < 4.0 * error, (channel, mean_diff, error)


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


@pytest.mark.parametrize("density, high", [(2.0, 1.0), (5.0, 2.0)])
def test_slab_transmittance(empty_scene, tmp_path, density, high):
    """A camera ray's path passes through a homogeneous slab of thickness L with probability
    exp(-sigma L), sigma = density x ramp opacity (the ramp at value 1 over [0, high]: 1 / high): the
    pixels' mean opacity is 1 - exp(-sigma L) within its confidence interval."""
    obj, scene = slab_scene(tmp_path, density=density, samples=16)
    obj.data.mida.outside.range_high = high
    color, _ = helpers.render_frame()
    transmittance = math.exp(-density / high * 4 * 0.1)
    mean, error = pixels_mean_and_error(color[..., 3])
    assert abs(mean - (1.0 - transmittance)) < 4.0 * error, (mean, 1.0 - transmittance, error)
    assert error < 0.01
    assert not color[..., :3].any()               # nothing lights it


def single_scattering(albedo, g, energy, density, thickness, sun_direction):
    """The radiance a homogeneous slab scatters once towards a camera looking along -z at it, lit by
    a sun through its top face: a p E (1 - exp(-sigma L (1 + 1 / mu))) / (1 + 1 / mu)."""
    to_sun = -np.asarray(sun_direction, float) / np.linalg.norm(sun_direction)
    mu = to_sun[2]
    k = 1.0 + 1.0 / mu
    return np.asarray(albedo) * twin.phase(-mu, g) * energy * (1.0 - math.exp(-density * thickness * k)) / k


def single_scattering_scene(tmp_path, samples, g=0.0):
    albedo, sun, energy, density = (0.9, 0.6, 0.3), (0.5, 0.2, -1.0), 4.0, 3.0
    obj, scene = slab_scene(tmp_path, density=density, albedo=albedo, samples=samples, max_bounces=1,
                            anisotropy=g)
    add_sun(sun, energy)
    return scene, single_scattering(albedo, g, energy, density, 0.4, sun)


@pytest.mark.parametrize("g", [0.0, 0.6])
def test_slab_single_scattering_under_a_sun(empty_scene, tmp_path, g):
    """Single scattering (one bounce, no World) of a slab lit by a sun at an angle, the
    Henyey-Greenstein phase at the angle between sun and view: each channel's mean over the pixels
    equals the closed form within its confidence interval."""
    scene, expected = single_scattering_scene(tmp_path, 16, g)
    color, _ = helpers.render_frame()
    for channel in range(3):
        mean, error = pixels_mean_and_error(color[..., channel])
        assert abs(mean - expected[channel]) < 4.0 * error, (channel, mean, expected[channel], error)
        assert error < 0.03 * expected[channel]


def test_error_falls_as_one_over_sqrt_samples(empty_scene, tmp_path):
    """The pixels' RMS error against the closed form halves with four times the render samples:
    each sample index draws new, independent paths."""
    scene, expected = single_scattering_scene(tmp_path, 1)
    rmse = []
    for samples in (2, 8, 32):
        scene.mida.render_samples = samples
        color, _ = helpers.render_frame()
        rmse.append(math.sqrt(np.mean((color[..., :3] - expected) ** 2)))
    ratios = [rmse[0] / rmse[1], rmse[1] / rmse[2]]
    assert all(1.6 < r < 2.5 for r in ratios), (rmse, ratios)


def test_frames_depend_on_their_frame_number_alone(empty_scene, tmp_path):
    """A frame rendered again, after another, or as a border chunk of it gives the same bits; another
    frame number gives other paths."""
    obj, scene = slab_scene(tmp_path, samples=2, max_bounces=4)
    add_sun((0.3, 0.1, -1.0), 2.0)
    set_world((0.2, 0.3, 0.4))
    scene.frame_set(2)
    first, _ = helpers.render_frame()
    scene.frame_set(3)
    other, _ = helpers.render_frame()
    scene.frame_set(2)
    again, _ = helpers.render_frame()
    assert np.array_equal(first, again)
    assert np.abs(first - other).max() > 0.05
    from mida_paint.engine import render_engine
    render = scene.render
    render.use_border, render.use_crop_to_border = True, True
    render.border_min_x, render.border_max_x, render.border_min_y, render.border_max_y = 0.25, 0.75, 0.5, 1.0
    chunk, _ = helpers.render_frame()
    _, (x, y, w, h) = render_engine.render_rect(render)
    assert chunk.shape[:2] == (h, w) and np.array_equal(chunk, first[y:y + h, x:x + w])


@pytest.mark.parametrize("cut", [False, True], ids=["whole", "cut"])
def test_gpu_mean_agrees_with_the_numpy_monte_carlo_twin(empty_scene, tmp_path, cut):
    """A 16^3 smooth random volume, a colour ramp, a sun and the World, three bounces, anisotropic:
    the GPU's mean (two frames: independent streams) against the twin's (its own random numbers and
    one majorant for the whole volume): the squared differences sum to their variance (chi-square over
    all pixels and channels) and the image means agree within their confidence interval. Cut: a plane
    takes a slice off and a sphere makes a hole, which the camera, bounce and shadow rays all cross."""
    import bpy
    from mida_paint.engine import snapshot
    from test_cutters import add_cutter, frame_cutters
    values = smooth_random((16, 16, 16), 7)
    path = helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=1.0, mode="cinematic", density=3.0, anisotropy=0.3,
                             max_bounces=3)
    points = ((0.0, 1.0, 0.9, 0.7, 0.0), (0.4, 0.9, 0.4, 0.3, 0.6), (1.0, 0.5, 0.7, 1.0, 1.0))
    obj.data.mida.outside.set_ramp(points)
    obj.location = (-0.75, -0.75, -0.75)
    scene = helpers.setup_render(W, H, transparent=True, jitter=True, samples=32)
    helpers.add_camera((2.6, -2.0, 1.7))
    sun_direction, sun_energy, world = (-0.4, 0.6, -1.0), 3.0, (0.3, 0.35, 0.4)
    add_sun(sun_direction, sun_energy, color=(1.0, 0.9, 0.8))
    set_world(world)
    if cut:
        add_cutter(obj, 'SINGLE_ARROW', 1.0, location=(0.0, 0.0, 0.45), rotation=(math.pi, 0.0, 0.0))
        add_cutter(obj, 'SPHERE', 0.55, location=(0.05, 0.05, 0.05))
    gpu, gpu_var, frames = two_frame_mean(scene)

    depsgraph = bpy.context.evaluated_depsgraph_get()
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, W, H)
    style = obj.data.mida.outside.to_style()
    index_to_world = np.array(obj.matrix_world) @ np.diag([0.1, 0.1, 0.1, 1.0])
    sun = Light('SUN', (0.0, 0.0, 0.0), tuple(np.asarray(sun_direction) / np.linalg.norm(sun_direction)),
                (1.0, 0.9, 0.8), sun_energy)
    ref, ref_error = twin.trace(values, index_to_world, style, (0.0, 1.0), view, proj, (W, H), lights=[sun],
                                world=world, samples=192, seed=11, cutters=frame_cutters(obj) if cut else ())
    assert_agrees_with_twin(gpu, gpu_var, ref, ref_error)
    assert ref[..., 3].mean() > (0.15 if cut else 0.3) and ref[..., :3].mean() > 0.05   # much of the frame
    if cut:         # and the cut shows: the uncut volume's twin is far from the GPU's frame
        whole, _ = twin.trace(values, index_to_world, style, (0.0, 1.0), view, proj, (W, H), lights=[sun],
                              world=world, samples=64, seed=12)
        assert whole[..., 3].mean() > gpu[..., 3].mean() + 0.05


def test_the_region_of_each_collision_decides_its_medium(empty_scene, tmp_path):
    """Labels as the inside region, holding the slab's half x > 0: a hidden inside carves its medium
    away (nothing collides there: opacity exactly 0), a cinematic inside of another density gives
    that half its own transmittance, and the outside half keeps its own."""
    from test_label_regions import add_label, entry_of
    obj, scene = slab_scene(tmp_path, density=2.0, samples=16)
    settings = obj.data.mida
    mask = np.zeros(entry_of(obj).grid.shape, bool)   # the grid's (the file pads the slab with zeros)
    mask[12:] = True                               # voxels i >= 12: world x > 0 (nearest voxel)
    add_label(obj, mask, "half")
    settings.region_source = 'LABELS'
    settings.inside.mode = "hidden"
    carved, _ = helpers.render_frame()
    left, right = slice(0, W // 2), slice(W // 2, W)
    assert not carved[:, right].any()
    mean, error = pixels_mean_and_error(carved[:, left, 3])
    assert abs(mean - (1.0 - math.exp(-0.8))) < 4.0 * error
    settings.inside.mode = "cinematic"
    settings.inside.density = 6.0
    settings.inside.range_low, settings.inside.range_high = 0.0, 1.0
    both, _ = helpers.render_frame()
    for half, density in ((left, 2.0), (right, 6.0)):
        mean, error = pixels_mean_and_error(both[:, half, 3])
        assert abs(mean - (1.0 - math.exp(-density * 0.4))) < 4.0 * error, (density, mean, error)
    # a region of another mode is drawn by the march: DVR inside gives the right half DVR's own frame
    # (as beside a hidden outside), and leaves the path-traced half as it was
    settings.inside.mode = "dvr"
    settings.inside.absorption = 3.0
    mixed, _ = helpers.render_frame()
    settings.outside.mode = "hidden"
    dvr_alone, _ = helpers.render_frame()
    assert np.allclose(mixed[:, right], dvr_alone[:, right], atol=1e-6) and dvr_alone[:, right, 3].min() > 0.5
    assert np.array_equal(mixed[:, left], carved[:, left])


def copy_style(settings):
    settings.inside.set_values({k: v for k, v in settings.outside.values().items() if k not in ("ramp", "tf2d")})


@pytest.mark.parametrize("envelope", ["3d", "2d"])
def test_envelopes_apply_to_every_collision(empty_scene, tmp_path, envelope):
    """A 3D or 2D envelope whose inside style equals the outside's changes no bit of the frame (each
    collision asks its region, and both give the same medium; the variants compile); a hidden inside
    carves the medium where the envelope holds it."""
    obj, scene = slab_scene(tmp_path, shape=(16, 16, 16), density=0.8, samples=8, max_bounces=3)
    add_sun((0.3, 0.2, -1.0), 3.0)
    set_world((0.2, 0.2, 0.3))
    settings = obj.data.mida
    copy_style(settings)
    plain, _ = helpers.render_frame()
    if envelope == "3d":
        helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.5)])
    else:
        stroke = scene.mida.screen_strokes.add()
        stroke.location, stroke.radius = (0.5, 0.5), 0.3
        scene.mida.screen_opacity = 0.0
    same, _ = helpers.render_frame()
    assert np.array_equal(same, plain)
    settings.inside.mode = "hidden"
    carved, _ = helpers.render_frame()
    centre = (slice(H // 2 - 2, H // 2 + 2), slice(W // 2 - 2, W // 2 + 2))
    assert carved[centre][..., 3].mean() < 0.8 * plain[centre][..., 3].mean()
    assert np.array_equal(carved[0, 0], plain[0, 0]) or envelope == "3d"    # the 2D envelope misses the corner


def dense_slab_scene(tmp_path, camera_z=5.0, density=200.0, albedo=(0.9, 0.6, 0.3), samples=16, **style):
    """A dense slab (value 1 over 4 voxels along z, zeros 4 voxels either side: a hard face above and
    below, its gradient half the range per voxel across the face's voxel) of 24 x 24 voxels of 0.1,
    centred on the origin, seen along z by an orthographic camera at camera_z that sees its middle.
    Single scattering; a camera ray collides within the face's voxel (its optical depth is 10). The
    voxels around the slab hold 0.005, below the range (no medium): the file keeps them (it drops
    zeros, and the box's clamped edge would then flatten the gradient at the face)."""
    values = np.full((24, 24, 12), 0.005, np.float32)
    values[:, :, 4:8] = 1.0
    path = helpers.write_vdb(tmp_path / "dense.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.01, high=1.0, mode="cinematic", base_color=albedo, density=density,
                             max_bounces=1, **style)
    obj.location = tuple(-0.05 * (n - 1) for n in values.shape)
    scene = helpers.setup_render(W, H, transparent=True, jitter=True, samples=samples)
    helpers.add_camera((0.0, 0.0, camera_z), ortho_scale=0.96)
    return obj, scene


def skin_shadow(mu):
    """E[exp(-tau / mu)] for the optical depth tau ~ Exp(1) of a collision below a face (any profile of
    the extinction along its normal): the light from a direction of cosine mu reaches it through the
    medium above it."""
    return mu / (1.0 + mu)


@pytest.mark.parametrize("surface", [0.0, 1.0])
def test_hybrid_scattering_follows_lambert_where_the_gradient_is_strong(empty_scene, tmp_path, surface):
    """A dense slab's lit face under a sun at 0 and 60 degrees: with the hybrid fully on (Kroes'
    probability of surface scattering 1 - exp(-25 x 0.5) at the face) each collision scatters by
    Lambert's BRDF, albedo x diffuse / pi x E x mu (the cosine law; diffuse = 1 - surface_specular, and a
    specular lobe of exponent 1 adds (1 - diffuse) (9 / 8 pi) E mu cos(half angle)), times the face's own skin
    shadow mu / (1 + mu); with it off, by the isotropic phase function, albedo / (4 pi) x E x
    mu / (1 + mu). The brighter of the two angles changes sides: 1/3 for Lambert, 2/3 for the phase."""
    albedo, energy, diffuse = np.array((0.9, 0.6, 0.3)), 3.0, 0.75
    obj, scene = dense_slab_scene(tmp_path, surface=surface, surface_specular=1.0 - diffuse,
                                  surface_shininess=1.0)
    sun = add_sun((0.0, 0.0, -1.0), energy)
    sun.data.angle = 0.0
    means = []
    for degrees in (0.0, 60.0):
        theta = math.radians(degrees)
        sun.rotation_euler = __import__("mathutils").Vector((math.sin(theta), 0.0, -math.cos(theta))).to_track_quat(
            '-Z', 'Y').to_euler()
        mu = math.cos(theta)
        if surface > 0.0:
            half = math.cos(theta / 2.0)       # between the normal and the half vector of sun and camera
            expected = (albedo * diffuse / math.pi + (1.0 - diffuse) * 9.0 / (8.0 * math.pi) * half) * energy * mu * \
                skin_shadow(mu)
        else:
            expected = albedo * twin.phase(-mu, 0.0) * energy * skin_shadow(mu)
        color, _ = helpers.render_frame()
        assert color[..., 3].min() > 0.999           # every path collides (opacity 1 - exp(-10) at least)
        channel_means = []
        for channel in range(3):
            mean, error = pixels_mean_and_error(color[..., channel])
            assert abs(mean - expected[channel]) < 4.0 * error + 1e-6, (degrees, channel, mean, expected, error)
            assert error < 0.03 * expected[channel]
            channel_means.append(mean)
        means.append(channel_means[0])
    lambert = (albedo[0] * diffuse + (1.0 - diffuse) * 9.0 / 8.0 * math.cos(math.radians(30.0))) / \
        (albedo[0] * diffuse + (1.0 - diffuse) * 9.0 / 8.0) / 3.0
    assert abs(means[1] / means[0] - (lambert if surface > 0.0 else 2.0 / 3.0)) < 0.05


def test_a_soft_sun_spreads_its_light_over_its_cone(empty_scene, tmp_path):
    """A sun of angular diameter 2 alpha at the zenith over the dense slab, hybrid on: each direction
    of its cone (uniform over the solid angle) lights the face by Lambert's law through the skin
    shadow: albedo x diffuse / pi x E x the mean of mu^2 / (1 + mu) over mu in [cos alpha, 1]."""
    albedo, energy, diffuse, alpha = np.array((0.9, 0.6, 0.3)), 3.0, 1.0, math.radians(70.0)
    obj, scene = dense_slab_scene(tmp_path, surface=1.0, surface_specular=0.0)
    sun = add_sun((0.0, 0.0, -1.0), energy)
    sun.data.angle = 2.0 * alpha
    c = math.cos(alpha)
    antiderivative = lambda m: m * m / 2.0 - m + math.log(1.0 + m)      # of mu^2 / (1 + mu)
    expected = albedo * diffuse / math.pi * energy * (antiderivative(1.0) - antiderivative(c)) / (1.0 - c)
    color, _ = helpers.render_frame()
    for channel in range(3):
        mean, error = pixels_mean_and_error(color[..., channel])
        assert abs(mean - expected[channel]) < 4.0 * error, (channel, mean, expected[channel], error)
        assert error < 0.03 * expected[channel]
    # against the sharp sun's mu^2 / (1 + mu) at mu = 1: the cone is darker
    assert color[..., 0].mean() < 0.85 * albedo[0] * diffuse / math.pi * energy * 0.5


def add_area_light(location, size, energy, shape='SQUARE'):
    import bpy
    data = bpy.data.lights.new("Area", 'AREA')
    data.energy, data.size, data.shape = energy, size, shape
    obj = bpy.data.objects.new("Area", data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location           # it shines along -z
    return obj


@pytest.mark.parametrize("shape", ['SQUARE', 'DISK'])
def test_an_area_light_lights_by_its_surface(empty_scene, tmp_path, shape):
    """A square or disk area light of power P and side 1 (diameter 1), 0.5 above the dense slab's face,
    hybrid on: each pixel's radiance is albedo x diffuse / pi x the integral over the light of its
    radiance P / (pi^2 A) x cos x cos' / r^2 x the skin shadow, by quadrature over the light at
    each pixel's point of the face; the pixels' mean matches within its confidence interval. A point
    light of the same power there lights the face otherwise (more: its light all comes from the zenith)."""
    albedo, diffuse, power, side, height = np.array((0.9, 0.6, 0.3)), 1.0, 40.0, 1.0, 0.5
    obj, scene = dense_slab_scene(tmp_path, surface=1.0, surface_specular=0.0, samples=24)
    face = 0.8 * 0.5 * 0.1 * 0 + 0.2          # the face's voxel: z in [0.15, 0.25]; collisions near its top
    light = add_area_light((0.0, 0.0, 0.25 + height), side, power, shape)
    color, _ = helpers.render_frame()
    # quadrature: the light's surface on a 200 x 200 grid, the face at z = 0.25 - (its mean collision depth,
    # a few thousandths: the optical depth 10 over the voxel): use 0.25 - 0.005
    n = 200
    q = (np.arange(n) + 0.5) / n - 0.5
    lx, ly = np.meshgrid(q * side, q * side, indexing="ij")
    inside = np.ones_like(lx, bool) if shape == 'SQUARE' else lx ** 2 + ly ** 2 <= (side / 2) ** 2
    area = side * side * (1.0 if shape == 'SQUARE' else math.pi / 4)
    cell = (side / n) ** 2
    radiance = power / (math.pi ** 2 * area)
    px = (np.arange(W) + 0.5) / W * 0.96 - 0.48
    z_face = 0.25 - 0.005
    expected = []
    for x in px:
        for y in px:
            dx, dy, dz = lx - x, ly - y, 0.25 + height - z_face
            r2 = dx * dx + dy * dy + dz * dz
            cos = dz / np.sqrt(r2)
            expected.append(np.sum(np.where(inside, radiance * cos * cos / r2 * skin_shadow(cos), 0.0)) * cell)
    expected = albedo * diffuse / math.pi * float(np.mean(expected))
    for channel in range(3):
        mean, error = pixels_mean_and_error(color[..., channel])
        assert abs(mean - expected[channel]) < 4.0 * error + 0.01 * expected[channel], \
            (channel, mean, expected[channel], error)
        assert error < 0.03 * expected[channel]
    import bpy
    bpy.data.objects.remove(light)
    point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", 'POINT'))
    point.data.energy, point.data.shadow_soft_size = power, 0.0
    bpy.context.scene.collection.objects.link(point)
    point.location = (0.0, 0.0, 0.25 + height)
    as_point, _ = helpers.render_frame()
    assert abs(as_point[..., 0].mean() - color[..., 0].mean()) > 0.1 * color[..., 0].mean()


def set_environment(pixels, color=(0.0, 0.0, 0.0), strength=1.0):
    """A World lit by an Environment Texture of these linear pixels ((h, w, 3), rows from the bottom);
    its plain colour color."""
    import bpy
    world = bpy.data.worlds.new("World")
    world.color = color
    tree = world.node_tree
    background = next(n for n in tree.nodes if n.bl_idname == 'ShaderNodeBackground')
    background.inputs['Strength'].default_value = strength
    env = tree.nodes.new('ShaderNodeTexEnvironment')
    h, w = pixels.shape[:2]
    image = bpy.data.images.new("Environment", w, h, float_buffer=True)
    rgba = np.concatenate([pixels, np.ones((h, w, 1))], axis=2).astype(np.float32)
    image.pixels.foreach_set(rgba.ravel())
    env.image = image
    tree.links.new(env.outputs['Color'], background.inputs['Color'])
    bpy.context.scene.world = world
    return world


def test_a_uniform_environment_texture_is_the_plain_colour(empty_scene, tmp_path):
    """The white furnace under a uniform environment texture (times its Background strength) gives the
    frame of the plain World colour of that radiance: the same paths, the same radiance at every
    texel; both equal the World's radiance within the Monte Carlo error."""
    world = (0.6, 0.4, 0.25)
    obj, scene = slab_scene(tmp_path, shape=(16, 16, 16), density=2.0, samples=16, transparent=False,
                            max_bounces=64, anisotropy=0.3)
    set_world(world)
    plain, _ = helpers.render_frame()
    set_environment(np.ones((8, 16, 3)) * np.array(world) / 2.0, color=world, strength=2.0)
    from mida_paint.engine import snapshot
    import bpy
    assert snapshot.take(bpy.context.evaluated_depsgraph_get()).world_texture is not None
    textured, _ = helpers.render_frame()
    assert np.allclose(textured, plain, rtol=1e-5, atol=1e-6)
    for channel, radiance in enumerate(world):
        mean, error = pixels_mean_and_error(textured[..., channel])
        assert abs(mean - radiance) < 4.0 * error, (channel, mean, radiance, error)


@pytest.mark.parametrize("side", ["top", "bottom"])
def test_a_two_colour_environment_lights_each_face_by_its_hemisphere(empty_scene, tmp_path, side):
    """An environment of colour A above the horizon and B below, the dense slab with the hybrid on,
    no lights: its top face (seen from above) gathers A over its upper hemisphere through the skin
    shadow, albedo x diffuse x A x 2 (ln 2 - 1/2); its bottom face (seen from below) B the same way."""
    top, bottom = np.array((0.9, 0.7, 0.2)), np.array((0.1, 0.3, 0.8))
    albedo, diffuse = np.array((0.9, 0.6, 0.5)), 1.0
    obj, scene = dense_slab_scene(tmp_path, camera_z=5.0 if side == "top" else -5.0, albedo=tuple(albedo),
                                  surface=1.0, surface_specular=0.0, samples=24)
    pixels = np.empty((8, 16, 3))
    pixels[:4], pixels[4:] = bottom, top
    set_environment(pixels)
    expected = albedo * diffuse * (top if side == "top" else bottom) * 2.0 * (math.log(2.0) - 0.5)
    color, _ = helpers.render_frame()
    for channel in range(3):
        mean, error = pixels_mean_and_error(color[..., channel])
        assert abs(mean - expected[channel]) < 4.0 * error, (side, channel, mean, expected[channel], error)
        assert error < 0.03 * expected[channel]


def test_gpu_mean_agrees_with_the_twin_with_the_hybrid_and_soft_lights(empty_scene, tmp_path):
    """As the twin test above, on a steeper volume, with Kroes' hybrid (surface 0.9: a specular lobe and
    Lambert where the gradient is strong), a soft sun (20 degrees), an area light (a rectangle, turned) and a point light
    with a radius, two bounces: the chi-square over all pixels and channels and the image means agree."""
    import bpy
    from mathutils import Vector
    from mida_paint.engine import snapshot
    values = np.clip((smooth_random((16, 16, 16), 5) - 0.5) * 4.0 + 0.5, 0.0, 1.0)   # steep: surfaces
    path = helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=1.0, mode="cinematic", density=6.0, anisotropy=-0.2,
                             max_bounces=2, surface=0.9, surface_specular=0.4, surface_shininess=12.0)
    obj.data.mida.outside.set_ramp(((0.0, 1.0, 0.9, 0.7, 0.0), (0.5, 0.9, 0.5, 0.3, 0.8),
                                    (1.0, 0.6, 0.8, 1.0, 1.0)))
    obj.location = (-0.75, -0.75, -0.75)
    scene = helpers.setup_render(W, H, transparent=True, jitter=True, samples=32)
    helpers.add_camera((2.4, -2.2, 1.5))
    sun = add_sun((-0.4, 0.6, -1.0), 2.5, color=(1.0, 0.9, 0.8))
    sun.data.angle = math.radians(20.0)
    area = add_area_light((0.0, 0.0, 0.0), 0.8, 60.0, 'RECTANGLE')
    area.data.size_y = 0.4
    area.location = (1.2, -0.3, 1.4)
    area.rotation_euler = (Vector((0.0, 0.0, 0.0)) - area.location).to_track_quat('-Z', 'Y').to_euler()
    point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", 'POINT'))
    point.data.energy, point.data.shadow_soft_size, point.data.color = 40.0, 0.3, (0.6, 0.8, 1.0)
    bpy.context.scene.collection.objects.link(point)
    point.location = (-1.0, -1.4, 0.2)
    gpu, gpu_var, frames = two_frame_mean(scene)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, W, H)
    snap = snapshot.take(depsgraph)
    assert sorted(bool(light.area_u) for light in snap.lights) == [False, False, True]
    index_to_world = np.array(obj.matrix_world) @ np.diag([0.1, 0.1, 0.1, 1.0])
    ref, ref_error = twin.trace(values, index_to_world, obj.data.mida.outside.to_style(), (0.0, 1.0), view, proj,
                                (W, H), lights=snap.lights, world=(0.0, 0.0, 0.0), samples=160, seed=12)
    assert_agrees_with_twin(gpu, gpu_var, ref, ref_error)
    assert ref[..., 3].mean() > 0.3 and ref[..., :3].mean() > 0.05
    # the hybrid changes the picture: the same scene by the phase function alone differs from a frame
    # of it by far more than two frames' noise (each frame's variance is twice the mean's, gpu_var)
    obj.data.mida.outside.surface = 0.0
    scene.frame_set(1)
    phase_only, _ = helpers.render_frame()
    apart = np.sum((phase_only - frames[0])[..., :3] ** 2) / np.sum(4.0 * gpu_var[..., :3])
    assert apart > 2.0, apart           # 3.1 measured; 1 where they agree


def test_a_mesh_blocks_the_paths_light(empty_scene, tmp_path):
    """A slab lit by a sun from above and seen from below, a holdout plane over its half x < 0 inside
    the volume's box: the scene's meshes absorb the bounces' and shadow rays (WITH_MESH_MEDIUM), so the
    half under the plane gets next to no light while the other half is lit as without the plane; the
    GPU's mean agrees with the twin's (its own random numbers, the same mesh medium) pixel by pixel."""
    import bpy
    from mida_paint.engine import illumination, snapshot, volume_cache
    obj, scene = slab_scene(tmp_path, density=3.0, albedo=(0.9, 0.8, 0.7), samples=32, max_bounces=2)
    helpers.add_camera((0.0, 0.0, -5.0), ortho_scale=0.96)
    sun_direction, energy = (0.3, 0.1, -1.0), 4.0
    add_sun(sun_direction, energy)
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    top = (np.array(obj.matrix_world) @ entry.grid.index_to_object @ [0, 0, entry.grid.shape[2] - 0.5, 1])[2]
    assert top > 0.35                               # the box reaches above the slab (z 0.2): room for the plane
    bpy.ops.mesh.primitive_plane_add(size=1.6, location=(-0.8, 0.0, 0.3))
    plane = bpy.context.active_object
    plane.is_holdout = True                          # opaque, and nothing of it drawn behind the slab
    gpu, gpu_var, frames = two_frame_mean(scene)
    plane.hide_render = True
    open_sky, _ = helpers.render_frame()
    plane.hide_render = False
    # pixel x < 0 lies under the plane (the camera looks up: image x is world -x)
    h, w = gpu.shape[:2]
    shadowed, lit = gpu[:, w // 2 + 3:, :3], gpu[:, :w // 2 - 3, :3]
    assert lit.mean() > 0.05 and shadowed.mean() < 0.02 * lit.mean()
    assert np.abs(lit.mean() - open_sky[:, :w // 2 - 3, :3].mean()) < 0.1 * lit.mean()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, W, H)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    medium = illumination.traced_mesh_medium(SimpleNamespace(entry=entry, index_to_world=index_to_world),
                                             snapshot.take(depsgraph).meshes)
    sun = Light('SUN', (0.0, 0.0, 0.0), tuple(np.asarray(sun_direction) / np.linalg.norm(sun_direction)),
                (1.0, 1.0, 1.0), energy)
    ref, ref_error = twin.trace(entry.grid.values, index_to_world, obj.data.mida.outside.to_style(),
                                (entry.grid.value_min, entry.grid.value_max), view, proj, (W, H), lights=[sun],
                                samples=96, seed=5, meshes_sigma=medium.sigma)
    helpers.save_png_if_asked("cinematic_mesh_shadow", gpu)
    assert_agrees_with_twin(gpu, gpu_var, ref, ref_error)


def test_a_hole_holds_no_medium(empty_scene, tmp_path):
    """A box cutter (a hole: it hides what is in it) through the whole slab: the rays through it meet no
    medium, for the path tracer as for the march (the tracking's medium is cut, so a bounce or shadow
    ray crossing the hole passes too); beside it the slab keeps its transmittance."""
    from test_cutters import add_cutter
    obj, scene = slab_scene(tmp_path, density=2.0, samples=16)
    empty, _ = add_cutter(obj, 'CUBE', 0.2)
    empty.scale = (1.0, 1.0, 5.0)               # through the slab's depth, half 0.2 wide
    color, _ = helpers.render_frame()
    alpha = color[..., 3]
    xs = (np.arange(W) + 0.5) / W * 0.96 - 0.48        # the orthographic camera's 0.96 units across
    ys = (np.arange(H) + 0.5) / H * 0.96 * H / W - 0.48 * H / W
    in_hole = (np.abs(xs)[None, :] < 0.18) & (np.abs(ys)[:, None] < 0.18)
    beside = (np.abs(xs)[None, :] > 0.24) | (np.abs(ys)[:, None] > 0.24)
    assert in_hole.sum() > 20 and beside.sum() > 20
    assert alpha[in_hole].max() == 0.0, alpha[in_hole].max()
    mean, error = pixels_mean_and_error(alpha[beside])
    assert abs(mean - (1.0 - math.exp(-2.0 * 0.4))) < 4.0 * error + 0.01, mean
