"""Slice planes (MPR): the geometry and 2D images (volume/slicing.py) against direct numpy indexing, the
twin (reference/slices.py, reference/mida.py's events) against the scan's trilinear samples and closed
forms, and the GPU's frames against the twin: depth order with the volume, opacity, the cut, keyframes."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random

from mida_paint.reference import mida, slices as twin
from mida_paint.reference.style import RegionStyle
from mida_paint.volume import slicing

W, H = 56, 44
SHAPE = (24, 20, 16)
VOXEL = 0.08


# ---------------------------------------------------------------- geometry and images (bpy-free)

def test_orthogonal_slices_follow_the_patient_axes_and_cover_the_box():
    rotation = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    rotation[:2, :2] = ((c, -s), (s, c))            # the volume turned about Z
    object_to_world = rotation @ np.diag([0.001, 0.001, 0.001, 1.0])
    index_to_world = object_to_world @ np.diag([2.0, 2.0, 3.0, 1.0])
    shape = (30, 20, 10)
    centre = (index_to_world @ np.array([14.5, 9.5, 4.5, 1.0]))[:3]
    point = centre + np.array([0.002, -0.001, 0.004])
    found = {name: (m, half) for name, m, half in slicing.orthogonal_slices(object_to_world, index_to_world,
                                                                              shape, point)}
    left, posterior, superior = rotation[:3, 0], rotation[:3, 1], rotation[:3, 2]
    for name, right, up in (("Axial", left, -posterior), ("Coronal", left, superior),
                            ("Sagittal", posterior, superior)):
        m, half = found[name]
        assert np.allclose(m[:3, 0], right) and np.allclose(m[:3, 1], up)
        assert np.allclose(m[:3, 2], np.cross(right, up))
        assert abs((point - m[:3, 3]) @ m[:3, 2]) < 1e-12          # the plane goes through the point
        # every corner of the box projects into the rectangle, and the rectangle is no larger
        corners = slicing.box_corners(index_to_world, shape) - m[:3, 3]
        x, y = corners @ m[:3, 0], corners @ m[:3, 1]
        assert np.isclose(np.abs(x).max(), half[0]) and np.isclose(np.abs(y).max(), half[1])
    # axial: the box's L and P extents (30 x 2, 20 x 2 voxels of 0.001)
    assert np.allclose(2 * np.array(found["Axial"][1]), (0.06, 0.04))


def voxel_frame(axis, index, shape, index_to_world):
    """The plane frame of the slice through voxel centres index along axis, covering the cell box:
    pixel centres of an image of the box's voxel counts fall on voxel centres."""
    others = [a for a in range(3) if a != axis]
    n = np.asarray(shape, np.float64)
    f = np.zeros((4, 4))
    f[3, 3] = 1.0
    f[others[0], 0] = n[others[0]] / 2
    f[others[1], 1] = n[others[1]] / 2
    f[axis, 2] = 1.0
    centre = (n - 1) / 2
    centre[axis] = index
    f[:3, 3] = centre
    return index_to_world @ f, (int(n[others[0]]), int(n[others[1]]))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_resampling_a_slice_through_voxel_centres_is_the_voxels(axis):
    values = smooth_random(SHAPE, 4)
    index_to_world = np.diag([VOXEL, 0.05, 0.11, 1.0])
    index_to_world[:3, 3] = (0.3, -0.2, 0.1)
    frame, size = voxel_frame(axis, 7, SHAPE, index_to_world)
    for nearest in (False, True):
        got, inside = slicing.resample(values, index_to_world, frame, size, nearest)
        assert inside.all()
        expected = np.take(values, 7, axis=axis)       # [other0, other1]; the image is [row (y), column (x)]
        assert np.allclose(got, expected.T, atol=1e-6)
    # between two voxel planes: nearest is the rounded plane, linear their mean
    frame, size = voxel_frame(axis, 7.5, SHAPE, index_to_world)
    linear, _ = slicing.resample(values, index_to_world, frame, size)
    mean = 0.5 * (np.take(values, 7, axis=axis) + np.take(values, 8, axis=axis))
    assert np.allclose(linear, mean.T, atol=1e-6)
    frame, size = voxel_frame(axis, 7.4, SHAPE, index_to_world)
    nearest, _ = slicing.resample(values, index_to_world, frame, size, nearest=True)
    assert np.array_equal(nearest, np.take(values, 7, axis=axis).T.astype(np.float64))


def test_preview_pixels_window_crosshair_and_outside():
    values = np.array([[0.0, 0.5], [1.0, 2.0]])
    inside = np.array([[True, True], [True, False]])
    pixels = slicing.preview_pixels(values, inside, 0.0, 1.0, crosshair=None)
    assert np.allclose(pixels[..., 0], [[0.0, 0.5], [1.0, slicing.OUTSIDE_GREY]])
    assert np.allclose(pixels[..., 3], 1.0)
    big = np.zeros((10, 20))
    marked = slicing.preview_pixels(big, np.ones_like(big, bool), 0.0, 1.0, crosshair=(0.05, -0.55))
    # x 0.05 -> column 10 of 20, y -0.55 -> row 2 of 10
    line = np.all(marked == np.float32(slicing.CROSSHAIR), axis=-1)
    assert line[:, 10].all() and line[2, :].all() and np.count_nonzero(line) == 10 + 20 - 1
    off = slicing.preview_pixels(big, np.ones_like(big, bool), 0.0, 1.0, crosshair=(1.5, 0.0))
    assert not np.any(np.all(off == np.float32(slicing.CROSSHAIR), axis=-1))


def test_a_rectangle_without_area_is_refused():
    with pytest.raises(slicing.SliceError):
        slicing.plane_frame(np.diag([1.0, 0.0, 1.0, 1.0]))
    frame = slicing.plane_frame(np.diag([2.0, 3.0, 0.0, 1.0]), (0.5, 0.0, 0.0), (1.0, 2.0))   # flat in z is fine
    assert np.allclose(frame[:3, :4], [[2, 0, 0, 1], [0, 6, 0, 0], [0, 0, 1, 0]])
    assert np.allclose(slicing.point_on_plane(frame, 1.0, -1.0), (3.0, -6.0, 0.0))
    assert np.allclose(slicing.plane_coordinates(frame, (3.0, -6.0, 0.25)), (1.0, -1.0, 0.25, 1.0))


# ---------------------------------------------------------------- the twin (bpy-free)

def ortho_view(eye, target, up, scale):
    """An orthographic camera's view and projection (world -> clip), from eye towards target."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    view = np.eye(4)
    view[:3, :3] = np.stack([right, true_up, back])
    view[:3, 3] = -view[:3, :3] @ eye
    near, far = 0.01, 10.0
    proj = np.diag([1.0 / scale, 1.0 / scale, -2.0 / (far - near), 1.0])
    proj[2, 3] = -(far + near) / (far - near)
    return view, proj


INVISIBLE = RegionStyle(low=2.0, high=2.0)          # an empty range: the volume draws nothing


def test_twin_draws_exactly_the_scans_trilinear_samples_on_the_plane():
    values = smooth_random(SHAPE, 5)
    index_to_world = np.diag([VOXEL] * 3 + [1.0])
    centre = (np.array(SHAPE) - 1) / 2 * VOXEL
    # an oblique slice (not through voxel centres), seen head on from above by an orthographic camera
    matrix = np.eye(4)
    matrix[:3, 3] = centre + (0.0, 0.0, 0.0313)
    frame = slicing.plane_frame(matrix, (0, 0, 0), (0.7, 0.6))
    view, proj = ortho_view(centre + (0.0, 0.0, 3.0), centre, (0, 1, 0), 1.0)
    rgba, depth = mida.render_volume(values, index_to_world, INVISIBLE, (0.0, 1.0), view, proj, (W, H),
                                     slices=[twin.SliceInput(frame, 0.2, 0.8)])
    origin, direction, _, _, _ = mida.pixel_rays(np.linalg.inv(proj @ view), (W, H), (0, 0, W, H))
    t = (frame[2, 3] - origin[..., 2]) / direction[..., 2]
    p = (origin + t[..., None] * direction) / VOXEL
    on = np.all(np.abs((p * VOXEL - frame[:3, 3])[..., :2]) <= (0.7, 0.6), axis=-1)
    inside = on & np.all((p >= -0.5) & (p <= np.array(SHAPE) - 0.5), axis=-1)
    expected = np.clip((mida.trilinear(values.astype(np.float64), p) - 0.2) / 0.6, 0, 1)
    assert 0.2 < inside.mean() < 0.8
    assert np.allclose(rgba[..., 0][inside], expected[inside], atol=1e-9)
    assert np.allclose(rgba[..., 3][inside], 1.0) and np.all(rgba[..., 3][~inside] == 0.0)
    assert np.allclose(depth[inside], 3.0 - 0.0313)


def slab_volume(seed):
    """A volume whose voxels at z index 6 to 9 are 0 (invisible to the styles below): zeroing either side
    of the plane z = 7.5 then changes no sample of the other side, so the twin's frame with a slice there
    splits exactly into the volume in front, the slice, the volume behind."""
    values = smooth_random(SHAPE, seed)
    values[:, :, 6:10] = 0.0
    front, back = values.copy(), values.copy()
    front[:, :, :8] = 0.0
    back[:, :, 8:] = 0.0
    return values, front, back


def head_on(index_to_world, below=False):
    centre = (np.array(SHAPE) - 1) / 2 * VOXEL
    view, proj = ortho_view(centre + (0.0, 0.0, -3.0 if below else 3.0), centre, (0, 1, 0), 1.0)
    matrix = np.eye(4)
    matrix[:3, 3] = centre                     # the plane z index 7.5
    return view, proj, matrix


DVR = RegionStyle(mode='dvr', low=0.3, high=0.9, base_color=(1.0, 0.4, 0.2), opacity=0.3)


def test_twin_slice_opacity_and_depth_order_with_the_volume():
    values, front, back = slab_volume(6)
    index_to_world = np.diag([VOXEL] * 3 + [1.0])
    view, proj, matrix = head_on(index_to_world)
    frame = slicing.plane_frame(matrix, (0, 0, 0), (2.0, 2.0))
    args = (index_to_world, DVR, (0.0, 1.0), view, proj, (W, H))
    in_front, _ = mida.render_volume(front, *args)
    behind, _ = mida.render_volume(back, *args)
    hit = mida.render_volume(values, *args, slices=[twin.SliceInput(frame, -1.0, 1.0)])[0][..., 3] > 0
    assert 0.3 < hit.mean() < 1.0 and in_front[..., 3].max() > 0.2 and behind[..., 3].max() > 0.2
    for opacity in (0.5, 1.0):
        rgba, _ = mida.render_volume(values, *args, slices=[twin.SliceInput(frame, -1.0, 1.0, opacity=opacity)])
        # the slice's value is 0 there: grey 0.5 through the window [-1, 1]
        slice_rgba = np.where(hit[..., None], np.array([0.5 * opacity] * 3 + [opacity]), 0.0)
        expected = mida.over(mida.over(in_front, slice_rgba), behind if opacity < 1 else np.where(
            hit[..., None], 0.0, behind))
        # (rays that the volume in front made opaque enough stop there: within 1 / 1024)
        assert np.abs(rgba - expected).max() < 1.0 / 1024


def test_twin_cut_removes_the_camera_side_of_the_plane():
    values, front, back = slab_volume(7)
    index_to_world = np.diag([VOXEL] * 3 + [1.0])
    for below, kept in ((False, back), (True, front)):
        view, proj, matrix = head_on(index_to_world, below)
        small = slicing.plane_frame(matrix, (0, 0, 0), (0.2, 0.2))      # a small rectangle: the cut is its plane
        cut = twin.SliceInput(small, 0.0, 1.0, opacity=0.0, cut=True)
        args = (index_to_world, DVR, (0.0, 1.0), view, proj, (W, H))
        rgba, _ = mida.render_volume(values, *args, slices=[cut])
        expected, _ = mida.render_volume(kept, *args)
        assert np.abs(rgba - expected).max() < 1e-9 and expected[..., 3].max() > 0.1


# ---------------------------------------------------------------- the engine against the twin

def scene_with_volume(tmp_path, **style):
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random(SHAPE, 30), voxel_size=(VOXEL,) * 3)
    style = {"base_color": (0.9, 0.8, 0.7), "opacity": 0.4, **style}
    obj = helpers.add_volume(path, low=0.3, high=0.9, **style)
    obj.location = -(np.array(SHAPE) - 1) / 2 * VOXEL
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.0, -1.7, 1.3))
    bpy.context.view_layer.update()
    return obj, scene


def slice_inputs(obj):
    """The twin's SliceInputs of a volume's shown slices, from the objects' own transforms and meshes."""
    import bpy
    from mida_paint import modes
    depsgraph = bpy.context.evaluated_depsgraph_get()
    settings = obj.data.mida
    found = []
    for entry in settings.slices:
        if not entry.show:
            continue
        target = entry.object.evaluated_get(depsgraph)
        co = np.array([v.co[:] for v in target.data.vertices])
        lo, hi = co.min(0), co.max(0)
        frame = slicing.plane_frame(np.array(target.matrix_world), (lo + hi) / 2, (hi - lo)[:2] / 2)
        low, high, ramp = entry.level - entry.window / 2, entry.level + entry.window / 2, None
        if entry.source != 'GREY':
            row = 0 if entry.source == 'OUTSIDE' else 1
            style = (settings.outside, settings.inside)[row].to_style()
            ramp = modes.lut_rows(settings.outside.to_style(), settings.inside.to_style())[row].astype(np.float64)
            low, high = style.low, style.high
        found.append(twin.SliceInput(frame, low, high, entry.opacity, entry.interpolation == 'NEAREST', entry.cut,
                                     ramp))
    return found


def reference(obj, scene, cutters=()):
    import bpy
    from mida_paint.engine import snapshot, volume_cache, render_engine
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    entry = volume_cache.get(snapshot.volume_file(obj.data))
    settings = obj.evaluated_get(depsgraph).data.mida
    return mida.render_volume(entry.grid.values, np.array(obj.matrix_world) @ entry.grid.index_to_object,
                              settings.outside.to_style(), (entry.grid.value_min, entry.grid.value_max), view, proj,
                              full, rect, inside=settings.inside.to_style(), slices=slice_inputs(obj),
                              cutters=cutters)


def compare(gpu, ref, tol=3 / 255):
    """99.5% of the pixels within tol: rays that graze a rectangle's or the box's edges may disagree (float32
    against float64) on whether they meet it."""
    err = np.abs(gpu - ref).max(axis=-1)
    assert np.quantile(err, 0.995) < tol, np.quantile(err, 0.995)


def add_orthogonal(obj, scene, point=(0.0, 0.0, 0.0)):
    import bpy
    from mida_paint.operators import slice_ops
    scene.cursor.location = point
    made, warning = slice_ops.add_orthogonal_slices(bpy.context, obj)
    bpy.context.view_layer.update()
    return made, warning


def test_orthogonal_slices_are_added_through_the_cursor_with_the_histograms_window(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import snapshot, volume_cache
    obj, scene = scene_with_volume(tmp_path)
    made, warning = add_orthogonal(obj, scene, (0.1, -0.05, 0.2))
    assert warning is None and [s.name for s in made] == ["Axial", "Coronal", "Sagittal"]
    entry = volume_cache.get(snapshot.volume_file(obj.data))
    low, high = entry.default_range
    for s in made:
        assert np.isclose(s.level, (low + high) / 2) and np.isclose(s.window, high - low)
        assert s.object.parent == obj and s.object.display_type == 'WIRE'
    normals = {s.name: np.array(s.object.matrix_world)[:3, 2] for s in made}
    assert np.allclose(normals["Axial"], (0, 0, -1), atol=1e-6) and np.allclose(normals["Coronal"], (0, -1, 0),
                                                                                atol=1e-6)
    assert np.allclose(normals["Sagittal"], (1, 0, 0), atol=1e-6)
    assert np.isclose(np.array(made[0].object.matrix_world)[2, 3], 0.2)       # through the cursor
    # the planes place the slices; they are not drawn as meshes
    snap = snapshot.take(bpy.context.evaluated_depsgraph_get())
    assert len(snap.volumes[0].slices) == 3 and snap.meshes == []
    # a cursor outside the volume: through its centre, said so
    _, warning = add_orthogonal(obj, scene, (5.0, 0.0, 0.0))
    assert "outside" in warning


@pytest.mark.parametrize("name", ["Axial", "Coronal", "Sagittal"])
def test_gpu_slice_matches_the_twin(empty_scene, tmp_path, name):
    obj, scene = scene_with_volume(tmp_path)
    made, _ = add_orthogonal(obj, scene, (0.03, -0.02, 0.05))
    for s in made:
        s.show = s.name == name
    obj.data.mida.slices[1].interpolation = 'NEAREST'        # the coronal one shows the voxels
    gpu, depth = helpers.render_frame()
    ref, ref_depth = reference(obj, scene)
    compare(gpu, ref)
    alone = obj.data.mida
    alone.outside.range_low = alone.outside.range_high = alone.inside.range_low = alone.inside.range_high = 5.0
    bare, _ = helpers.render_frame()           # the volume invisible: the slice alone, opaque where it is
    assert 0.1 < (bare[..., 3] > 0.5).mean() < 0.9
    assert np.abs(gpu - bare)[bare[..., 3] > 0.5].max() > 0.05     # the volume in front of the slice shows
    compare(bare, reference(obj, scene)[0])


def test_gpu_half_transparent_ramp_slice_and_a_cut(empty_scene, tmp_path):
    obj, scene = scene_with_volume(tmp_path, mode='dvr')
    made, _ = add_orthogonal(obj, scene, (0.0, 0.0, 0.1))
    axial = made[0]
    made[1].show = made[2].show = False
    axial.opacity, axial.source = 0.5, 'OUTSIDE'
    gpu, _ = helpers.render_frame()
    compare(gpu, reference(obj, scene)[0])
    axial.cut = True
    cut, _ = helpers.render_frame()
    compare(cut, reference(obj, scene)[0])
    assert np.abs(cut - gpu).max() > 0.1       # the volume above the plane is gone


def test_a_cutting_slice_cuts_away_a_cutters_cap_on_its_camera_side(empty_scene, tmp_path):
    """A sphere's hole above the axial slice, capped grey over every value: the slice cuts the volume
    above it away, the cap with it (the frame is the one without the cutter), as the twin says."""
    from test_cutters import add_cutter, frame_cutters
    obj, scene = scene_with_volume(tmp_path, opacity=0.1)
    made, _ = add_orthogonal(obj, scene, (0.0, 0.0, 0.1))
    axial = made[0]
    made[1].show = made[2].show = False
    axial.opacity = 0.0         # the slice draws nothing: only its cut counts
    _, sphere = add_cutter(obj, 'SPHERE', 0.3, location=(0.0, 0.0, 0.42), cap='GREY')
    sphere.cap_level, sphere.cap_window = 0.3, 0.6          # from 0: the cap shows wherever the ray meets it
    uncut, _ = helpers.render_frame()
    sphere.enabled = False
    no_cutter, _ = helpers.render_frame()
    assert np.mean(np.abs(uncut - no_cutter).max(-1) > 0.2) > 0.05, "the cap should show without the slice's cut"
    axial.cut = True
    cut_no_cutter, _ = helpers.render_frame()
    sphere.enabled = True
    cut, _ = helpers.render_frame()
    compare(cut, reference(obj, scene, frame_cutters(obj))[0])
    compare(cut, cut_no_cutter)


@pytest.mark.parametrize("with_cutter", [False, True], ids=["slice", "slice_and_cutter"])
def test_a_cutting_slice_cuts_away_the_envelopes_surface_on_its_camera_side(empty_scene, tmp_path, with_cutter):
    """The envelope's ball above the axial slice, its surface drawn: the slice cuts the volume above it
    away, the surface with it (the frame is the one without the envelope), as the twin says; the same
    with a cutter elsewhere in the scene (the march's other variant)."""
    from test_cutters import add_cutter, frame_cutters
    obj, scene = scene_with_volume(tmp_path, opacity=0.15)
    made, _ = add_orthogonal(obj, scene, (0.0, 0.0, 0.1))
    axial = made[0]
    made[1].show = made[2].show = False
    axial.opacity = 0.0
    if with_cutter:
        add_cutter(obj, 'SPHERE', 0.15, location=(0.5, 0.5, -0.4))
    plain, _ = helpers.render_frame()
    helpers.add_envelope(obj, [((0.0, 0.0, 0.38), 0.25)], opacity=0.8)
    obj.data.mida.envelope_color = obj.data.mida.inside.base_color = (0.1, 0.4, 1.0)
    with_surface, _ = helpers.render_frame()
    assert np.mean(np.abs(with_surface - plain).max(-1) > 0.2) > 0.01, "the surface should show without the cut"
    axial.cut = True
    cut, _ = helpers.render_frame()
    extra = {"cutters": frame_cutters(obj)} if with_cutter else {}
    ref, _ = helpers.reference_frame(obj, scene, slices=slice_inputs(obj), **extra)
    compare(cut, ref)
    obj.data.mida.envelope_opacity = 0.0
    obj.data.mida.inside.base_color = obj.data.mida.outside.base_color
    cut_plain, _ = helpers.render_frame()
    compare(cut, cut_plain)


def test_gpu_slice_moves_with_its_keyframes(empty_scene, tmp_path):
    import bpy
    obj, scene = scene_with_volume(tmp_path)
    made, _ = add_orthogonal(obj, scene)
    made[0].show = made[1].show = False
    sagittal = made[2].object
    sagittal.keyframe_insert("location", frame=1)
    sagittal.location.x += 0.5
    sagittal.keyframe_insert("location", frame=11)
    frames = []
    for number in (1, 11):
        scene.frame_set(number)
        bpy.context.view_layer.update()
        gpu, _ = helpers.render_frame()
        compare(gpu, reference(obj, scene)[0])
        frames.append(gpu)
    assert np.abs(frames[0] - frames[1]).max() > 0.2


def test_a_hidden_slice_leaves_the_frame_bit_identical(empty_scene, tmp_path):
    obj, scene = scene_with_volume(tmp_path)
    plain, plain_depth = helpers.render_frame()
    made, _ = add_orthogonal(obj, scene)
    for s in made:
        s.show = False
    hidden, hidden_depth = helpers.render_frame()
    assert np.array_equal(plain, hidden) and np.array_equal(plain_depth, hidden_depth)


def test_set_cursor_and_image_of_a_slice(empty_scene, tmp_path):
    import bpy
    from mida_paint.operators import slice_ops
    obj, scene = scene_with_volume(tmp_path)
    made, _ = add_orthogonal(obj, scene, (0.0, 0.0, 0.0))
    point = slice_ops.set_cursor_on_slice(bpy.context, obj, 0, 0.5, -0.25)
    frame = slicing.plane_frame(np.array(made[0].object.matrix_world), (0, 0, 0),
                                np.ptp([v.co[:] for v in made[0].object.data.vertices], axis=0)[:2] / 2)
    assert np.allclose(scene.cursor.location, frame[:3] @ (0.5, -0.25, 0.0, 1.0))
    assert np.allclose(point, scene.cursor.location)
    assert slice_ops.set_cursor_on_slice(bpy.context, obj, 0, 1.5, 0.0) is None
    image = slice_ops.show_in_image(obj, 0, point)
    assert slice_ops.image_slice(image) == (obj, 0)
    pixels = np.array(image.pixels[:]).reshape(image.size[1], image.size[0], 4)
    crosshair = np.all(np.isclose(pixels, slicing.CROSSHAIR), axis=-1)
    # the crosshair's column and row at (0.5, -0.25) of the rectangle
    assert crosshair[:, int(0.75 * image.size[0])].all() and crosshair[int(0.375 * image.size[1])].all()


class Layout:
    """Records what the Slices panel's images put on a panel."""

    def __init__(self, log):
        self.log = log

    def column(self, **kw):
        return Layout(self.log)

    grid_flow = column

    def label(self, text="", **kw):
        self.log.append(("label", text))

    def template_icon(self, icon_value=0, scale=1.0):
        self.log.append(("icon", icon_value))


def test_the_panel_shows_each_slice_and_the_value_under_the_cursor(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import snapshot, volume_cache
    from mida_paint.operators import slice_ops
    from mida_paint.ui import histogram_images, slices_panel
    obj, scene = scene_with_volume(tmp_path)
    made, _ = add_orthogonal(obj, scene, (0.05, 0.02, -0.03))
    made[2].show = False
    volume_cache.clear()
    log = []
    slices_panel.draw_images(Layout(log), bpy.context, obj)       # not loaded: a note, nothing loaded
    assert [e[0] for e in log] == ["label"] and "once the volume is drawn" in log[0][1]
    entry = volume_cache.get(snapshot.volume_file(obj.data))
    log = []
    slices_panel.draw_images(Layout(log), bpy.context, obj)
    index = (np.linalg.inv(np.array(obj.matrix_world) @ entry.grid.index_to_object) @ (0.05, 0.02, -0.03, 1.0))[:3]
    value = float(mida.trilinear(entry.grid.values.astype(np.float64), index))
    assert log[0] == ("label", f"3D cursor: {value:.6g}")
    assert [e for e in log if e[0] == "label"][1:] == [("label", "Axial"), ("label", "Coronal")]
    assert len([e for e in log if e[0] == "icon"]) == 2
    preview = histogram_images._previews[f"{obj.name_full}|slice0"]
    expected, _ = slice_ops.slice_image(obj, 0, slicing.PREVIEW_SIZE, np.array(scene.cursor.location))
    assert tuple(preview.image_size) == (expected.shape[1], expected.shape[0])
    pixels = np.empty(expected.size, np.float32)
    preview.image_pixels_float.foreach_get(pixels)
    np.testing.assert_allclose(pixels.reshape(expected.shape), expected, atol=0.6 / 255)   # 8 bits a channel
