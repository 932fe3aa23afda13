"""Macro cells per axis (volume/macro.py cell_edges) and the empty reach of the march's jumps
(macro.empty_reach): the cell grids against brute-force numpy, and renders of volumes with
anisotropic voxels (a CT's 0.6 x 0.6 x 5 mm) against the same render without skipping and
against the numpy reference: with an envelope, labels as the inside region, and bricks."""

import itertools

import numpy as np
import pytest

import helpers
from test_bricks import largest_texture
from test_envelope_field import in_engine_render
from test_envelope_render import read_3d_texture
from test_gpu_vs_reference import assert_close, smooth_random
from test_label_regions import add_label, reference_with_labels, sphere_mask

W, H = 48, 40
SHAPE = (32, 28, 7)
VOXEL = (0.05, 0.05, 0.4)         # cell_edges: 8, 8, 1


def test_cell_edges_give_cells_of_about_the_same_physical_extent():
    from mida_paint.volume import macro
    assert macro.cell_edges((1.0, 1.0, 1.0)) == (8, 8, 8)
    assert macro.cell_edges((0.627, 0.627, 5.0)) == (8, 8, 1)          # the real CT of bench/real_ct.py
    assert macro.cell_edges((0.5, 0.5, 1.25)) == (8, 8, 4)             # 8 x 0.4 = 3.2: the power of two nearest
    assert macro.cell_edges((2.0, 1.0, 1.0)) == (4, 8, 8)
    assert macro.cell_edges((1.0, 1.0, 100.0)) == (8, 8, 1)            # at least one voxel
    assert macro.cell_edges((1.0, 0.0, 1.0)) == (8, 8, 8)              # a degenerate transform: one edge


@pytest.mark.parametrize("size", [(4, 2, 1), (3, 8, 2), (8, 8, 8), (1, 1, 5)])
def test_min_max_cells_per_axis_against_brute_force(size):
    from mida_paint.volume import macro
    rng = np.random.default_rng(5)
    values = rng.random((13, 9, 11)).astype(np.float32)
    cells = macro.min_max_cells(values, size)
    counts = [-(-(n - 1) // s) for n, s in zip(values.shape, size)]
    assert cells.shape == (*counts, 2)
    for c in itertools.product(*map(range, counts)):
        # cell c covers positions [c s, (c + 1) s) and reads voxels c s .. (c + 1) s (the apron)
        window = values[tuple(slice(ci * s, min((ci + 1) * s, n - 1) + 1)
                              for ci, s, n in zip(c, size, values.shape))]
        assert cells[c][0] == window.min() and cells[c][1] == window.max()


def test_per_axis_cells_bound_every_trilinear_sample():
    from mida_paint.volume import macro, sampling
    rng = np.random.default_rng(3)
    vol = rng.random((19, 17, 6)).astype(np.float32)
    edges = macro.cell_edges((0.5, 0.5, 4.0))
    assert edges == (8, 8, 1)
    cells = macro.min_max_cells(vol, edges)
    p = rng.random((5000, 3)) * (np.array(vol.shape) - 1)
    p[:100, 2] = np.round(p[:100, 2])                                   # on cell faces too
    v = sampling.trilinear(vol.astype(np.float64), p)
    c = np.minimum((p // np.array(edges)).astype(int), np.array(cells.shape[:3]) - 1)
    lo, hi = cells[c[:, 0], c[:, 1], c[:, 2], 0], cells[c[:, 0], c[:, 1], c[:, 2], 1]
    assert np.all(v >= lo - 1e-6) and np.all(v <= hi + 1e-6)


def test_empty_reach_is_the_chebyshev_distance_to_a_visible_cell_less_one():
    from mida_paint.volume import macro
    rng = np.random.default_rng(2)
    visible = rng.random((9, 7, 12)) < 0.03
    reach = macro.empty_reach(visible, cap=4)
    seen = np.argwhere(visible)
    assert len(seen) > 0
    for c in itertools.product(*map(range, visible.shape)):
        distance = np.abs(seen - np.array(c)).max(axis=1).min()
        assert reach[c] == min(max(distance - 1, 0), 4)
    assert macro.empty_reach(np.zeros((3, 3, 3), bool), cap=5).min() == 5     # nothing visible
    # a widened mask only grows: a cell whose max is just under the low bound stays visible
    cells = np.array([[[[0.0, np.float32(0.3)]]]], np.float32)
    assert not macro.visible_cells(cells, [(0.3000001, 1.0)])[0, 0, 0]
    assert macro.visible_cells(cells, [(0.3000001, 1.0)], widen=True)[0, 0, 0]


# ---------------------------------------------------------------------------
# renders: per-axis cells and jumps against the same frame without skipping and the reference

def ct_like(shape):
    """Soft tissue (0-0.5, under every test's range) with two bright blobs, a few slices thick:
    most cells hold nothing a style sees, and some lie several cells from the nearest that does."""
    values = 0.5 * smooth_random(shape, 7)
    i, j, k = np.indices(shape)
    for centre, radius in (((8.0, 9.0, 2.0), 4.5), ((24.0, 19.0, 5.0), 3.5)):
        d2 = (i - centre[0]) ** 2 + (j - centre[1]) ** 2 + (8.0 * (k - centre[2])) ** 2
        values = np.maximum(values, np.where(d2 <= radius ** 2, 1.0 - 0.4 * d2 / radius ** 2, 0.0))
    return values.astype(np.float32)


def anisotropic_scene(tmp_path, **style):
    values = ct_like(SHAPE)
    path = helpers.write_vdb(tmp_path / "ct.vdb", values, voxel_size=VOXEL)
    helpers.write_vdb(tmp_path / "ct_unskipped.vdb", values, voxel_size=VOXEL)
    obj = helpers.add_volume(path, low=0.55, high=0.9, **style)
    obj.location = tuple(-0.5 * n * v for n, v in zip(SHAPE, VOXEL))
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.6, -2.3, 1.6))
    return obj, scene


def render_without_skipping(monkeypatch, obj, tmp_path):
    """The frame of the same voxels in one macro cell (a copy of the file, so a fresh cache entry):
    every sample inside the box is taken."""
    from mida_paint.volume import macro
    monkeypatch.setattr(macro, "cell_edges", lambda voxel_size, base=8: (64, 64, 64))
    obj.data.filepath = str(tmp_path / "ct_unskipped.vdb")
    color, _ = helpers.render_frame()
    monkeypatch.undo()
    return color


def cells_of(obj):
    from mida_paint.engine import snapshot, volume_cache
    return volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)


def assert_skipping_was_exact(skipped, unskipped, obj, scene):
    assert skipped[..., 3].max() > 0.2, "the view should show the volume"
    np.testing.assert_array_equal(skipped, unskipped)
    assert_close(skipped, helpers.reference_frame(obj, scene)[0])


def test_anisotropic_render_equals_the_unskipped_one_and_the_reference(empty_scene, tmp_path, monkeypatch):
    from mida_paint.volume import macro
    obj, scene = anisotropic_scene(tmp_path, gamma=0.0, base_color=(1.0, 0.8, 0.6))
    skipped, _ = helpers.render_frame()
    entry = cells_of(obj)
    assert entry.cell_size == (8, 8, 1)
    assert entry.cells.shape[:3] == tuple(-(-(n - 1) // e) for n, e in zip(entry.grid.shape, (8, 8, 1)))
    # the march had cells to skip, and reaches to jump with
    visible = entry.cells[..., 1] >= 0.55
    assert 0.02 < visible.mean() < 0.5
    assert np.allclose(entry.cells_texture_key, ((0.55, 0.9),))
    assert macro.empty_reach(visible).max() >= 1
    helpers.save_png_if_asked("anisotropic_mida", skipped)
    assert_skipping_was_exact(skipped, render_without_skipping(monkeypatch, obj, tmp_path), obj, scene)


@pytest.mark.parametrize("style", [dict(mode='dvr', shade=True, absorption=30.0), dict(mode='mip'),
                                   dict(mode='iso', iso_value=0.7)])
def test_anisotropic_render_of_other_modes_equals_the_unskipped_one(empty_scene, tmp_path, monkeypatch, style):
    obj, scene = anisotropic_scene(tmp_path, **style)
    skipped, _ = helpers.render_frame()
    assert_skipping_was_exact(skipped, render_without_skipping(monkeypatch, obj, tmp_path), obj, scene)


def test_anisotropic_render_with_an_envelope(empty_scene, tmp_path, monkeypatch):
    obj, scene = anisotropic_scene(tmp_path, gamma=0.0)
    inside = obj.data.mida.inside
    inside.base_color, inside.range_low = (0.2, 0.5, 1.0), 0.45
    helpers.add_envelope(obj, [((0.2, 0.0, 0.3), 0.45)], opacity=0.3)
    skipped, _ = helpers.render_frame()
    helpers.save_png_if_asked("anisotropic_envelope", skipped)
    assert_skipping_was_exact(skipped, render_without_skipping(monkeypatch, obj, tmp_path), obj, scene)


def test_anisotropic_render_with_labels_as_the_inside_region(empty_scene, tmp_path, monkeypatch):
    obj, scene = anisotropic_scene(tmp_path, gamma=0.0)
    inside = obj.data.mida.inside
    inside.base_color, inside.gamma, inside.range_low = (1.0, 0.2, 0.1), 0.5, 0.3
    mask = sphere_mask(SHAPE, (15.0, 12.0, 3.0), 7.5)
    add_label(obj, mask, "Sphere")
    obj.data.mida.region_source = 'LABELS'
    skipped, _ = helpers.render_frame()
    assert (skipped[..., 0] - skipped[..., 2]).max() > 0.3        # the inside style draws the label
    assert_close(skipped, reference_with_labels(obj, scene, mask), tol=2 / 255)
    # the unskipped copy reads its labels from beside its own file
    from mida_paint.volume import macro
    monkeypatch.setattr(macro, "cell_edges", lambda voxel_size, base=8: (64, 64, 64))
    obj.data.filepath = str(tmp_path / "ct_unskipped.vdb")
    obj.data.mida.labels.clear()
    add_label(obj, mask, "Sphere")
    unskipped, _ = helpers.render_frame()
    np.testing.assert_array_equal(skipped, unskipped)


def test_anisotropic_bricked_render(empty_scene, tmp_path):
    from mida_paint.engine import volume_bricks
    obj, scene = anisotropic_scene(tmp_path, gamma=0.0)
    one, _ = helpers.render_frame()
    with largest_texture(texture_bytes=SHAPE[1] * SHAPE[2] * 4 * 12):
        bricked, _ = helpers.render_frame()
        assert volume_bricks.plan_for(cells_of(obj), 'R32F').count > 1
    np.testing.assert_allclose(bricked, one, atol=2e-3)
    assert_close(bricked, helpers.reference_frame(obj, scene)[0])


def test_envelope_field_cells_per_axis_bound_the_field_at_every_sample(empty_scene):
    """The GPU's field cell ranges (field_planes.comp / field_cells.comp) with per-axis edges:
    the field's trilinear value at any position of a cell (cell_of with these edges) lies in it."""
    from mida_paint.engine import envelope_gpu
    from mida_paint.envelope import field
    from mida_paint.volume import macro, sampling
    rng = np.random.default_rng(4)
    volume_shape = (30, 26, 9)
    index_to_world = np.diag([0.05, 0.05, 0.4, 1.0])
    edges = macro.cell_edges((0.05, 0.05, 0.4))
    counts = macro.min_max_cells(np.zeros(volume_shape, np.float32), edges).shape[:3]
    grid = field.FieldGrid(volume_shape, index_to_world, resolution=40)
    els = field.make_elements(np.eye(4), rng.uniform([0, 0, 0], [1.5, 1.3, 3.6], (6, 3)), np.tile([1.0, 0, 0, 0], (6, 1)),
                              rng.uniform(0.3, 0.6, 6), np.full(6, 2.0), np.zeros(6, int), np.full((6, 3), 0.5),
                              np.zeros(6, bool))
    rows = grid.element_rows(els)

    def bake():
        baked = envelope_gpu.baked_field("aniso", volume_shape, grid, rows, edges, counts)
        field_values = read_3d_texture(baked.texture, grid.shape)
        ranges = np.stack([read_3d_texture(baked.cells, counts, "RG32F", c) for c in (0, 1)], axis=-1)
        return field_values, ranges

    field_values, ranges = in_engine_render(bake)
    envelope_gpu.retain(set())
    assert np.allclose(field_values, grid.bake(els), atol=1e-4)
    p = rng.random((4000, 3)) * (np.array(volume_shape) - 1)
    scale = np.array(grid.shape) / np.array(volume_shape)
    f = sampling.trilinear(field_values.astype(np.float64), (p + 0.5) * scale - 0.5)
    c = np.minimum((p // np.array(edges)).astype(int), np.array(counts) - 1)
    lo, hi = ranges[c[:, 0], c[:, 1], c[:, 2], 0], ranges[c[:, 0], c[:, 1], c[:, 2], 1]
    assert f.max() > 0.0 > f.min() or f.ptp() > 0.1
    assert np.all(f >= lo - 1e-5) and np.all(f <= hi + 1e-5)
    assert (hi - lo).min() < (hi - lo).max()                          # ranges differ per cell
