"""The label operators through execute(): grow, keep (save and reopen), extract, remove, and
bad input that must leave the scene and the folder as they were."""

import math
import os

import numpy as np
import pytest

import helpers
from test_segmentation import CENTRES, R, SHAPE, rotated_anisotropic, sphere_volume, two_spheres

SPACING = 0.5            # mm per voxel of the two-sphere volume


@pytest.fixture
def spheres(empty_scene, tmp_path):
    import bpy
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))          # so paths can be relative
    path = helpers.write_vdb(tmp_path / "spheres.vdb", two_spheres(), voxel_size=(SPACING,) * 3)
    obj = helpers.add_volume(path, low=50.0, high=150.0)
    obj.data.filepath = "//spheres.vdb"
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    return obj


def enclosing(radius):
    """The element radius of a ball whose envelope surface has this radius."""
    from mida_paint.envelope import field
    return field.element_radius(radius, field.DEFAULT_THRESHOLD, field.DEFAULT_STIFFNESS)


def world(obj, index):
    """World location of a voxel of the file written with SPACING (not of the dense grid, which
    starts at the leaf box)."""
    m = np.array(obj.matrix_world) @ np.diag([SPACING, SPACING, SPACING, 1.0])
    return tuple(m[:3, :3] @ np.asarray(index, float) + m[:3, 3])


def scene_state(folder):
    import bpy
    return (sorted(o.name for o in bpy.data.objects), sorted(m.name for m in bpy.data.meshes),
            sorted(m.name for m in bpy.data.materials),
            [len(v.mida.labels) for v in bpy.data.volumes], sorted(os.listdir(folder)))


def test_grow_keeps_a_label_that_survives_save_and_reopen(spheres, tmp_path):
    import bpy
    from mida_paint.operators import label_ops
    from mida_paint.engine import volume_cache
    helpers.add_envelope(spheres, [(world(spheres, CENTRES[0]), enclosing((R + 1.5) * SPACING))])
    assert bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0]), label_name="Left",
                                   color=(1.0, 0.2, 0.1)) == {'FINISHED'}
    assert bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0]), use_envelope=False, label_name="Both",
                                   connectivity='26') == {'FINISHED'}
    labels = spheres.data.mida.labels
    assert [l.name for l in labels] == ["Left", "Both"] and spheres.data.mida.active_label == 1
    assert labels[0].voxel_count == pytest.approx(sphere_volume(R), rel=0.02)
    assert labels[1].voxel_count == pytest.approx(2 * sphere_volume(R), rel=0.02)
    assert labels[0].filepath == "//spheres_label_Left.vdb"
    assert os.path.isfile(tmp_path / "spheres_label_Left.vdb")
    assert (labels[0].range_low, labels[0].range_high) == (50.0, 150.0)
    assert 'UNDO' in bpy.types.MIDA_OT_grow_label.bl_options
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.read_homefile(use_empty=True)
    volume_cache.clear()
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "scene.blend"))
    obj = bpy.data.objects["Volume"]
    labels = obj.data.mida.labels
    assert [l.name for l in labels] == ["Left", "Both"]
    assert tuple(labels[0].color) == pytest.approx((1.0, 0.2, 0.1))
    entry, _ = label_ops.volume_data(obj)
    masks = [label_ops.label_mask(obj, l, entry) for l in labels]
    assert [int(m.sum()) for m in masks] == [l.voxel_count for l in labels]
    assert masks[0][tuple(int(c) for c in CENTRES[0])] and not masks[0][tuple(int(c) for c in CENTRES[1])]


def test_extracted_mesh_lies_over_an_anisotropic_rotated_volume(empty_scene, tmp_path):
    import bpy
    from mathutils import Matrix
    from mida_paint.segmentation import surface
    from test_segmentation import ball_in_world
    shape = (34, 26, 22)
    m = rotated_anisotropic()
    radius = 10.0
    values, centre_object = ball_in_world(shape, m, np.array([16.0, 12.5, 10.5]), radius)
    # the file's transform: spacing only (write_dense); the rotation and offset go to the object
    path = helpers.write_vdb(tmp_path / "ball.vdb", values, voxel_size=(0.8, 1.1, 1.4))
    obj = helpers.add_volume(path, low=50.0, high=150.0)
    rest = np.eye(4)
    rest[:3, :3] = m[:3, :3] @ np.diag([1 / 0.8, 1 / 1.1, 1 / 1.4])
    rest[:3, 3] = m[:3, 3]
    obj.matrix_world = Matrix(np.diag([2.0, 2.0, 2.0, 1.0]) @ rest)            # and a scale on top
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    centre_world = 2.0 * centre_object
    assert bpy.ops.mida.grow_label(location=tuple(centre_world), label_name="Ball") == {'FINISHED'}
    assert bpy.ops.mida.extract_mesh() == {'FINISHED'}
    mesh_obj = next(o for o in bpy.data.objects if o.type == 'MESH')
    mesh = mesh_obj.data
    n = len(mesh.vertices)
    co = np.zeros(n * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    mw = np.array(mesh_obj.matrix_world)
    verts = co.reshape(n, 3) @ mw[:3, :3].T + mw[:3, 3]
    tris = np.array([p.vertices[:] for p in mesh.polygons])
    world_radius = 2.0 * radius
    assert surface.area(verts, tris) == pytest.approx(4 * math.pi * world_radius ** 2, rel=0.02)
    assert surface.enclosed_volume(verts, tris) == pytest.approx(sphere_volume(world_radius), rel=0.02)
    assert np.abs(np.linalg.norm(verts - centre_world, axis=1) - world_radius).max() < 0.6
    material = mesh.materials[0]
    assert tuple(material.diffuse_color)[:3] == pytest.approx(tuple(obj.data.mida.labels[0].color))
    # decimation to a target face count and smoothing
    assert bpy.ops.mida.extract_mesh(target_faces=500, smooth_iterations=5) == {'FINISHED'}
    small = [o for o in bpy.data.objects if o.type == 'MESH' and o != mesh_obj][0]
    assert 400 <= len(small.data.polygons) <= 600 and small.data.materials[0] == small.data.materials[0]


def test_extract_the_inside_region(spheres):
    import bpy
    helpers.add_envelope(spheres, [(world(spheres, CENTRES[1]), enclosing((R + 1.5) * SPACING))])
    assert bpy.ops.mida.extract_mesh(source='INSIDE') == {'FINISHED'}
    mesh_obj = next(o for o in bpy.data.objects if o.type == 'MESH')
    co = np.array([mesh_obj.matrix_world @ v.co for v in mesh_obj.data.vertices])
    assert co.mean(axis=0) == pytest.approx(world(spheres, CENTRES[1]), abs=0.3)


def test_remove_label(spheres, tmp_path):
    import bpy
    bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0]), label_name="A")
    bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0]), label_name="B", connectivity='26')
    assert bpy.ops.mida.remove_label(label_index=0, delete_file=True) == {'FINISHED'}
    assert [l.name for l in spheres.data.mida.labels] == ["B"]
    assert not os.path.exists(tmp_path / "spheres_label_A.vdb") and os.path.exists(tmp_path / "spheres_label_B.vdb")
    assert bpy.ops.mida.remove_label() == {'FINISHED'} and len(spheres.data.mida.labels) == 0
    with pytest.raises(RuntimeError, match="no such label"):
        bpy.ops.mida.remove_label()


def test_bad_input_leaves_scene_and_folder_unchanged(spheres, tmp_path):
    import bpy
    from mida_paint.operators import label_ops
    from mida_paint.segmentation import grow
    helpers.add_envelope(spheres, [(world(spheres, CENTRES[0]), enclosing((R + 1.5) * SPACING))])
    before = scene_state(tmp_path)
    cases = [
        (dict(location=world(spheres, (2, 20, 20))), "outside the range"),
        (dict(location=world(spheres, CENTRES[1])), "outside the envelope"),
        (dict(location=(100.0, 0.0, 0.0)), "outside the volume"),
        (dict(location=world(spheres, CENTRES[0]), use_style_range=False, range_low=5.0, range_high=1.0),
         "is empty"),
    ]
    for kwargs, message in cases:
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.mida.grow_label(**kwargs)
        assert scene_state(tmp_path) == before
    # an empty region to extract: the inside style sees nothing
    spheres.data.mida.inside.range_low, spheres.data.mida.inside.range_high = 500.0, 600.0
    with pytest.raises(RuntimeError, match="empty"):
        bpy.ops.mida.extract_mesh(source='INSIDE')
    with pytest.raises(RuntimeError, match="no such label"):
        bpy.ops.mida.extract_mesh(source='LABEL', label_index=3)
    assert scene_state(tmp_path) == before
    # a label whose mask file went missing
    assert bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0]), label_name="Gone", use_style_range=False,
                                   range_low=50.0, range_high=150.0) == {"FINISHED"}
    os.remove(tmp_path / "spheres_label_Gone.vdb")
    before = scene_state(tmp_path)
    with pytest.raises(RuntimeError, match="label 'Gone': volume file not found"):
        bpy.ops.mida.extract_mesh()
    assert scene_state(tmp_path) == before
    # a cancelled grow: the same path as the modal's thread, stopped by its progress callback
    run, entry = label_ops.prepare_grow(spheres, world(spheres, CENTRES[0]), 50.0, 150.0)

    def cancel(fraction):
        if fraction > 0.0:
            raise grow.Cancelled()
    with pytest.raises(grow.Cancelled):
        run(cancel)
    assert scene_state(tmp_path) == before
    # the modal's job: a thread, cancelled before its first step (Esc), then one that completes
    import threading
    escape_pressed = threading.Event()
    job = label_ops.GrowJob(lambda progress: (escape_pressed.wait(5), run(progress))[1])
    job.cancel()
    escape_pressed.set()
    assert job.wait(10) and isinstance(job.error, grow.Cancelled) and job.result is None
    assert scene_state(tmp_path) == before
    done = label_ops.GrowJob(run)
    assert done.wait(10) and done.error is None and done.result.count == pytest.approx(sphere_volume(R), rel=0.02)
    assert done.fraction == 1.0


def test_a_huge_volume_is_refused_before_loading(empty_scene, tmp_path):
    import bpy
    openvdb = helpers.openvdb()
    grid = openvdb.FloatGrid(0.0)
    grid.name = "density"
    accessor = grid.getAccessor()
    accessor.setValueOn((0, 0, 0), 1.0)
    accessor.setValueOn((1023, 1023, 1023), 1.0)          # a sparse file of 1024^3 voxels
    openvdb.write(str(tmp_path / "huge.vdb"), grids=[grid])
    obj = helpers.add_volume(tmp_path / "huge.vdb", low=0.5, high=2.0)
    bpy.context.view_layer.objects.active = obj
    before = scene_state(tmp_path)
    with pytest.raises(RuntimeError, match="1024 x 1024 x 1024"):
        bpy.ops.mida.grow_label(location=(0.0, 0.0, 0.0))
    with pytest.raises(RuntimeError, match="1024 x 1024 x 1024"):
        bpy.ops.mida.extract_mesh(source='INSIDE')
    assert scene_state(tmp_path) == before



def test_a_seed_picked_on_the_visible_surface_grows_the_structure(spheres):
    """What the eyedropper does with a click: the Envelope Brush's surface pick, then the grow
    (INVOKE_DEFAULT without a window runs execute())."""
    import bpy
    from mida_paint.operators import label_ops
    from mida_paint.paint import pick
    entry, index_to_world = label_ops.volume_data(spheres)
    target = np.array(world(spheres, CENTRES[1]))
    origin = target + (0.0, 0.0, 30.0)
    hit = pick.first_visible(spheres, entry.grid.values, index_to_world, origin, np.array([0.0, 0.0, -1.0]), 60.0)
    assert hit is not None and hit[2] == pytest.approx(target[2] + R * SPACING, abs=SPACING)
    assert bpy.ops.mida.grow_label('INVOKE_DEFAULT', location=tuple(hit)) == {'FINISHED'}
    assert spheres.data.mida.labels[0].voxel_count == pytest.approx(2 * sphere_volume(R), rel=0.02)
    assert bpy.types.MIDA_PT_labels.poll(bpy.context)


def test_the_mesh_exports_with_blenders_stl_exporter(spheres, tmp_path):
    """README's export step: Blender's STL exporter, selection only, scaled to millimetres."""
    import bpy
    bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0]), label_name="A")
    bpy.ops.mida.extract_mesh()
    mesh_obj = next(o for o in bpy.data.objects if o.type == 'MESH')
    for o in bpy.data.objects:
        o.select_set(o == mesh_obj)
    out = tmp_path / "a.stl"
    assert bpy.ops.wm.stl_export(filepath=str(out), export_selected_objects=True, global_scale=10.0,
                                 ascii_format=True) == {'FINISHED'}
    coords = np.array([[float(x) for x in line.split()[1:]] for line in out.read_text().splitlines()
                       if line.strip().startswith("vertex")])
    assert len(coords) == 3 * len(mesh_obj.data.polygons)
    # both touching spheres (no envelope): 4 R by 2 R by 2 R voxels of SPACING, times the export scale
    assert np.ptp(coords, axis=0) == pytest.approx(np.array([4, 2, 2]) * R * SPACING * 10.0, rel=0.03)


def top_view(target, size=30.0, pixels=64):
    """An orthographic view looking down -Z at a world point, centred on it: (view, proj, w, h)."""
    view = np.eye(4)
    view[:3, 3] = -(np.asarray(target, float) + (0.0, 0.0, 40.0))
    near, far = 0.1, 100.0
    proj = np.diag([2.0 / size, 2.0 / size, -2.0 / (far - near), 1.0])
    proj[2, 3] = -(far + near) / (far - near)
    return view, proj, pixels, pixels


def test_the_brush_grow_mode_grows_where_it_is_clicked(spheres, tmp_path):
    """The Envelope Brush's Grow Label mode, through the functions its click runs."""
    import bpy
    from mida_paint.engine import preview
    from mida_paint.paint import operators as paint_ops
    brush = bpy.context.scene.mida.brush
    brush.mode = 'GROW'
    target = world(spheres, CENTRES[1])
    view = top_view(target)
    helpers.add_envelope(spheres, [(target, enclosing((R + 1.5) * SPACING))])
    assert paint_ops.update_preview(bpy.context, spheres, (32, 32)) is None and preview.element_for(
        spheres.name) is None                                 # an eyedropper: no envelope preview
    result, message = paint_ops.grow_click(bpy.context, spheres, (32, 32), view)
    assert result == {'FINISHED'} and message == ""
    labels = spheres.data.mida.labels
    assert labels[0].voxel_count == pytest.approx(sphere_volume(R), rel=0.02)     # the envelope stops it
    brush.grow_use_envelope, brush.grow_connectivity = False, '26'
    assert paint_ops.grow_click(bpy.context, spheres, (32, 32), view)[0] == {'FINISHED'}
    assert labels[1].voxel_count == pytest.approx(2 * sphere_volume(R), rel=0.02)
    assert [l.name for l in labels] == ["Label 1", "Label 2"] and tuple(labels[0].color) != tuple(labels[1].color)
    # nothing under the cursor: a message, no label, no file
    before = scene_state(tmp_path)
    result, message = paint_ops.grow_click(bpy.context, spheres, (1, 1), view)
    assert result == {'CANCELLED'} and message == "nothing visible under the cursor"
    assert scene_state(tmp_path) == before


def test_the_brush_header_draws_the_grow_mode():
    from mida_paint.paint import tool

    class Layout:
        def __init__(self):
            self.props = []
            self.use_property_split = False

        def prop(self, data, name, **kw):
            self.props.append(name)

        def row(self, **kw):
            return self

        column = row

    brush = type("Brush", (), dict(mode='GROW'))
    for header in (True, False):
        layout = Layout()
        tool.draw_brush_settings(layout, brush, header=header)
        assert layout.props == ["mode", "grow_connectivity", "grow_use_envelope"]


def test_the_surface_pick_sees_the_labels_where_they_are_the_inside_region(spheres):
    """With Region = Labels, the pick (and so the brush's Grow Label click) classifies as the
    renderer does: the inside style inside the shown labels, the outside style elsewhere."""
    import bpy
    from mida_paint.operators import label_ops
    settings = spheres.data.mida
    settings.outside.range_low, settings.outside.range_high = 500.0, 600.0     # the outside sees nothing
    views = [top_view(world(spheres, c)) for c in CENTRES]
    assert all(label_ops.seed_in_view(spheres, (32, 32), *v) is None for v in views)
    helpers.add_envelope(spheres, [(world(spheres, CENTRES[0]), enclosing((R + 1.5) * SPACING))])
    assert bpy.ops.mida.grow_label(location=world(spheres, CENTRES[0])) == {'FINISHED'}
    found = [label_ops.seed_in_view(spheres, (32, 32), *v) is not None for v in views]
    assert found == [True, False]                      # the envelope holds sphere 0
    settings.region_source = 'LABELS'
    helpers.add_envelope(spheres, [(world(spheres, CENTRES[1]), enclosing((R + 1.5) * SPACING))])
    found = [label_ops.seed_in_view(spheres, (32, 32), *v) is not None for v in views]
    assert found == [True, False]                      # the label, not the envelope (now both spheres)
    settings.labels[0].show = False
    assert all(label_ops.seed_in_view(spheres, (32, 32), *v) is None for v in views)


def test_extract_shown_labels_makes_one_coloured_mesh_each_in_a_collection(empty_scene, tmp_path):
    """Extract Shown Labels: one mesh object per shown label of an imported map, named and coloured as
    the label, over its voxels, in a new collection; a hidden label is left out; with none shown it
    refuses, changing nothing."""
    import bpy
    from test_label_import import write_nifti_labels
    from mida_paint.operators import cli
    path = helpers.write_vdb(tmp_path / "scan.vdb", np.random.default_rng(2).random((20, 18, 14)).astype(np.float32),
                             voxel_size=(0.1, 0.1, 0.2))
    obj = cli.new_volume_scene(str(path))
    obj.rotation_euler = (0.3, 0.0, 0.5)
    bpy.context.view_layer.update()
    grid = cli.loaded_volume(obj).grid
    data = np.zeros(grid.shape, np.uint8)
    boxes = {3: (slice(2, 8), slice(3, 9), slice(2, 7)), 8: (slice(10, 16), slice(8, 14), slice(5, 11)),
             5: (slice(12, 18), slice(1, 6), slice(1, 5))}
    for value, box in boxes.items():
        data[box] = value
    seg = write_nifti_labels(tmp_path / "organs.nii.gz", data, grid.index_to_object, np.uint8)
    assert bpy.ops.mida.import_label_map(filepath=seg) == {'FINISHED'}
    labels = obj.data.mida.labels
    value_of = {lb.name: int(lb.name.split()[-1]) for lb in labels}        # named "Label <file value>"
    assert sorted(value_of.values()) == [3, 5, 8]
    hidden = next(lb for lb in labels if value_of[lb.name] == 8)
    hidden.show = False
    objects_before = set(bpy.data.objects)
    assert bpy.ops.mida.extract_labels(smooth_iterations=2) == {'FINISHED'}
    made = [o for o in bpy.data.objects if o not in objects_before]
    assert len(made) == 2 and all(o.type == 'MESH' and len(o.data.polygons) > 0 for o in made)
    collection = made[0].users_collection[0]
    assert collection.name == f"{obj.name} Labels" and set(collection.objects) == set(made)
    assert collection.name in obj.users_collection[0].children
    index_to_world = np.array(obj.matrix_world) @ grid.index_to_object
    world_to_index = np.linalg.inv(index_to_world)
    for label in labels:
        if label.name == hidden.name:
            continue
        mesh_obj = next(o for o in made if o.name.endswith(label.name))
        assert np.allclose(mesh_obj.data.materials[0].diffuse_color[:3], label.color, atol=1e-6)
        co = np.array([v.co[:] for v in mesh_obj.data.vertices])
        world = co @ np.array(mesh_obj.matrix_world)[:3, :3].T + np.array(mesh_obj.matrix_world)[:3, 3]
        ijk = world @ world_to_index[:3, :3].T + world_to_index[:3, 3]
        box = boxes[value_of[label.name]]
        lo = np.array([b.start for b in box]) - 1.0
        hi = np.array([b.stop - 1 for b in box]) + 1.0
        assert np.all(ijk >= lo - 1e-4) and np.all(ijk <= hi + 1e-4), label.name      # over its voxels
        assert np.ptp(ijk, axis=0).min() > 2.0                                         # and all of them
    objects_before, collections_before = set(bpy.data.objects), set(bpy.data.collections)
    map_file = bpy.path.abspath(labels[0].filepath)
    os.replace(map_file, map_file + ".away")          # the map's file gone: nothing made, and why
    with pytest.raises(RuntimeError, match="no mesh was made: label 'Label [35]'"):
        bpy.ops.mida.extract_labels()
    assert set(bpy.data.objects) == objects_before and set(bpy.data.collections) == collections_before
    os.replace(map_file + ".away", map_file)
    for label in labels:
        label.show = False
    with pytest.raises(RuntimeError, match="no label is shown"):
        bpy.ops.mida.extract_labels()
    assert set(bpy.data.objects) == objects_before and set(bpy.data.collections) == collections_before


def labels_colour(obj, name):
    return next(tuple(lb.color) for lb in obj.data.mida.labels if lb.name == name)


def test_the_label_import_says_how_to_see_the_labels(empty_scene, tmp_path, capfd):
    """Imported labels are not drawn in their colours until the inside region is the labels and its style
    Label Colours: the import's report says so, and says nothing of it once they are."""
    import bpy
    from test_label_import import write_nifti_labels
    from mida_paint.operators import cli
    path = helpers.write_vdb(tmp_path / "scan.vdb", np.random.default_rng(3).random((12, 10, 8)).astype(np.float32))
    obj = cli.new_volume_scene(str(path))
    grid = cli.loaded_volume(obj).grid
    data = np.zeros(grid.shape, np.uint8)
    data[2:6, 2:6, 2:6] = 4
    with pytest.raises(RuntimeError, match="the volume has no labels"):
        bpy.ops.mida.labels_in_colours()
    assert obj.data.mida.region_source != 'LABELS'          # nothing changed
    capfd.readouterr()
    assert bpy.ops.mida.import_label_map(filepath=write_nifti_labels(tmp_path / "a.nii.gz", data,
                                                                     grid.index_to_object, np.uint8)) == {'FINISHED'}
    said = "".join(capfd.readouterr())
    assert "to see them in their colours: Labels > Show Labels in Colours (it sets Labels > Inside Region: " \
           "Labels and the inside style's Mode: Label Colours" in said, said
    helpers.setup_render(48, 40)
    helpers.add_camera((30.0, -24.0, 20.0))
    obj.data.mida.outside.mode = 'hidden'       # the scan's noise out of the way: the labels alone
    before = helpers.render_frame()[0]
    assert before[..., 3].max() == 0.0
    assert bpy.ops.mida.labels_in_colours() == {'FINISHED'}         # the one click it names
    settings = obj.data.mida
    assert (settings.region_source, settings.inside.mode, settings.inside.shade) == ('LABELS', 'labels', True)
    after = helpers.render_frame()[0]
    colour = np.array(labels_colour(obj, "Label 4"))
    lit = after[..., 3] > 0.99
    assert lit.mean() > 0.01
    # the label's own hue where it is drawn, shaded (darker or lighter, the same direction in colour)
    drawn = after[lit][:, :3]
    cosines = drawn @ colour / np.maximum(np.linalg.norm(drawn, axis=1) * np.linalg.norm(colour), 1e-9)
    assert np.median(cosines) > 0.97, np.median(cosines)
    data[7:10, 6:9, 4:7] = 9
    assert bpy.ops.mida.import_label_map(filepath=write_nifti_labels(tmp_path / "b.nii.gz", data,
                                                                     grid.index_to_object, np.uint8)) == {'FINISHED'}
    said = "".join(capfd.readouterr())
    assert "labels from b.nii.gz" in said and "to see them" not in said, said
