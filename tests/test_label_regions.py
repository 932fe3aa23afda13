"""Labels as the inside region (volume.mida.region_source 'LABELS'): the GPU ray march against the
numpy reference (reference/mida.py, label_lookup), and the envelope path unchanged beside it."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

W, H = 48, 40
TOL = 2 / 255


def volume_scene(tmp_path, shape=(24, 24, 16), **outside):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(shape, 20), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9, base_color=(0.9, 0.9, 0.9), **outside)
    obj.location = (-0.96, -0.96, -0.64)
    inside = obj.data.mida.inside
    inside.base_color, inside.gamma, inside.range_low = (1.0, 0.2, 0.1), 0.5, 0.3
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    return obj, scene


def entry_of(obj):
    from mida_paint.engine import snapshot, volume_cache
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    assert not entry.error, entry.error
    return entry


def sphere_mask(shape, centre, radius):
    i, j, k = np.indices(shape)
    return (i - centre[0]) ** 2 + (j - centre[1]) ** 2 + (k - centre[2]) ** 2 <= radius ** 2


def add_label(obj, mask, name, show=True):
    """Write mask (on the volume's voxels) as a label file beside the scan, as mida.grow_label does."""
    from mida_paint.engine import snapshot, volume_cache
    from mida_paint.segmentation import label_io
    entry = entry_of(obj)
    occupied = np.argwhere(mask)
    path = label_io.write_label(volume_cache.bundled_openvdb(), label_io.label_path(snapshot.volume_file(obj.data), name),
                                mask, occupied.min(0), occupied.max(0), entry.grid.index_to_object)
    label = obj.data.mida.labels.add()
    label.name, label.filepath, label.show = name, path, show
    label.voxel_count = int(mask.sum())
    return label


def reference_with_labels(obj, scene, labels):
    """The numpy reference render of obj through the scene camera, labels (a mask on the volume's
    voxels, or None) as the inside region."""
    import bpy
    from mida_paint.engine import render_engine, snapshot
    from mida_paint.reference import mida
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    entry = entry_of(obj)
    settings = obj.data.mida
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    rgba, _ = mida.render_volume(entry.grid.values, index_to_world, settings.outside.to_style(),
                                 (entry.grid.value_min, entry.grid.value_max), view, proj, full, rect,
                                 sample_rate=settings.sample_rate, inside=settings.inside.to_style(), labels=labels)
    return rgba


def label_scene(tmp_path, shape=(24, 24, 16), **outside):
    obj, scene = volume_scene(tmp_path, shape, **outside)
    shape = entry_of(obj).grid.shape
    mask = sphere_mask(shape, (np.array(shape) - 1) / 2.0 + (2.0, -1.0, 0.5), 6.5)
    add_label(obj, mask, "Sphere")
    obj.data.mida.region_source = 'LABELS'
    return obj, scene, mask


@pytest.mark.parametrize("outside_visible", [True, False])
def test_label_region_against_the_reference(empty_scene, tmp_path, outside_visible):
    # outside_visible False: the outside style sees nothing, so the march skips every cell wholly
    # outside the label; a wrong cell classification would drop or add samples
    outside = {} if outside_visible else {"range_low": 5.0, "range_high": 6.0}
    obj, scene, mask = label_scene(tmp_path, **outside)
    gpu, _ = helpers.render_frame()
    ref = reference_with_labels(obj, scene, mask)
    assert_close(gpu, ref, tol=TOL)
    lit = gpu[..., 3] > 0.2
    redness = gpu[..., 0] - gpu[..., 2]
    assert redness[lit].max() > 0.3              # the inside style draws the label
    if outside_visible:
        assert redness[lit].min() < 0.05          # and the outside style the rest
    else:
        # nothing but the label: every lit pixel looks through the sphere
        assert lit.mean() < 0.4 and redness[lit].min() > 0.05


def test_a_mask_over_several_packed_texels_against_the_reference(empty_scene, tmp_path):
    """The GPU holds the mask LABEL_BITS voxels a texel along k (volume/label_bits.py): a volume 37
    voxels deep (three texels, the last one part empty) with the sphere across the texels'
    borders draws as the reference does."""
    obj, scene, mask = label_scene(tmp_path, shape=(20, 18, 37))
    tail = sphere_mask(mask.shape, (10.0, 8.0, 33.0), 3.5)            # into the last, padded texel
    add_label(obj, tail, "Tail")
    mask = mask | tail
    assert mask[:, :, :16].any() and mask[:, :, 16:32].any() and mask[:, :, 32:].any()
    gpu, _ = helpers.render_frame()
    ref = reference_with_labels(obj, scene, mask)
    assert_close(gpu, ref, tol=TOL)
    redness = gpu[..., 0] - gpu[..., 2]
    assert redness.max() > 0.3                   # the inside style draws the label


def test_the_filtered_mask_holds_the_mask_and_draws_as_the_packed_bits(empty_scene, tmp_path, monkeypatch):
    """The mask unpacked to a voxel a texel (volume_cache.label_mask_texture, label_unpack.comp) holds the
    mask exactly; the march reading it with the texture unit's filter (LABEL_FILTERED) draws the frame the
    hand interpolation of the packed bits draws, on a volume whose mask crosses the packed texels."""
    from test_envelope_render import read_3d_texture
    from mida_paint.engine import volume_cache
    obj, scene, mask = label_scene(tmp_path, shape=(20, 18, 37))
    tail = sphere_mask(mask.shape, (10.0, 8.0, 33.0), 3.5)
    add_label(obj, tail, "Tail")
    read = {}

    def grab(color, depth):
        region = next(iter(volume_cache._label_regions.values()))
        read["mask"] = read_3d_texture(region.mask_texture, region.mask.shape, "R16F")
        read["truth"] = region.mask
    filtered, _ = helpers.render_frame_with(grab)
    assert np.array_equal(read["mask"], read["truth"].astype(np.float32)) and read["truth"].any()
    monkeypatch.setattr(volume_cache, "label_mask_texture", lambda region: None)
    packed, _ = helpers.render_frame()
    assert np.abs(filtered - packed).max() <= 1e-6 and (filtered[..., 3] > 0.5).any()


def test_switching_back_to_the_envelope_renders_exactly_as_before(empty_scene, tmp_path):
    obj, scene = volume_scene(tmp_path)
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.7)], opacity=0.3)
    before, _ = helpers.render_frame()
    shape = entry_of(obj).grid.shape
    add_label(obj, sphere_mask(shape, (4, 4, 4), 4.0), "Corner")
    with_label_unused, _ = helpers.render_frame()          # a label alone changes nothing
    obj.data.mida.region_source = 'LABELS'
    as_labels, _ = helpers.render_frame()
    obj.data.mida.region_source = 'ENVELOPE'
    after, _ = helpers.render_frame()
    assert np.abs(as_labels - before).max() > 0.1          # the labels really were the region
    assert np.array_equal(with_label_unused, before) and np.array_equal(after, before)


def test_only_shown_labels_make_the_region(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import frame, snapshot
    obj, scene, mask = label_scene(tmp_path)
    shape = mask.shape
    other = sphere_mask(shape, (4, 4, 4), 4.0)
    hidden = add_label(obj, other, "Corner", show=False)
    only_sphere, _ = helpers.render_frame()
    assert_close(only_sphere, reference_with_labels(obj, scene, mask), tol=TOL)
    hidden.show = True
    both, _ = helpers.render_frame()
    assert_close(both, reference_with_labels(obj, scene, mask | other), tol=TOL)
    assert np.abs(both - only_sphere).max() > 0.1
    for label in obj.data.mida.labels:
        label.show = False
    none_shown, _ = helpers.render_frame()
    assert_close(none_shown, reference_with_labels(obj, scene, None), tol=TOL)
    # no label shown: the plain variant, no label texture
    vol = frame.resolve(snapshot.take(bpy.context.evaluated_depsgraph_get()), lambda *a: None, with_gpu=False)[0]
    assert vol.labels is None and "WITH_LABELS" not in frame.march_defines(vol, None)


def test_an_unreadable_label_is_reported_and_drawn_without(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import snapshot, frame
    obj, scene, mask = label_scene(tmp_path)
    obj.data.mida.labels[0].filepath = str(tmp_path / "gone.vdb")
    bpy.context.view_layer.update()
    errors = []
    resolved = frame.resolve(snapshot.take(bpy.context.evaluated_depsgraph_get()),
                             lambda name, message: errors.append((name, message)), with_gpu=False)
    assert len(resolved) == 1 and resolved[0].labels is None
    assert len(errors) == 1 and errors[0][0] == obj.name and "gone.vdb" in errors[0][1]
    gpu, _ = helpers.render_frame()                        # renders (and reports), nothing inside
    assert_close(gpu, reference_with_labels(obj, scene, None), tol=TOL)


def test_a_label_mask_the_gpu_refuses_is_reported_and_drawn_without(empty_scene, tmp_path, monkeypatch):
    from mida_paint.engine import status, volume_cache
    obj, scene, mask = label_scene(tmp_path)

    def refuse(region):
        raise Exception("gpu.texture.new(...) failed with 'unknown error. See console'")
    monkeypatch.setattr(volume_cache, "label_textures", refuse)
    gpu, _ = helpers.render_frame()
    assert "could not take the labels' mask" in status.error_for(obj.name)
    assert_close(gpu, reference_with_labels(obj, scene, None), tol=TOL)


def test_labels_and_envelope_are_one_or_the_other():
    from mida_paint import gpu_shaders
    assert "WITH_LABELS" in gpu_shaders.raymarch_defines(with_labels=True)
    with pytest.raises(ValueError):
        gpu_shaders.raymarch_defines(with_envelope=True, with_labels=True)


def test_the_inside_passes_hold_the_labels(empty_scene, tmp_path):
    """Render passes with labels as the region: Inside Only is the labels under the inside style
    alone (the reference with the outside hidden), Outside Only the rest, Envelope empty."""
    import test_passes
    obj, scene, mask = label_scene(tmp_path)
    test_passes.enable_passes(scene)
    _, extra = test_passes.render_with_passes()
    settings = obj.data.mida
    settings.outside.mode = "hidden"
    inside_ref = reference_with_labels(obj, scene, mask)
    settings.outside.mode, settings.inside.mode = "mida", "hidden"
    outside_ref = reference_with_labels(obj, scene, mask)
    assert inside_ref[..., 3].max() > 0.3 and outside_ref[..., 3].max() > 0.3
    assert_close(extra["Inside Only"], inside_ref, tol=TOL)
    assert_close(extra["Inside Mask"][..., 0], inside_ref[..., 3], tol=TOL)
    assert_close(extra["Outside Only"], outside_ref, tol=TOL)
    assert not extra["Envelope"].any()
