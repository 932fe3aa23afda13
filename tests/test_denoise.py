"""Denoising through Blender (engine/passes.py's Denoising Albedo and Normal, mida.setup_composite's
Denoise node): the passes against independent truth (a slab's albedo times its coverage, a sphere's
normals, the colour itself for the modes that hold no noise), the frame unchanged by them, the sample
count of a Monte Carlo mode without jitter, and OpenImageDenoise's gain against a converged reference
(fixed seeds: the path tracer's streams are a function of pixel, frame and sample)."""

import math

import numpy as np
import pytest

import helpers
from test_cinematic import add_sun, set_world, slab_scene, pixels_mean_and_error
from test_gpu_vs_reference import smooth_random
from test_passes import PassCapture

DENOISING = ("Denoising Albedo", "Denoising Normal")


def enable_denoising_data(scene, on=True):
    scene.view_layers[0].mida.use_pass_denoising_data = on


def render_with_passes():
    with PassCapture() as cap:
        color, depth = helpers.render_frame()
    return color, cap.frames[-1]


def structured_scene(tmp_path, size=48, samples=16, transparent=False):
    """A 20^3 smooth random volume as a cinematic medium (a ramp from a faint orange haze to a dense
    pale one), a warm sun from above and a blue-grey World, seen at an angle."""
    values = smooth_random((20, 20, 20), 5)
    path = helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.35, high=1.0, mode="cinematic", density=12.0, anisotropy=0.2,
                             max_bounces=4)
    obj.data.mida.outside.set_ramp(((0.0, 1.0, 0.6, 0.3, 0.0), (0.3, 0.9, 0.5, 0.3, 0.3),
                                    (1.0, 0.95, 0.9, 0.85, 1.0)))
    obj.location = (-0.95, -0.95, -0.95)
    scene = helpers.setup_render(size, size, transparent=transparent, jitter=False, samples=samples)
    helpers.add_camera((2.8, -2.2, 1.9))
    add_sun((-0.3, 0.5, -1.0), 4.0, color=(1.0, 0.9, 0.75))
    set_world((0.25, 0.3, 0.4))
    return obj, scene


def render_composited(scene, path):
    """The scene's render through its compositor (a float EXR read back), (h, w, 4)."""
    import bpy
    scene.render.use_compositing = True
    scene.render.image_settings.file_format = 'OPEN_EXR'
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    w, h = image.size
    bpy.data.images.remove(image)
    return pixels.reshape(h, w, 4)


def rmse(a, b):
    return float(np.sqrt(np.mean((a[..., :3] - b[..., :3]) ** 2)))


def test_denoising_passes_are_registered_for_the_compositor(empty_scene, tmp_path):
    """One toggle (Cycles' Denoising Data) registers both passes, by Cycles' names: the Render Layers
    node offers them as sockets, and a render writes them (three channels each); off, neither."""
    import bpy
    obj, scene = slab_scene(tmp_path, samples=2)
    tree = bpy.data.node_groups.new("Passes", "CompositorNodeTree")
    for on in (False, True):
        enable_denoising_data(scene, on)
        node = tree.nodes.new("CompositorNodeRLayers")     # a new node lists the layer's passes now
        node.scene = scene
        sockets = {s.name for s in node.outputs if s.enabled}
        assert set(DENOISING) <= sockets if on else not set(DENOISING) & sockets
        _, extra = render_with_passes()
        assert set(extra) == (set(DENOISING) if on else set())
    assert all(extra[name].shape == (16, 16, 3) for name in DENOISING)


@pytest.mark.parametrize("transparent", [True, False])
def test_a_slabs_albedo_is_its_medium_albedo_times_its_coverage(empty_scene, tmp_path, transparent):
    """A homogeneous slab of albedo a: a camera path that collides meets a, one that passes through
    meets what lies behind (the World's colour on an opaque film), so each pixel's mean albedo is
    a x its coverage (its opacity) + the rest x the World, to float precision; and the coverage is
    the slab's closed form 1 - exp(-sigma L) within its confidence interval."""
    albedo, world = np.array((0.9, 0.6, 0.3)), np.array((0.2, 0.3, 0.45))
    obj, scene = slab_scene(tmp_path, density=2.0, albedo=tuple(albedo), samples=16, transparent=transparent)
    set_world(tuple(world))
    add_sun((0.4, 0.2, -1.0), 3.0)
    enable_denoising_data(scene)
    color, extra = render_with_passes()
    alpha = color[..., 3:4]
    behind = 0.0 if transparent else (1.0 - alpha) * world
    if not transparent:             # the opaque film's alpha is 1: the coverage from a transparent render
        scene.render.film_transparent = True
        alpha = helpers.render_frame()[0][..., 3:4]
        behind = (1.0 - alpha) * world
    np.testing.assert_allclose(extra["Denoising Albedo"], albedo * alpha + behind, atol=2e-6)
    mean, error = pixels_mean_and_error(alpha)
    assert abs(mean - (1.0 - math.exp(-0.8))) < 4.0 * error and error < 0.02
    assert np.abs(color[..., :3] - extra["Denoising Albedo"]).max() > 0.1      # it is no copy of the colour


def sphere_scene(tmp_path, mode, size=32, **style):
    """A radial ramp 1 - r / 1.1 (world units) on a 24^3 grid of 0.1, centred on the origin, whose
    values from 0.5 up are visible: a ball of radius 0.55 whose gradient points to its centre
    everywhere; an orthographic camera looks down on it."""
    n, voxel = 24, 0.1
    axis = (np.arange(n) - (n - 1) / 2.0) * voxel
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    values = np.clip(1.0 - np.sqrt(x * x + y * y + z * z) / 1.1, 0.0, 1.0).astype(np.float32)
    path = helpers.write_vdb(tmp_path / "ball.vdb", values, voxel_size=(voxel,) * 3)
    obj = helpers.add_volume(path, low=0.5, high=1.0, mode=mode, **style)
    obj.location = (-(n - 1) / 2.0 * voxel,) * 3
    scene = helpers.setup_render(size, size, transparent=True, jitter=False, samples=4)
    helpers.add_camera((0.3, -0.4, 5.0), ortho_scale=1.6)
    return obj, scene


def ball_normals(scene, radius):
    """The unit normal of the ball's surface where each pixel's ray meets it (the independent truth),
    and which pixels' rays meet it at least 0.1 inside its rim."""
    import bpy
    from mida_paint.engine import snapshot
    w, h = scene.render.resolution_x, scene.render.resolution_y
    view, proj = snapshot.camera_matrices(bpy.context.evaluated_depsgraph_get(), scene.camera, w, h)
    ndc_to_world = np.linalg.inv(proj @ view)
    px, py = np.meshgrid((np.arange(w) + 0.5) / w * 2 - 1, (np.arange(h) + 0.5) / h * 2 - 1)
    near = np.stack([px, py, -np.ones_like(px), np.ones_like(px)], -1) @ ndc_to_world.T
    far = np.stack([px, py, np.ones_like(px), np.ones_like(px)], -1) @ ndc_to_world.T
    o = near[..., :3] / near[..., 3:]
    d = far[..., :3] / far[..., 3:] - o
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = (o * d).sum(-1)
    disc = b * b - ((o * o).sum(-1) - radius ** 2)
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit = o + t[..., None] * d
    inner = disc > 0.0
    inner &= np.linalg.norm(hit - (hit * d).sum(-1, keepdims=True) * d, axis=-1) < radius - 0.1
    return hit / radius, inner


@pytest.mark.parametrize("mode, style", [("dvr", {"absorption": 60.0}),
                                         ("cinematic", {"density": 400.0, "max_bounces": 1})])
def test_the_normal_is_the_balls_surface_normal_where_the_ray_first_meets_it(empty_scene, tmp_path, mode, style):
    """DVR's first visible sample and a dense medium's first collision lie on the ball's surface: the
    normal pass there is its outward normal (the gradient's, facing the camera), times the coverage;
    the pixels that miss it hold zero (the mean of a path tracer's samples is a little shorter: their
    collisions' normals differ a little). DVR holds no noise: its albedo is its colour, bit for bit."""
    obj, scene = sphere_scene(tmp_path, mode, **style)
    add_sun((0.2, 0.3, -1.0), 2.0)
    enable_denoising_data(scene)
    color, extra = render_with_passes()
    truth, inner = ball_normals(scene, 0.55)
    normal = extra["Denoising Normal"]
    alpha = color[..., 3]
    assert inner.sum() > 200 and np.all(alpha[inner] > 0.99)
    unit = normal[inner] / np.linalg.norm(normal[inner], axis=-1, keepdims=True)
    cosines = (unit * truth[inner]).sum(-1)
    assert np.all(cosines > 0.98), cosines.min()
    length = np.linalg.norm(normal, axis=-1)
    assert np.all(length <= alpha + 1e-5) and np.all(length[inner] > 0.97)     # the samples' normals agree
    assert not normal[alpha == 0.0].any()
    if mode == "dvr":       # one normal a pixel, times the coverage
        np.testing.assert_allclose(length, alpha, atol=1e-4)
        assert np.array_equal(extra["Denoising Albedo"], color[..., :3])


def test_the_frame_is_the_same_with_the_denoising_data(empty_scene, tmp_path):
    """The variant that writes the denoising data writes the same colour and depth: a path-traced
    outside, a DVR inside in an envelope, a sun and the World, on an opaque film."""
    obj, scene = structured_scene(tmp_path, size=32, samples=4)
    inside = obj.data.mida.inside
    inside.mode, inside.range_low, inside.range_high, inside.absorption = "dvr", 0.5, 1.0, 8.0
    helpers.add_envelope(obj, [((0.0, 0.0, 0.3), 0.5)], opacity=0.3)
    captured = []
    from mida_paint.engine import render_engine
    hook = lambda color, depth: captured.append((color.copy(), depth.copy()))     # noqa: E731
    render_engine.CAPTURE_HOOKS.append(hook)
    try:
        helpers.render_frame()
        enable_denoising_data(scene)
        _, extra = render_with_passes()
    finally:
        render_engine.CAPTURE_HOOKS.remove(hook)
    (plain, plain_depth), (with_data, data_depth) = captured[-2:]
    assert np.array_equal(plain, with_data) and np.array_equal(plain_depth, data_depth)
    assert 0.05 < np.abs(extra["Denoising Albedo"] - with_data[..., :3]).mean()


def test_the_passes_behind_lend_their_albedo_and_normal(empty_scene, tmp_path):
    """Two volumes: a DVR ball in front of a path-traced slab. Where the ball covers the slab, the
    albedo is the ball's colour over the slab's albedo, C + (1 - A) x albedo behind, and the normal the
    ball's over the slab's, each from the renders of each volume alone."""
    ball, scene = sphere_scene(tmp_path, "dvr", absorption=3.0)
    ball.location.z += 0.9
    slab_path = helpers.write_vdb(tmp_path / "slab.vdb", np.pad(np.ones((24, 24, 4), np.float32), 1),
                                  voxel_size=(0.1,) * 3)
    slab = helpers.add_volume(slab_path, name="Slab", low=0.0, high=1.0, mode="cinematic", density=3.0,
                              base_color=(0.2, 0.8, 0.4))
    slab.location = (-1.25, -1.25, -0.5)
    scene.mida.render_samples = 8
    enable_denoising_data(scene)
    alone = {}
    for shown, hidden in ((ball, slab), (slab, ball), (None, None)):
        if hidden is not None:
            hidden.hide_render = True
        color, extra = render_with_passes()
        alone[shown.name if shown else "both"] = color, extra
        if hidden is not None:
            hidden.hide_render = False
    (front, front_extra), (back, back_extra) = alone[ball.name], alone["Slab"]
    both, both_extra = alone["both"]
    a = front[..., 3:4]
    assert (a[..., 0] > 0.3).sum() > 100 and (back[..., 3] > 0.3).sum() > 300
    np.testing.assert_allclose(both, front + (1.0 - a) * back, atol=2e-5)
    np.testing.assert_allclose(both_extra["Denoising Albedo"],
                               front[..., :3] + (1.0 - a) * back_extra["Denoising Albedo"], atol=2e-5)
    np.testing.assert_allclose(both_extra["Denoising Normal"], front_extra["Denoising Normal"]
                               + (1.0 - a) * back_extra["Denoising Normal"], atol=2e-5)


def test_a_monte_carlo_mode_takes_its_samples_without_jitter(empty_scene, tmp_path):
    """Without jitter a final render of a path-traced style still averages render_samples paths: the
    same bits as with jitter (the march has nothing of its own to jitter there), not one sample's."""
    obj, scene = slab_scene(tmp_path, samples=8, max_bounces=2)
    add_sun((0.3, 0.1, -1.0), 2.0)
    scene.mida.use_jitter = False
    eight, _ = helpers.render_frame()
    scene.mida.use_jitter = True
    jittered, _ = helpers.render_frame()
    scene.mida.render_samples = 1
    one, _ = helpers.render_frame()
    assert np.array_equal(eight, jittered)
    assert np.abs(eight - one).max() > 0.2
    # the registry says which modes: no name is compared (tests/test_modes.py)
    from mida_paint import modes
    assert [name for name in modes.NAMES if modes.MODES[name].monte_carlo] == ["cinematic"]


def test_the_denoise_node_brings_a_16_sample_render_closer_to_the_converged_one(empty_scene, tmp_path):
    """mida.setup_composite's Denoise node (OpenImageDenoise, in the bpy wheel) on a 16-sample render,
    against 256 samples of another frame (independent streams): the RMSE falls to under 0.7x the raw
    render's (0.52x measured here, the reference's own noise included; docs/benchmarks.md has figures
    against 4096 samples)."""
    from mida_paint.operators import composite_ops
    obj, scene = structured_scene(tmp_path, size=40)
    scene.frame_set(2)
    scene.mida.render_samples = 256
    reference, _ = helpers.render_frame()
    scene.frame_set(1)
    scene.mida.render_samples = 16
    raw, _ = helpers.render_frame()
    assert composite_ops.setup_composite(scene, denoise=True, meshes=False) is None
    denoised = render_composited(scene, tmp_path / "denoised.exr")
    assert np.array_equal(denoised[..., 3], raw[..., 3])          # the node keeps the alpha
    raw_error, denoised_error = rmse(raw, reference), rmse(denoised, reference)
    assert 0.02 < raw_error and denoised_error < 0.7 * raw_error, (raw_error, denoised_error)


