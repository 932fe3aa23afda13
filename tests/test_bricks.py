"""Volumes larger than one texture are split into bricks (volume/bricks.py) and render exactly as
one texture does: the plan's closed forms, and GPU renders with bricks against the same render
from one texture and against the numpy reference, on thin bright structures that cross the
bricks' borders."""

import contextlib
import itertools

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

W, H = 48, 40


def test_plan_of_a_1024_cube_in_half_floats_cuts_the_slowest_axis():
    from mida_paint.volume import bricks
    # the default largest texture (1.5 GiB): two half-float bricks of 513 and 512 planes, three of float
    half = bricks.plan((1024, 1024, 1024), 2, 2048)
    assert half.counts == (2, 1, 1) and [s for _, s in half.bricks()] == [(513, 1024, 1024), (512, 1024, 1024)]
    assert bricks.plan((1024, 1024, 1024), 4, 2048).counts == (3, 1, 1)
    plan = bricks.plan((1024, 1024, 1024), 2, 2048, 1 << 30)
    # two bricks would hold 513 planes of 2 MiB, just over 1 GiB
    assert plan.counts == (3, 1, 1) and plan.stride == (341, 1024, 1024)
    assert [first for first, _ in plan.bricks()] == [(0, 0, 0), (341, 0, 0), (682, 0, 0)]
    assert [size for _, size in plan.bricks()] == [(342, 1024, 1024), (342, 1024, 1024), (342, 1024, 1024)]
    assert bricks.plan((1024, 1024, 1024), 4, 2048, 1 << 30).count == 5
    assert bricks.plan((512, 512, 300), 4, 2048, 1 << 30).count == 1
    assert bricks.plan((4000, 100, 100), 4, 2048, 1 << 30).counts == (2, 1, 1)      # texture size alone
    assert bricks.plan((3000, 3000, 100), 2, 2048, 1 << 30).counts == (2, 2, 1)
    assert bricks.plan((1024, 1024, 1024), 4, 2048, 256 << 20) is None              # 17 bricks needed


@pytest.mark.parametrize("shape, texture_bytes", [((48, 40, 36), 60000), ((9, 70, 33), 16000),
                                                  ((5, 5, 200), 4000), ((2, 3, 4), 32), ((24, 32, 40), 18564)])
def test_bricks_cover_the_volume_with_one_plane_of_overlap(shape, texture_bytes):
    from mida_paint.volume import bricks
    plan = bricks.plan(shape, 4, 2048, texture_bytes)
    assert plan is not None and plan.count <= bricks.MAX_BRICKS
    covered = np.zeros(shape, int)
    for first, size in plan.bricks():
        assert np.prod(size) * 4 <= texture_bytes
        covered[tuple(slice(f, f + n) for f, n in zip(first, size))] += 1
    assert covered.min() >= 1
    # every trilinear footprint lies in the brick its sample is read from
    rng = np.random.default_rng(0)
    boxes = list(plan.bricks())
    for p in itertools.chain(rng.random((400, 3)) * np.array(shape) - 0.5,
                             [np.array(shape, float) - 1.0, np.zeros(3), np.array(plan.stride, float)]):
        first, size = boxes[plan.brick_of(p)]
        clamped = np.clip(p, 0.0, np.array(shape) - 1.0)
        lo = np.floor(clamped)
        hi = np.minimum(lo + 1, np.array(shape) - 1)
        assert np.all(lo >= first) and np.all(hi < np.array(first) + np.array(size)), (p, first, size)


@contextlib.contextmanager
def largest_texture(texture_mb=None, texture_bytes=None):
    """The Largest Volume Texture preference (in MB), or a limit in bytes below a MB."""
    import bpy
    from mida_paint.engine import render_engine
    addon = bpy.context.preferences.addons.new()          # what enabling the add-on does
    addon.module = "mida_paint"
    original = render_engine.largest_texture_bytes
    try:
        if texture_mb is not None:
            addon.preferences.texture_mb = texture_mb
        else:
            render_engine.largest_texture_bytes = lambda: texture_bytes
        yield
    finally:
        render_engine.largest_texture_bytes = original
        bpy.context.preferences.addons.remove(addon)
        render_engine.update_volume_limits()    # the cache keeps the last render's limits: the defaults


def thin_structures(shape, borders):
    """Dim smooth noise crossed by one-voxel bright planes, lines and a diagonal tube, each lying on
    or next to a brick border (borders: voxel indices along each axis where bricks meet)."""
    vol = 0.3 * smooth_random(shape, 3)
    for axis, planes in enumerate(borders):
        for b in planes:
            for offset in (-1, 0, 1):
                index = [slice(None)] * 3
                index[axis] = b + offset
                index[(axis + 1) % 3] = slice(shape[(axis + 1) % 3] // 3, shape[(axis + 1) % 3] // 3 + 1)
                vol[tuple(index)] = 0.9 + 0.05 * offset           # a thin line in that plane
        if planes:
            index = [slice(None)] * 3
            index[axis] = planes[0]
            vol[tuple(index)][::5, ::5] = 1.0                     # a sparse grid of dots on the border
    n = min(shape)
    for t in range(n):
        vol[int(t * (shape[0] - 1) / (n - 1)), int(t * (shape[1] - 1) / (n - 1)),
            int(t * (shape[2] - 1) / (n - 1))] = 0.95              # a one-voxel diagonal tube
    return vol.astype(np.float32)


def _scene(tmp_path, shape, borders, **style):
    values = thin_structures(shape, borders)
    path = helpers.write_vdb(tmp_path / "thin.vdb", values, voxel_size=(1.0 / max(shape),) * 3,
                             origin=(-0.5,) * 3)
    obj = helpers.add_volume(path, low=0.2, high=1.0, **style)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((1.5, -1.9, 1.1))
    return obj, scene


STYLES = {
    "mida": dict(gamma=0.0, base_color=(1.0, 0.7, 0.4), opacity=0.8),
    "dvr_shaded": dict(mode='dvr', shade=True, absorption=30.0),
    "mip": dict(mode='mip'),
    "iso": dict(mode='iso', iso_value=0.6),
}


# (volume shape, brick bytes, the bricks along each axis): slabs cut i alone, cubes every axis
SPLITS = {"slabs": ((40, 32, 32), 45056, (4, 1, 1)), "cubes": ((24, 32, 40), 18564, (2, 2, 2))}


@pytest.mark.parametrize("style", sorted(STYLES))
@pytest.mark.parametrize("split", sorted(SPLITS))
def test_bricked_render_matches_one_texture_and_the_reference(empty_scene, tmp_path, style, split):
    from mida_paint.engine import status, volume_bricks, volume_cache
    from mida_paint.volume import bricks
    shape, limit, counts = SPLITS[split]
    plan = bricks.plan(shape, 4, 2048, limit)
    assert plan.counts == counts
    borders = [[(b + 1) * s for b in range(c - 1)] for s, c in zip(plan.stride, plan.counts)]
    obj, scene = _scene(tmp_path, shape, borders, **STYLES[style])
    one_color, one_depth = helpers.render_frame()
    uploads = volume_cache.counters["texture_uploads"]
    with largest_texture(texture_bytes=limit):
        color, depth = helpers.render_frame()
        entry = volume_cache.get(str(tmp_path / "thin.vdb"))
        assert volume_bricks.plan_for(entry, 'R32F') == plan
        assert "bricks" in status.note_for(obj.name)
    assert volume_cache.counters["texture_uploads"] - uploads == plan.count
    helpers.save_png_if_asked(f"bricks_{split}_{style}", color)
    assert one_color[..., 3].max() > 0.5, "the view should show the structures"
    # the same samples from other textures: equal up to the texture coordinates' rounding
    np.testing.assert_allclose(color, one_color, atol=2e-3)
    lit = one_depth < 1e9
    np.testing.assert_array_equal(depth < 1e9, lit)
    np.testing.assert_allclose(depth[lit], one_depth[lit], rtol=1e-4)
    ref_color, _ = helpers.reference_frame(obj, scene)
    assert_close(color, ref_color)


def test_bricked_render_with_an_envelope_and_samples_matches_the_reference(empty_scene, tmp_path):
    shape = (40, 32, 32)
    obj, scene = _scene(tmp_path, shape, [[10, 20, 30], [], []], gamma=0.0)
    obj.data.mida.inside.base_color = (0.2, 0.5, 1.0)
    obj.data.mida.inside.range_low = 0.5
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.3)], opacity=0.3)
    scene.mida.use_jitter = True
    scene.mida.render_samples = 3
    one_color, _ = helpers.render_frame()
    with largest_texture(texture_bytes=45056):
        color, _ = helpers.render_frame()
    np.testing.assert_allclose(color, one_color, atol=2e-3)
    ref_color, _ = helpers.reference_frame(obj, scene)
    assert_close(color, ref_color)


def test_largest_texture_preference_splits_a_volume_over_it(empty_scene, tmp_path):
    from mida_paint.engine import status, volume_cache
    shape = (72, 64, 64)                  # 1.1 MiB of float32: two bricks under a 1 MB limit
    obj, scene = _scene(tmp_path, shape, [[36], [], []])
    one_color, _ = helpers.render_frame()
    assert status.note_for(obj.name) == ""
    with largest_texture(texture_mb=1):
        color, _ = helpers.render_frame()
        note = status.note_for(obj.name)
    assert "Full resolution from 2 R32F bricks of up to 37 x 64 x 64 voxels" in note, note
    np.testing.assert_allclose(color, one_color, atol=2e-3)


def test_volumes_are_reduced_only_beyond_the_memory_budget_or_eight_bricks():
    from mida_paint.volume import bricks
    assert bricks.reduction_for((1024, 1024, 1024), 4096 << 20, 2048) == 1        # 5 R32F bricks
    assert bricks.reduction_for((4000, 300, 300), 4096 << 20, 2048) == 1          # 2 bricks along i
    assert bricks.reduction_for((512, 512, 300), 100 << 20, 2048) == 2            # 300 MiB -> 75 MiB
    assert bricks.reduction_for((20000, 64, 64), 4096 << 20, 2048) == 2          # 10 bricks of 2048
    f = bricks.reduction_for((700, 650, 600), 64 << 20, 16384)
    dims = [-(-n // f) for n in (700, 650, 600)]
    assert np.prod(dims) * 4 <= 64 << 20 and np.prod([-(-n // (f - 1)) for n in (700, 650, 600)]) * 4 > 64 << 20


def test_bricked_navigation_sized_frame_matches_the_reference(empty_scene, tmp_path):
    """A navigation frame is the same view drawn at 1/2 to 1/4 of the pixels per axis
    (engine/progressive.py): bricked, at half the resolution, with the cubes' split."""
    shape, limit, _ = SPLITS["cubes"]
    obj, scene = _scene(tmp_path, shape, [[12], [16], [20]], mode='dvr', shade=True, absorption=30.0)
    scene.render.resolution_percentage = 50
    with largest_texture(texture_bytes=limit):
        color, _ = helpers.render_frame()
    assert color.shape[:2] == (H // 2, W // 2)
    ref_color, _ = helpers.reference_frame(obj, scene)
    assert ref_color[..., 3].max() > 0.2
    assert_close(color, ref_color)


def test_a_volume_beyond_eight_bricks_of_the_limit_renders_reduced_with_a_note(empty_scene, tmp_path):
    from mida_paint.engine import status, volume_cache
    obj, scene = _scene(tmp_path, (24, 32, 40), [[], [], []])
    with largest_texture(texture_bytes=2000):           # 8 bricks hold 16 KB of the 120 KB
        color, _ = helpers.render_frame()
        note = status.note_for(obj.name)
        entry = volume_cache.get(str(tmp_path / "thin.vdb"))
    assert entry.grid.reduction == 3 and entry.grid.shape == (8, 11, 14), entry.grid.shape
    assert "Rendered at 1/3 resolution (8 x 11 x 14 of 24 x 32 x 40 voxels)" in note, note
    assert "more than 8 bricks" in note and "Largest Volume Texture" in note, note
    assert status.error_for(obj.name) == ""
    assert color[..., 3].max() > 0.1
