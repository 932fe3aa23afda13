"""Labels in their own colours (the Label Colours mode, modes/labels.py) and smooth label boundaries
(reference/labels.py): the numerics against closed forms, the label map read from its files, and the
GPU against the numpy twin; the label list's isolate and name search."""

import os
from types import SimpleNamespace

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

from mida_paint.constants import LABEL_COUNT, LABEL_NUMBERS
from mida_paint.reference import labels as smooth
from mida_paint.volume import label_bits

W, H = 48, 40
TOL = 2 / 255
COLOURS = {1: (0.9, 0.15, 0.1), 2: (0.1, 0.8, 0.2), 3: (0.15, 0.3, 0.95)}


# ---------------------------------------------------------------- numerics (bpy-free)

def test_numbers_pack_three_a_texel_exactly():
    rng = np.random.default_rng(3)
    for nk in (1, 3, 7, 10):
        numbers = rng.integers(0, 256, (4, 5, nk)).astype(np.uint8)
        numbers[0, 0, :] = 255                  # the largest number in every byte of a texel
        packed = label_bits.pack_numbers(numbers)
        assert packed.dtype == np.float32 and packed.shape == (4, 5, -(-nk // LABEL_NUMBERS))
        assert packed.max() < 2 ** 24            # whole numbers a float32 holds exactly
        assert np.array_equal(label_bits.unpack_numbers(packed, numbers.shape), numbers)


def two_labels(shape=(12, 10, 10), plane=4.5):
    """Label 1 below i = plane, label 3 above (numbers 1 and 3: an interpolation of the numbers would
    draw a streak of 2 between them)."""
    numbers = np.where(np.arange(shape[0])[:, None, None] < plane, 1, 3) * np.ones(shape, np.uint8)
    return numbers.astype(np.uint8)


def shown(*labels):
    flags = np.zeros(LABEL_COUNT + 1, bool)
    flags[list(labels)] = True
    return flags


def test_two_labels_meet_where_their_indicators_are_one_half_with_no_label_between():
    numbers = two_labels()
    i = np.linspace(0.0, 11.0, 221)
    p = np.stack([i, np.full_like(i, 4.3), np.full_like(i, 5.7)], -1)
    label, weight, total = smooth.pick(numbers, shown(1, 2, 3), p)
    assert set(np.unique(label)) == {1, 3}                    # never the 2 between the numbers
    assert np.allclose(total, 1.0)                            # the two fill space: no gap at the boundary
    # the boundary: where label 1's indicator, linear between voxels 4 and 5, is 0.5
    assert np.array_equal(label == 1, i <= 4.5)
    assert np.allclose(smooth.label_indicator(numbers, np.ones(len(i), int), p)[i <= 4.5][-1], 0.5)
    assert np.all(weight >= 0.5)


def test_a_label_against_nothing_ends_at_its_indicator_half_and_hidden_labels_are_nothing():
    numbers = two_labels()
    i = np.linspace(0.0, 11.0, 221)
    p = np.stack([i, np.full_like(i, 4.0), np.full_like(i, 6.0)], -1)
    label, _, total = smooth.pick(numbers, shown(1), p)       # label 3 hidden
    drawn = total > 0.5
    assert np.array_equal(drawn, i < 4.5) and np.all(label[drawn] == 1)
    # a sphere's 0.5 isosurface of the interpolated indicator lies within half a voxel of its radius
    c, r = np.array([10.0, 10.0, 10.0]), 6.3
    grid = np.indices((21, 21, 21)).transpose(1, 2, 3, 0)
    ball = (np.linalg.norm(grid - c, axis=-1) <= r).astype(np.uint8) * 2
    rng = np.random.default_rng(1)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for radius, inside in ((r - 0.9, True), (r + 0.9, False)):
        _, _, total = smooth.pick(ball, shown(2), c + radius * d)
        assert np.all((total > 0.5) == inside)


def test_three_labels_meeting_leave_no_hole():
    numbers = np.zeros((2, 2, 2), np.uint8)
    numbers[0], numbers[1, 0], numbers[1, 1] = 1, 2, 3          # weights 0.5 / 0.25 / 0.25 at the centre
    numbers[0, 0, 0], numbers[0, 1, 1] = 2, 3                  # now 0.25 / 0.375 / 0.375
    label, weight, total = smooth.pick(numbers, shown(1, 2, 3), np.array([[0.5, 0.5, 0.5]]))
    assert total[0] == pytest.approx(1.0) and weight[0] < 0.5 and label[0] in (2, 3)


def test_the_union_region_is_the_interpolated_mask_above_one_half():
    mask = np.zeros((6, 6, 6), bool)
    mask[2:4, 2:4, 2:4] = True
    p = np.array([[1.6, 2.5, 2.5], [1.4, 2.5, 2.5], [2.5, 3.4, 2.5], [2.5, 3.6, 2.5], [2.5, 2.5, 2.5]])
    assert list(smooth.union_lookup(mask)(p)) == [True, False, True, False, True]


def write_map(obj, numbers):
    """numbers (on the volume's voxels) as a label map file beside the scan, as mida.import_label_map writes."""
    from mida_paint.engine import snapshot, volume_cache
    from mida_paint.segmentation import label_io
    from mida_paint.volume import vdb
    entry = entry_of(obj)
    path = os.path.join(os.path.dirname(snapshot.volume_file(obj.data)), "v_labelmap_test.vdb")
    return vdb.write_grid(volume_cache.bundled_openvdb(), path, numbers.astype(np.float32),
                          entry.grid.index_to_object, label_io.MAP_GRID_NAME, {}, background=0.0)


def test_a_map_and_a_grown_mask_join_one_map_the_later_label_over_the_earlier(empty_scene, tmp_path):
    from mida_paint.engine import snapshot, volume_cache
    from mida_paint.segmentation import label_map
    from test_label_regions import add_label
    obj, _ = volume_scene(tmp_path)
    shape = entry_of(obj).grid.shape
    numbers = phantom(shape)
    add_map_labels(obj, write_map(obj, numbers))
    grown = np.zeros(shape, bool)
    grown[:6, :6, :6] = True                                 # over part of label 1's ball
    add_label(obj, grown, "Grown").color = (1.0, 1.0, 0.0)
    entries = snapshot.label_entries(obj.data)
    assert [e.file.value for e in entries] == [1, 2, 3, 0]
    entry = entry_of(obj)
    found = label_map.read_numbers(volume_cache.bundled_openvdb(), entries, shape, entry.grid.index_to_object)
    expected = numbers.copy()
    expected[grown] = 4
    assert np.array_equal(found, expected)
    obj.data.mida.labels[1].show = False
    table = label_map.colour_table(snapshot.label_entries(obj.data))
    assert np.allclose(table[4], (1.0, 1.0, 0.0, 1.0)) and table[2, 3] == 0.0 and not table[5:].any()
    cells = label_map.shown_cells(found, table, entry.cell_size)
    truth = np.isin(found, (1, 3, 4))
    ci, cj, ck = cells.shape
    size = entry.cell_size
    for c in np.ndindex(ci, cj, ck):           # a cell holds a shown label in the voxels its samples read
        window = tuple(slice(a * s, a * s + s + 1) for a, s in zip(c, size))
        assert cells[c] == truth[window].any()


# ---------------------------------------------------------------- the GPU against the twin

def volume_scene(tmp_path, shape=(24, 24, 16), **outside):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, 20), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9, base_color=(0.9, 0.9, 0.9), **outside)
    obj.location = (-0.96, -0.96, -0.64)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    return obj, scene


def entry_of(obj):
    from test_label_regions import entry_of as entry
    return entry(obj)


def phantom(shape):
    """Label 1 a ball, 2 a box touching it, 3 a smaller ball inside the box's corner."""
    i, j, k = np.indices(shape)
    numbers = np.zeros(shape, np.uint8)
    numbers[(i - 8.3) ** 2 + (j - 9.1) ** 2 + (k - 7.6) ** 2 <= 6.2 ** 2] = 1
    numbers[(i >= 13) & (i <= 21) & (j >= 5) & (j <= 18) & (k >= 3) & (k <= 12)] = 2
    numbers[(i - 17.5) ** 2 + (j - 15.0) ** 2 + (k - 9.0) ** 2 <= 3.1 ** 2] = 3
    return numbers


def add_map_labels(obj, path, opacity=1.0):
    for value, colour in COLOURS.items():
        label = obj.data.mida.labels.add()
        label.name, label.filepath, label.map_value = f"Organ {value}", path, value
        label.color, label.opacity = colour, opacity


def twin_map(obj):
    """The label map as the twin reads it, from the test's own numbers and the list's flags."""
    numbers = phantom(entry_of(obj).grid.shape)
    table = np.zeros((LABEL_COUNT + 1, 4))
    for number, label in enumerate(obj.data.mida.labels, 1):
        if label.show:
            table[number] = (*label.color, label.opacity)
    return SimpleNamespace(numbers=numbers, table=table)


def reference(obj, scene, labels=None):
    import bpy
    from mida_paint.engine import render_engine, snapshot
    from mida_paint.reference import mida
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    entry = entry_of(obj)
    settings = obj.data.mida
    outside, inside = settings.outside.to_style(), settings.inside.to_style()
    outside.label_map = inside.label_map = twin_map(obj)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    rgba, _ = mida.render_volume(entry.grid.values, index_to_world, outside, (entry.grid.value_min, entry.grid.value_max),
                                 view, proj, full, rect, sample_rate=settings.sample_rate, inside=inside,
                                 labels=labels)
    return rgba


def label_scene(tmp_path, opacity=1.0, **outside):
    obj, scene = volume_scene(tmp_path, **outside)
    add_map_labels(obj, write_map(obj, phantom(entry_of(obj).grid.shape)), opacity)
    return obj, scene


def colour_of_pixels(rgba):
    """Each opaque pixel's nearest label colour and its distance."""
    colours = np.array(list(COLOURS.values()))
    d = np.linalg.norm(rgba[..., None, :3] - colours, axis=-1)
    return d.argmin(-1) + 1, d.min(-1)


def test_labels_draw_in_their_colours_exactly_with_no_streak_between(empty_scene, tmp_path):
    obj, scene = label_scene(tmp_path, mode="labels")
    gpu, _ = helpers.render_frame()
    assert_close(gpu, reference(obj, scene), tol=TOL)
    opaque = gpu[..., 3] > 0.999
    nearest, distance = colour_of_pixels(gpu)
    assert opaque.mean() > 0.2 and np.all(distance[opaque] < 1e-5)      # every colour a label's own
    assert set(np.unique(nearest[opaque])) == {1, 2}          # 3 lies inside the opaque box
    assert np.all(gpu[..., 3][~opaque] < 1e-6)                          # a surface of opacity 1 or nothing


def test_shaded_labels_and_a_translucent_surface_against_the_twin(empty_scene, tmp_path):
    obj, scene = label_scene(tmp_path, opacity=0.6, mode="labels", shade=True)
    gpu, _ = helpers.render_frame()
    assert_close(gpu, reference(obj, scene), tol=TOL)
    lit = gpu[..., 3] > 0.5
    assert gpu[..., 3].max() > 0.8                  # surfaces behind surfaces: 1 - 0.4^2 and more
    assert np.std(gpu[..., 0][lit]) > 0.05          # shaded, not flat


def test_hidden_labels_are_skipped_and_isolate_shows_one(empty_scene, tmp_path):
    import bpy
    obj, scene = label_scene(tmp_path, mode="labels", range_low=5.0, range_high=6.0)
    all_shown, _ = helpers.render_frame()
    bpy.context.view_layer.objects.active = obj
    labels = obj.data.mida.labels
    labels[1].show = False                          # the box: the ball inside it shows
    gpu, _ = helpers.render_frame()
    assert_close(gpu, reference(obj, scene), tol=TOL)
    nearest, distance = colour_of_pixels(gpu)
    opaque = gpu[..., 3] > 0.999
    assert 2 not in set(np.unique(nearest[opaque])) and 3 in set(np.unique(nearest[opaque]))
    assert bpy.ops.mida.isolate_label(label_index=2) == {'FINISHED'}
    assert [label.show for label in labels] == [False, False, True]
    alone, _ = helpers.render_frame()
    assert_close(alone, reference(obj, scene), tol=TOL)
    assert bpy.ops.mida.isolate_label(label_index=2) == {'FINISHED'}      # isolated: all again
    assert all(label.show for label in labels)
    again, _ = helpers.render_frame()
    assert np.array_equal(again, all_shown)


@pytest.mark.parametrize("outside_visible", [True, False])
def test_label_colours_inside_the_labels_region_with_the_scan_outside(empty_scene, tmp_path, outside_visible):
    """Region Labels (the shown labels' union, smooth) in the Label Colours mode, the scan's MIDA outside:
    where the outside style sees nothing the march skips every cell away from a label."""
    obj, scene = label_scene(tmp_path, **({} if outside_visible else {"range_low": 5.0, "range_high": 6.0}))
    obj.data.mida.inside.mode = "labels"
    obj.data.mida.region_source = 'LABELS'
    gpu, _ = helpers.render_frame()
    assert_close(gpu, reference(obj, scene, labels=phantom(entry_of(obj).grid.shape) > 0), tol=TOL)
    if not outside_visible:         # the labels alone, each in its colour
        nearest, distance = colour_of_pixels(gpu)
        opaque = gpu[..., 3] > 0.999
        assert set(np.unique(nearest[opaque])) == {1, 2} and np.all(distance[opaque] < 1e-5)


def test_the_label_list_searches_names(addon):
    import bpy
    from mida_paint.ui import labels_panel
    volume = bpy.data.volumes.new("V")
    for name in ("Liver", "Left kidney", "Right kidney", "Spleen"):
        volume.mida.labels.add().name = name
    flag = 1 << 30
    flags, order = labels_panel.filtered_labels(volume.mida.labels, "*kidney*", False, flag)
    assert [bool(f & flag) for f in flags] == [False, True, True, False]
    flags, order = labels_panel.filtered_labels(volume.mida.labels, "", True, flag)
    assert flags == [] and [volume.mida.labels[i].name for i in np.argsort(order)] == \
        ["Left kidney", "Liver", "Right kidney", "Spleen"]


def test_an_unreadable_map_is_reported_and_the_volume_drawn_without_its_colours(empty_scene, tmp_path):
    from mida_paint.engine import frame
    obj, scene = label_scene(tmp_path, mode="labels")
    os.remove(bpy_path(obj.data.mida.labels[0].filepath))
    errors = []
    snap = take_snapshot()
    resolved = frame.resolve(snap, lambda name, message: errors.append(message))
    assert len(resolved) == 1 and resolved[0].label_colours is None
    assert len(errors) == 1 and "\n" not in errors[0]


def bpy_path(path):
    import bpy
    return bpy.path.abspath(path)


def take_snapshot():
    import bpy
    from mida_paint.engine import snapshot
    return snapshot.take(bpy.context.evaluated_depsgraph_get())


def _deferred_defines(obj, scene):
    """The LABELS_OPAQUE part of the march defines of the volume as the next frame draws it."""
    import bpy
    from mida_paint.engine import frame, snapshot
    snap = snapshot.take(bpy.context.evaluated_depsgraph_get())
    (vol,) = frame.resolve(snap, lambda *a: None, with_gpu=False)
    return frame.labels_deferred(vol, None)


@pytest.mark.parametrize("shade", [False, True])
def test_opaque_labels_picked_once_a_ray_draw_what_the_loop_draws(empty_scene, tmp_path, monkeypatch, shade):
    """Region Labels with every shown label opaque: the labels mode keeps the first inside sample and
    picks and shades it in its finish (LABELS_OPAQUE); the frame is the per-sample variant's to the bit
    and the twin's, with the scan's DVR outside."""
    from mida_paint.engine import frame
    obj, scene = label_scene(tmp_path, gamma=-1.0)
    obj.data.mida.inside.mode = "labels"
    obj.data.mida.inside.shade = shade
    obj.data.mida.region_source = 'LABELS'
    obj.data.mida.labels[1].show = False            # isolate-like: a hidden label keeps it exact
    assert _deferred_defines(obj, scene) == {"LABELS_OPAQUE": ""}
    deferred, _ = helpers.render_frame()
    assert_close(deferred, reference(obj, scene, labels=np.isin(phantom(entry_of(obj).grid.shape), (1, 3))),
                 tol=TOL)
    monkeypatch.setattr(frame, "labels_deferred", lambda vol, baked: {})
    per_sample, _ = helpers.render_frame()
    assert np.abs(deferred - per_sample).max() <= 1e-6
    assert (deferred[..., 3] > 0.999).mean() > 0.2


def test_translucent_or_overlapped_labels_keep_the_per_sample_labels(empty_scene, tmp_path):
    """The finish draws one opaque entry a ray: a translucent label, an outside style that does not stop a
    ray once opaque (MIDA), or a hidden label listed later over a shown one's voxels (the region's mask
    then holds voxels of no shown number) keep the loop's."""
    from test_label_regions import add_label
    obj, scene = label_scene(tmp_path, opacity=0.6, gamma=-1.0)
    obj.data.mida.inside.mode = "labels"
    obj.data.mida.region_source = 'LABELS'
    assert _deferred_defines(obj, scene) == {}
    for label in obj.data.mida.labels:
        label.opacity = 1.0
    assert _deferred_defines(obj, scene) == {"LABELS_OPAQUE": ""}
    obj.data.mida.outside.gamma = 0.0               # MIDA outside: its later samples reach the labels' colour
    assert _deferred_defines(obj, scene) == {}
    obj.data.mida.outside.gamma = -1.0
    grown = np.zeros(entry_of(obj).grid.shape, bool)
    grown[:6, :6, :6] = True                                 # over part of label 1's ball
    add_label(obj, grown, "Grown").show = False
    assert _deferred_defines(obj, scene) == {}
    obj.data.mida.region_source = 'ENVELOPE'                 # labels mode without the labels region
    assert _deferred_defines(obj, scene) == {}


@pytest.mark.parametrize("opacity", [1.0, 0.5])
def test_labels_cast_shadows_by_their_opacity(empty_scene, tmp_path, opacity):
    """Label Colours lit by a shadowing sun: the illumination volume's medium in the labels' region is the
    label map, each shown label's opacity over a voxel edge, as the twin says (a hidden label casts
    nothing), and the labels behind the ball, seen from the sun, are darker than without shadows."""
    from test_illumination import TOL as LIGHT_TOL, captured_illumination
    from test_shading import add_light
    from mida_paint import modes
    from mida_paint.engine import illumination, snapshot
    from mida_paint.modes.shading import opacity_extinction
    from mida_paint.reference import illumination as light_twin, mida
    import bpy
    obj, scene = label_scene(tmp_path, opacity=opacity, gamma=-1.0, range_low=5.0, range_high=6.0)
    settings = obj.data.mida
    settings.region_source = 'LABELS'
    settings.labels[2].show = False                 # the small ball: shown in no colour, it casts nothing
    inside = settings.inside
    inside.mode, inside.shade, inside.light_source, inside.shadow_strength = "labels", True, 'SCENE', 1.0
    add_light('SUN', (0, 0, 0), 2.0, target=(1.0, 0.25, -0.2))     # from the ball's side towards the box
    lit, gpu = captured_illumination(obj)
    entry = entry_of(obj)
    numbers = phantom(entry.grid.shape)
    table = twin_map(obj).table
    shown = np.isin(numbers, (1, 2))
    top = np.array(entry.grid.shape) - 1

    def label_opacity(p):
        v = np.floor(np.clip(p, 0.0, top) + 0.5).astype(np.int64)
        return table[numbers[v[:, 0], v[:, 1], v[:, 2]], 3]
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    edge = float(np.linalg.norm(index_to_world[:3, :3], axis=0).min())
    outside_style, inside_style = settings.outside.to_style(), inside.to_style()
    tables, params = modes.extinction_rows(outside_style, inside_style, edge)
    assert params[1][3] == pytest.approx(1.0 / edge) and params[0][3] == 0.0
    lights = illumination.shadowed_lights((outside_style, inside_style),
                                          snapshot.take(bpy.context.evaluated_depsgraph_get()).lights)
    expected = light_twin.illumination(entry.grid.values, index_to_world, tables, params, lights,
                                       (0.0, 0.0), mida.label_lookup(shown), label_opacity=label_opacity)
    sigma, _ = light_twin.extinction_volume(entry.grid.values, expected.shape[:3], tables, params,
                                            mida.label_lookup(shown), label_opacity)
    assert np.allclose(gpu["extinction"][..., 0], sigma, rtol=1e-5, atol=1e-4)
    assert sigma.max() == pytest.approx(float(opacity_extinction(opacity, edge)), rel=1e-6)
    assert np.abs(gpu["light"] - expected).max() <= LIGHT_TOL
    assert expected[..., 0].min() < (0.2 if opacity == 1.0 else 0.8)        # the labels' own shadow
    inside.shadow_strength = 0.0
    unshadowed, _ = helpers.render_frame()
    helpers.save_png_if_asked(f"labels_shadowed_{opacity}", lit)
    helpers.save_png_if_asked(f"labels_unshadowed_{opacity}", unshadowed)
    drawn = lit[..., 3] > 0.1
    assert np.array_equal(lit[..., 3], unshadowed[..., 3])               # light changes no opacity
    darker = (lit[..., :3].sum(-1) < unshadowed[..., :3].sum(-1) - 0.05) & drawn
    assert darker.mean() > 0.02 and np.all(lit[..., :3][drawn] <= unshadowed[..., :3][drawn] + 1e-5)


def test_translucent_labels_skip_the_inside_of_the_label_a_ray_is_in_exactly(empty_scene, tmp_path, monkeypatch):
    """Translucent labels large enough to hold whole macro cells of one label (uniform_cells): the march
    skips those cells while the ray is in that label (labels_idle) and draws the frame the sample-by-sample
    march draws (the path the twin comparisons above hold); a skip that forgot its last sample fails it."""
    import bpy
    from mida_paint.engine import volume_cache
    from mida_paint.segmentation import label_map
    obj, scene = volume_scene(tmp_path, shape=(40, 36, 34))
    shape = entry_of(obj).grid.shape
    i, j, k = np.indices(shape)
    numbers = np.zeros(shape, np.uint8)
    numbers[(i - 18.2) ** 2 + (j - 17.1) ** 2 + (k - 16.4) ** 2 <= 14.5 ** 2] = 1
    numbers[(i >= 22) & (i <= 37) & (j >= 4) & (j <= 30) & (k >= 6) & (k <= 28)] = 2
    path = write_map(obj, numbers)
    for value, colour in ((1, COLOURS[1]), (2, COLOURS[2])):
        label = obj.data.mida.labels.add()
        label.name, label.filepath, label.map_value = f"Organ {value}", path, value
        label.color, label.opacity = colour, 0.3
    obj.data.mida.outside.mode = "labels"
    assert (label_map.uniform_cells(numbers, entry_of(obj).cell_size) > 0).sum() >= 4
    skipping, _ = helpers.render_frame()
    from mida_paint.engine import frame
    monkeypatch.setattr(volume_cache, "label_uniform_texture",          # no cell of one label: none skipped
                        lambda colours: frame._placeholder('R32F', (-1.0,)))
    every, _ = helpers.render_frame()
    assert np.abs(skipping - every).max() <= 1e-6
    assert (skipping[..., 3] > 0.3).mean() > 0.1

