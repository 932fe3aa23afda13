"""The GLSL ray march (through bpy.ops.render.render) against the numpy reference."""

import math

import numpy as np
import pytest

import helpers

W, H = 40, 32
TOL = 2.0 / 255.0


def smooth_random(shape, seed):
    """Random field with structure: white noise blurred by a 3-voxel box filter, values in [0, 1]."""
    rng = np.random.default_rng(seed)
    vol = rng.random(shape)
    for axis in range(3):
        vol = (np.roll(vol, 1, axis) + vol + np.roll(vol, -1, axis)) / 3
    vol = (vol - vol.min()) / (vol.max() - vol.min())
    return vol.astype(np.float32)


def assert_close(gpu, ref, tol=TOL, quantile=0.995, max_tol=0.25):
    """99.5% of the channels within tol. The few others are rays that graze the box's edges, where
    float32 (GPU) and float64 (reference) disagree on whether the last sample lies inside."""
    err = np.abs(gpu - ref)
    assert np.quantile(err, quantile) <= tol, f"{quantile:.1%} of errors within {np.quantile(err, quantile):.4f}"
    assert err.max() <= max_tol, f"max error {err.max():.4f}"


def scene_with_volume(tmp_path, shape=(16, 16, 8), voxel=(0.1, 0.1, 0.1), seed=1, low=0.25, high=0.9, **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, seed), voxel_size=voxel)
    obj = helpers.add_volume(path, low=low, high=high, **style)
    return obj


def compare(obj, scene, **kw):
    gpu_rgba, gpu_depth = helpers.render_frame()
    ref_rgba, ref_depth = helpers.reference_frame(obj, scene)
    assert ref_rgba[..., 3].max() > 0.2, "the view should show the volume"
    assert_close(gpu_rgba, ref_rgba, **kw)
    both = (gpu_depth < 1e9) & (ref_depth < 1e9)
    assert both.mean() > 0.9 * (ref_depth < 1e9).mean()
    depth_err = np.abs(gpu_depth[both] - ref_depth[both])
    scale = max(1.0, float(ref_depth[both].max()))
    # a sample whose value sits on the range's edge may be visible in one and not the other
    assert np.quantile(depth_err, 0.99) < 1e-3 * scale
    assert depth_err.max() < 0.25 * scale
    return gpu_rgba, ref_rgba


@pytest.mark.parametrize("gamma", [-1.0, -0.5, 0.0, 0.5, 1.0])
@pytest.mark.parametrize("range_", [(0.25, 0.9), (0.55, 0.65)], ids=["wide", "narrow"])
def test_gammas_and_ranges_perspective(empty_scene, tmp_path, gamma, range_):
    obj = scene_with_volume(tmp_path, low=range_[0], high=range_[1], gamma=gamma,
                            base_color=(1.0, 0.6, 0.3), opacity=0.7)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    compare(obj, scene)


def test_orthographic_camera(empty_scene, tmp_path):
    obj = scene_with_volume(tmp_path, gamma=0.0)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((3.0, -2.0, 2.0), ortho_scale=2.6)
    compare(obj, scene)


def test_camera_inside_the_box(empty_scene, tmp_path):
    obj = scene_with_volume(tmp_path, shape=(24, 24, 24), low=0.5, high=0.9, opacity=0.3)
    obj.location = (-1.2, -1.2, -1.2)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((0.2, -0.1, 0.1), target=(1.0, 1.0, 0.3), lens=20.0, clip=(0.05, 100.0))
    compare(obj, scene)


def test_anisotropic_voxels_rotated_object(empty_scene, tmp_path):
    obj = scene_with_volume(tmp_path, shape=(16, 16, 8), voxel=(0.07, 0.07, 0.25), gamma=-0.5)
    obj.location = (0.3, -0.2, 0.1)
    obj.rotation_euler = (math.radians(20), math.radians(-35), math.radians(50))
    obj.scale = (1.2, 1.0, 0.8)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.5, -2.0, 1.6), target=(0.5, 0.3, 0.6))
    compare(obj, scene)


def test_jitter_matches_reference_and_is_repeatable(empty_scene, tmp_path):
    obj = scene_with_volume(tmp_path, gamma=0.0)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H, jitter=True)
    helpers.add_camera((2.2, -1.8, 1.3))
    first, _ = compare(obj, scene)
    second, _ = helpers.render_frame()
    assert np.array_equal(first, second)
    scene.frame_set(2)
    third, _ = helpers.render_frame()
    assert not np.array_equal(first, third)


def test_half_float_texture(empty_scene, tmp_path):
    """R16F: the reference samples the same half-rounded voxels."""
    rng_vol = smooth_random((16, 16, 8), 3) * 3000.0 - 1000.0   # CT-like magnitudes
    path = helpers.write_vdb(tmp_path / "hu.vdb", rng_vol, voxel_size=(0.1, 0.1, 0.1))
    obj = helpers.add_volume(path, low=200.0, high=1800.0)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H, fmt='R16F')
    helpers.add_camera((2.2, -1.8, 1.3))
    compare(obj, scene)


def test_empty_space_skipping_is_exact_on_a_sparse_volume(empty_scene, tmp_path):
    """Bright blobs in air: most macro cells are skipped, the image must not change."""
    n = 40
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    vol = np.zeros((n, n, n), np.float32)
    for centre, radius, value in (((10, 12, 20), 4.0, 900.0), ((28, 25, 12), 6.0, 1500.0), ((30, 8, 33), 3.0, 2500.0)):
        r = np.sqrt((i - centre[0]) ** 2 + (j - centre[1]) ** 2 + (k - centre[2]) ** 2)
        vol = np.maximum(vol, value * np.clip(1.2 - r / radius, 0, 1))
    path = helpers.write_vdb(tmp_path / "sparse.vdb", vol, voxel_size=(0.05,) * 3)
    obj = helpers.add_volume(path, low=300.0, high=2600.0, opacity=0.8)
    obj.location = (-1.0, -1.0, -1.0)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.6, -2.2, 1.5))
    from mida_paint.engine import volume_cache
    compare(obj, scene)
    cells = volume_cache.get(str(path)).cells
    assert np.mean((cells[..., 1] < 300.0)) > 0.5     # most cells are empty for this range


def test_macro_cells_bound_every_trilinear_sample():
    from mida_paint.volume import macro, sampling
    rng = np.random.default_rng(3)
    vol = rng.random((19, 9, 26)).astype(np.float32)
    cells = macro.min_max_cells(vol, 8)
    assert cells.shape == (3, 1, 4, 2)
    p = rng.random((5000, 3)) * (np.array(vol.shape) - 1)
    v = sampling.trilinear(vol.astype(np.float64), p)
    c = np.minimum((p // 8).astype(int), np.array(cells.shape[:3]) - 1)
    lo, hi = cells[c[:, 0], c[:, 1], c[:, 2], 0], cells[c[:, 0], c[:, 1], c[:, 2], 1]
    assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)
