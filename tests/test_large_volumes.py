"""Volumes over the memory budget or the GPU's 3D texture size render through a
downsampled copy (block means), with a note; the file keeps full resolution."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random


def test_block_mean_read_matches_closed_form(addon, tmp_path):
    from mida_paint.volume import vdb
    values = smooth_random((24, 16, 16), 4).astype(np.float32) + 1.0    # whole leaves: the file's box
    path = helpers.write_vdb(tmp_path / "v.vdb", values, voxel_size=(0.5, 0.7, 2.0), origin=(3.0, -1.0, 2.0))
    full = vdb.read_dense(helpers.openvdb(), str(path))
    third = vdb.read_dense(helpers.openvdb(), str(path), reduction=lambda shape: 3)
    assert third.reduction == 3 and third.full_shape == full.shape == values.shape
    assert third.shape == (8, 6, 6)
    np.testing.assert_allclose(third.values[3, 2, 1], values[9:12, 6:9, 3:6].mean(), rtol=1e-6)
    # the last block along j and k holds one file voxel, padded with itself
    np.testing.assert_allclose(third.values[7, 5, 5], values[21:24, 15, 15].mean(), rtol=1e-6)
    # a reduced voxel sits at the centre of the file voxels it averages
    centre = full.index_to_object @ np.array([10.0, 7.0, 4.0, 1.0])
    np.testing.assert_allclose(third.index_to_object @ np.array([3, 2, 1, 1.0]), centre)


def test_over_budget_volume_renders_downsampled_with_a_note(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import status, volume_cache
    values = smooth_random((80, 80, 80), 9).astype(np.float32)           # 2 MB of float32
    path = helpers.write_vdb(tmp_path / "big.vdb", values, voxel_size=(1 / 80,) * 3, origin=(-0.5,) * 3)
    obj = helpers.add_volume(path, low=0.2, high=1.0)
    helpers.setup_render(64, 64)
    helpers.add_camera((1.6, -2.2, 1.2))
    full_color, _ = helpers.render_frame()
    assert status.note_for(obj.name) == ""

    addon = bpy.context.preferences.addons.new()          # what enabling the add-on does
    addon.module = "mida_paint"
    try:
        addon.preferences.gpu_memory_mb = 1
        small_color, _ = helpers.render_frame()
    finally:
        bpy.context.preferences.addons.remove(addon)
        from mida_paint.engine import render_engine
        render_engine.update_volume_limits()    # the cache keeps the last render's limits: the defaults
    note = status.note_for(obj.name)
    assert "1/2 resolution" in note and "40 x 40 x 40 of 80 x 80 x 80" in note, note
    # same picture at half the detail: same footprint, close colours
    lit_full, lit_small = full_color[..., 3] > 0.02, small_color[..., 3] > 0.02
    assert (lit_full ^ lit_small).mean() < 0.03
    assert np.abs(full_color - small_color).mean() < 0.03
    assert not np.array_equal(full_color, small_color)
    volume_cache.clear()
