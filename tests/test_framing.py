"""Framing what is shown: the visible content's hull (bpy-free, against the numpy truth of where values
are visible), the fits of a view, an orthographic view and an orbit (closed forms and projections), the
CLI's and the import's camera on a CT-like volume with empty margins and a table (the silhouette's
share of a rendered frame, before and after), the placed camera framed again at another aspect (and a
moved one left alone), and Frame Label / Envelope / Visible Content in a 3D view or with the camera."""

import math
import os
from types import SimpleNamespace

import numpy as np
import pytest

import helpers

MARGIN = 1.05


# -- bpy-free: what to frame -------------------------------------------------------------------------

def _support(points, directions):
    """max over the points of p . d, per direction: equal support functions mean equal convex hulls."""
    return (np.asarray(points) @ directions.T).max(axis=0)


def _voxel_corners(ijk):
    signs = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])
    return (np.asarray(ijk, np.float64)[:, None, :] + signs[None]).reshape(-1, 3)


DIRECTIONS = np.random.default_rng(5).normal(size=(300, 3))
DIRECTIONS /= np.linalg.norm(DIRECTIONS, axis=1, keepdims=True)


def test_extent_points_hold_a_masks_voxels_exactly_and_within_a_block_when_coarsened():
    from mida_paint.engine import framing
    idx = np.indices((30, 26, 22)).astype(float)
    ball = sum(((idx[a] - c) / r) ** 2 for a, c, r in zip(range(3), (14.2, 11.0, 9.5), (9.0, 7.0, 6.0))) <= 1.0
    points = framing.extent_points(ball, [framing.voxel_bounds(n) for n in ball.shape])
    truth = _voxel_corners(np.argwhere(ball))
    # a convex mask: its columns are whole, so the hull is exactly the voxels' hull
    assert np.allclose(_support(points, DIRECTIONS), _support(truth, DIRECTIONS))
    assert len(points) <= 2 * 31 * 27
    assert framing.extent_points(np.zeros((4, 4, 4), bool), [framing.voxel_bounds(4)] * 3) is None
    # a long mask is coarsened to blocks of 3 along its long axis: never smaller, at most a block larger
    long = np.zeros((190, 12, 10), bool)
    long[7:170, 2:9, 3:8] = True
    long[100, 0, 0] = True
    points = framing.extent_points(long, [framing.voxel_bounds(n) for n in long.shape])
    truth = _support(_voxel_corners(np.argwhere(long)), DIRECTIONS)
    found = _support(points, DIRECTIONS)
    step = -(-(170 - 7) // framing.MAX_BLOCKS)
    assert step == 3 and np.all(found >= truth - 1e-9)
    assert np.all(found <= truth + step * np.abs(DIRECTIONS[:, 0]) + 1e-9)


def margins_volume(seed=2):
    """Values visible in [0.5, 1] only in an off-centre block, air under the range around it: a box with
    empty margins."""
    rng = np.random.default_rng(seed)
    values = rng.uniform(0.0, 0.45, (48, 40, 30)).astype(np.float32)
    values[9:27, 22:36, 4:17] = rng.uniform(0.5, 1.0, (18, 14, 13))
    return values


def visible_cubes(values, intervals):
    """The numpy truth of where trilinear samples can be visible: the unit cubes between 8 voxel centres
    whose values reach into one of the intervals (a sample inside takes a value between their min and
    max), as the index of each cube's first corner."""
    corners = [values[a:values.shape[0] - 1 + a, b:values.shape[1] - 1 + b, c:values.shape[2] - 1 + c]
               for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    lowest, highest = np.minimum.reduce(corners), np.maximum.reduce(corners)
    return np.argwhere(np.logical_or.reduce([(highest >= low) & (lowest <= high) for low, high in intervals]))


def sample_visible_box(values, low, high):
    cubes = visible_cubes(values, [(low, high)])
    return cubes.min(axis=0).astype(float), cubes.max(axis=0) + 1.0


def test_visible_points_hold_every_visible_sample_and_little_more():
    """The hull of the visible macro cells holds every sample the march can draw and reaches past them
    by less than a cell; a slab above the window counts by the values its edges interpolate through
    it; the march's own box (frame.visible_box) is the hull's bounding box."""
    from types import SimpleNamespace as NS
    from mida_paint.engine import frame, framing
    from mida_paint.reference.style import RegionStyle
    from mida_paint.volume import macro
    edges = macro.cell_edges((1.0, 1.0, 2.0))
    assert edges == (8, 8, 4)
    style = RegionStyle(low=0.5, high=1.0)
    intervals = frame.visible_intervals((style, style))
    for slab in (False, True):
        values = margins_volume()
        if slab:
            values[30:44, 2:5, 20:28] = 3.0
        cells = macro.min_max_cells(values, edges)
        points = framing.visible_points(cells, edges, values.shape, intervals)
        lo, hi = points.min(axis=0), points.max(axis=0)
        first, last = sample_visible_box(values, 0.5, 1.0)
        assert np.all(lo <= first) and np.all(hi >= last)
        assert np.all(lo >= first - np.array(edges)) and np.all(hi <= last + np.array(edges) + 0.5)
        n = np.array(values.shape)
        box_lo, box_hi = frame.visible_box(NS(cells=cells, cell_size=edges, visible_boxes={}), n.astype(float),
                                           (style, style))
        assert np.allclose(lo, box_lo[:3], atol=2e-3) and np.allclose(hi, box_hi[:3], atol=2e-3)
        if not slab:        # the block is a small part of the box: the margins of air are left out
            assert np.prod(hi - lo) < 0.3 * np.prod(n)
        # a small volume's hull from its voxels: the truth's box itself (clamped samples reach the faces)
        fine = framing.visible_points(cells, edges, values.shape, intervals, values)
        expected_lo = np.where(first == 0, -0.5, first)
        expected_hi = np.where(last == n - 1, n - 0.5, last)
        assert np.allclose(fine.min(axis=0), expected_lo) and np.allclose(fine.max(axis=0), expected_hi)
    assert framing.visible_points(cells, edges, values.shape, [(5.0, 6.0)]) is None


def test_surface_points_hold_a_balls_inside_within_a_sample():
    from mida_paint.engine import framing
    from mida_paint.envelope import field
    centre, radius = np.array([1.0, -2.0, 0.5]), 2.0
    elements = field.make_elements(np.eye(4), centre[None], np.array([[1.0, 0, 0, 0]]), np.array([radius]),
                                   np.array([2.0]), np.array([field.BALL]), np.ones((1, 3)), np.array([False]))
    points = framing.surface_points(elements, 0.6)
    surface = field.enclosed_radius(radius, 0.6, 2.0)
    spacing = 2 * radius / (framing.ENVELOPE_SAMPLES - 1)
    found = _support(points - centre, DIRECTIONS)
    assert np.all(np.abs(found - surface) < 1.5 * spacing)       # a sphere's support is its radius
    none = field.make_elements(np.eye(4), centre[None], np.array([[1.0, 0, 0, 0]]), np.array([radius]),
                               np.array([0.5]), np.array([field.BALL]), np.ones((1, 3)), np.array([False]))
    assert framing.surface_points(none, 0.6) is None              # a peak under the threshold encloses nothing


# -- bpy-free: how to frame it ----------------------------------------------------------------------

def _ndc(points, rotation, eye, tan_x, tan_y):
    rel = (np.asarray(points) - eye) @ rotation
    depth = -rel[:, 2]
    assert np.all(depth > 0)
    return np.column_stack([rel[:, 0] / depth / tan_x, rel[:, 1] / depth / tan_y])


def test_fit_view_of_a_cube_head_on_is_the_closed_form():
    """A cube of half side h seen square on: its near face's corners bind, at h + h margin / tan."""
    from mida_paint.engine import framing
    h, centre, tan = 1.5, np.array([2.0, 3.0, -1.0]), 0.4
    corners = centre + h * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    rotation = framing.orbit_rotation(0.0, 0.0)            # from -Y
    got_centre, distance = framing.fit_view(corners, rotation, tan, tan, MARGIN)
    assert np.allclose(got_centre, centre)
    assert math.isclose(distance, h + h * MARGIN / tan, rel_tol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_view_touches_the_frame_on_both_sides_of_its_binding_axis(seed):
    from mida_paint.engine import framing
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(50, 3)) * rng.uniform(0.5, 3.0, 3) + rng.uniform(-5, 5, 3)
    rotation = framing.orbit_rotation(rng.uniform(0, 360), rng.uniform(-60, 60))
    tan_x, tan_y = framing.frame_tangents(rng.uniform(20, 60), rng.uniform(0.5, 2.0))
    centre, distance = framing.fit_view(points, rotation, tan_x, tan_y, MARGIN)
    ndc = _ndc(points, rotation, centre + distance * rotation[:, 2], tan_x, tan_y)
    limit = 1 / MARGIN
    assert np.abs(ndc).max() <= limit + 1e-9
    binding = int(np.argmax(np.abs(ndc).max(axis=0)))
    assert np.isclose(ndc[:, binding].max(), limit) and np.isclose(ndc[:, binding].min(), -limit)
    # the view centre lies in the plane through the points' box centre, facing the view
    assert abs((centre - framing.box_centre(points)) @ rotation[:, 2]) < 1e-9


def test_fit_ortho_holds_the_points_centred():
    from mida_paint.engine import framing
    rng = np.random.default_rng(4)
    points = rng.normal(size=(40, 3)) * (3.0, 1.0, 0.5)
    rotation = framing.orbit_rotation(25.0, 10.0)
    for aspect in (0.5, 2.0):
        centre, half = framing.fit_ortho(points, rotation, aspect, MARGIN)
        x, y, _ = ((points - centre) @ rotation).T
        assert np.isclose(x.max(), -x.min()) and np.isclose(y.max(), -y.min())
        assert math.isclose(half, max(np.ptp(y) / 2, np.ptp(x) / 2 / aspect) * MARGIN, rel_tol=1e-12)


def test_an_orbit_camera_fits_its_own_view_and_shares_its_orbits_clip_range():
    from mida_paint.engine import camera_paths, framing
    points = _voxel_corners(np.argwhere(np.ones((3, 2, 6), bool))) * (10.0, 6.0, 12.0)     # a tall, flat box
    centre = framing.box_centre(points)
    for aspect in (1.0, 16 / 9, 0.6):
        tan_x, tan_y = framing.frame_tangents(30.0, aspect)
        clips, distances = set(), []
        for azimuth in np.arange(0.0, 360.0, 7.5):
            location, cam, clip = framing.orbit_camera(points, azimuth, 15.0, 30.0, MARGIN, aspect)
            assert np.allclose(-cam[:3, 2], (centre - location) / np.linalg.norm(centre - location))
            ndc = _ndc(points, cam[:3, :3], location, tan_x, tan_y)
            assert np.isclose(np.abs(ndc).max(), 1 / MARGIN)          # whole, and touching the frame
            depths = (points - location) @ -cam[:3, 2]
            assert clip[0] <= depths.min() and clip[1] >= depths.max()
            clips.add(tuple(np.round(clip, 9)))
            distances.append(np.linalg.norm(location - centre))
        assert len(clips) == 1                                        # one clip range for the orbit
        sphere = framing.fit_distance(np.linalg.norm(points - centre, axis=1).max() * MARGIN, 30.0, aspect)
        assert max(distances) < (0.7 if aspect < 1 else 1.0) * sphere   # a tall box in a tall frame: far nearer
        # a turntable keeps the distance its widest frame needs: every frame whole
        path = camera_paths.turntable(points, 48, 15.0, fov_deg=30.0, aspect=aspect, margin=MARGIN)
        reach = [np.abs(_ndc(points, m[:3, :3], m[:3, 3], tan_x, tan_y)).max() for m in path]
        assert max(reach) <= 1 / MARGIN + 1e-9 and np.isclose(max(reach), 1 / MARGIN)


# -- Blender: the CLI's and the import's camera ------------------------------------------------------

def ct_with_table(shape=(96, 96, 64), seed=7):
    """A CT-like torso in HU over a wide field of view: noisy air about -1000, an elliptic body of noisy
    soft tissue with a spine, and the table under its back (carbon fibre, visible in a soft-tissue
    window), the scan's length along k. Whole 8^3 leaves, so the grid's box is the scan's."""
    rng = np.random.default_rng(seed)
    n = shape[0]
    i, j, _ = np.indices(shape).astype(float) / n
    values = rng.normal(-1000.0, 15.0, shape)
    body = ((i - 0.5) / 0.27) ** 2 + ((j - 0.42) / 0.17) ** 2 <= 1.0
    values[body] = rng.normal(40.0, 15.0, int(body.sum()))
    values[((i - 0.5) / 0.05) ** 2 + ((j - 0.53) / 0.05) ** 2 <= 1.0] = 700.0
    values[(i > 0.14) & (i < 0.86) & (j > 0.62) & (j < 0.66)] = 300.0
    return values.astype(np.float32)


WINDOW = (-300.0, 1500.0)


def _silhouette(rgba, threshold=0.05):
    """(width share, height share, area share) of the frame that the drawn pixels take."""
    drawn = rgba[..., 3] > threshold
    rows, cols = np.flatnonzero(drawn.any(axis=1)), np.flatnonzero(drawn.any(axis=0))
    if len(rows) == 0:
        return 0.0, 0.0, 0.0
    return ((cols[-1] - cols[0] + 1) / drawn.shape[1], (rows[-1] - rows[0] + 1) / drawn.shape[0], drawn.mean())


@pytest.fixture
def ct_vdb(tmp_path, addon):
    return helpers.write_vdb(tmp_path / "ct.vdb", ct_with_table(), voxel_size=(0.0005, 0.0005, 0.0008))


def box_sphere_camera(obj, azimuth, elevation):
    """The scene camera where the CLI placed it before (issue 20.6): the grid's box, its bounding sphere
    fitted to the frame's narrower side."""
    import bpy
    from mathutils import Matrix
    from mida_paint.engine import camera_paths, framing
    from mida_paint.operators import cli, view_framing
    entry = cli.loaded_volume(obj)
    corners = framing.box_corners(np.array(obj.matrix_world) @ entry.grid.index_to_object, entry.grid.shape)
    centre, radius = camera_paths.bounding_sphere(corners)
    distance = framing.fit_distance(radius * MARGIN, cli.FOV_DEG, view_framing.frame_aspect(bpy.context.scene))
    cam = cli.place_orbit_camera(obj, azimuth, elevation)
    cam.matrix_world = Matrix(camera_paths.look_at(
        centre + distance * camera_paths.orbit_direction(azimuth, elevation), centre).tolist())
    cam.data.clip_start, cam.data.clip_end = distance * 1e-3, distance + radius
    return cam


def test_the_cli_camera_frames_the_visible_body_and_table(capsys, tmp_path, ct_vdb):
    """`mida render ct.vdb`: before, the camera framed the grid's box (its bounding sphere); now the
    visible content fills the frame's narrower side (the silhouette of a 64 x 64 render)."""
    import bpy
    from test_cli import png_pixels, run_main
    from mida_paint.operators import cli
    obj = cli.new_volume_scene(str(ct_vdb))
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        style.range_low, style.range_high = WINDOW
    helpers.setup_render(64, 64)
    cam = box_sphere_camera(obj, *cli.DEFAULT_ORBIT)
    bpy.context.view_layer.update()
    old_distance = np.linalg.norm(np.array(cam.matrix_world.translation))
    box, _ = helpers.render_frame()
    helpers.save_png_if_asked("framing_ct_box", box)
    code, out, err = run_main(capsys, "render", ct_vdb, "-o", tmp_path / "ct.png", "--size", 64, 64,
                              "--range", *WINDOW, "--transparent", "--save-blend", tmp_path / "ct.blend")
    assert code == 0, err
    content = png_pixels(tmp_path / "ct.png")
    helpers.save_png_if_asked("framing_ct_content", content)
    before, after = _silhouette(box), _silhouette(content)
    # measured: before 0.38 x 0.61 of the frame, 20% of its area; after 0.56 x 0.91, 46%
    assert max(before[:2]) < 0.65 and max(after[:2]) > 0.85
    assert after[2] > 1.8 * before[2]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "ct.blend"), load_ui=False)
    cam = bpy.context.scene.camera
    assert np.linalg.norm(np.array(cam.matrix_world.translation)) < 0.75 * old_distance


def _projected(scene, points):
    import bpy
    from mida_paint.engine import render_engine, snapshot
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, _ = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    clip = (proj @ view @ np.c_[points, np.ones(len(points))].T).T
    assert np.all(clip[:, 3] > 0)
    return clip[:, :2] / clip[:, 3:4]


def _visible_world_corners(obj, low, high):
    """World corners of the voxels whose value lies in [low, high]."""
    from mida_paint.engine import snapshot, volume_cache
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    values = entry.grid.values
    corners = _voxel_corners(np.argwhere((values >= low) & (values <= high)))
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    return corners @ index_to_world[:3, :3].T + index_to_world[:3, 3]


def _drawn_world_points(obj):
    """World corners of the unit cubes between voxel centres where the outside style draws some sample
    (the cube's values reach into one of its mode's visible intervals: sample_visible_box's cubes)."""
    from mida_paint import modes
    from mida_paint.engine import snapshot, volume_cache
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    style = obj.data.mida.outside.to_style()
    cubes = visible_cubes(entry.grid.values, modes.of_style(style).visible_intervals(style)).astype(np.float64)
    points = (cubes[:, None, :] + 0.5 + _voxel_corners(np.zeros((1, 3)))[None]).reshape(-1, 3)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    return points @ index_to_world[:3, :3].T + index_to_world[:3, 3]


def test_a_blend_from_the_import_rendered_at_another_size_is_framed_again(capsys, tmp_path, empty_scene):
    """The import frames for its .blend's 16:9; `render --size 48 48` frames the content for the square
    (before, the old framing left it small); a camera the user moved, or their own, is never moved."""
    import bpy
    import scan_files
    from test_cli import run_main
    source = scan_files.write_dicom_series(tmp_path / "ct", scan_files.phantom((48, 40, 96)), np.eye(4))   # a tall body
    code, out, err = run_main(capsys, "import", source, "-o", tmp_path / "ct.vdb", "--save-blend",
                              tmp_path / "import.blend")
    assert code == 0, err

    def open_scene(blend):
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
        scene = bpy.context.scene
        obj = next(o for o in scene.objects if o.type == 'VOLUME')
        return scene, obj, _drawn_world_points(obj)

    scene, obj, truth = open_scene(tmp_path / "import.blend")
    assert scene.render.resolution_x * 9 == scene.render.resolution_y * 16
    placed = np.array(scene.camera.matrix_world)
    assert np.abs(_projected(scene, truth)).max() > 0.85          # the import frames the content
    scene.render.resolution_x = scene.render.resolution_y = 48
    stale = np.abs(_projected(scene, truth)).max()                # its old framing at the new size
    code, out, err = run_main(capsys, "render", tmp_path / "import.blend", "-o", tmp_path / "sq.png",
                              "--size", 48, 48, "--save-blend", tmp_path / "square.blend")
    assert code == 0, err
    scene, obj, truth = open_scene(tmp_path / "square.blend")
    ndc = np.abs(_projected(scene, truth))
    assert ndc.max() < 1.0 and ndc.max() > 0.85 and stale < 0.7
    assert not np.allclose(np.array(scene.camera.matrix_world), placed)
    # moved by the user: it stays where they put it
    scene, obj, _ = open_scene(tmp_path / "import.blend")
    scene.camera.location.x += 0.01
    bpy.context.view_layer.update()
    moved = np.array(scene.camera.matrix_world)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "moved.blend"))
    code, out, err = run_main(capsys, "render", tmp_path / "moved.blend", "-o", tmp_path / "m.png",
                              "--size", 48, 48, "--save-blend", tmp_path / "moved_out.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "moved_out.blend"), load_ui=False)
    assert np.allclose(np.array(bpy.context.scene.camera.matrix_world), moved, atol=1e-6)
    # the user's own camera: never moved
    scene, obj, _ = open_scene(tmp_path / "import.blend")
    own = helpers.add_camera((0.3, -0.4, 0.2))
    bpy.context.view_layer.update()
    own_matrix, own_name = np.array(own.matrix_world), own.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "own.blend"))
    code, out, err = run_main(capsys, "render", tmp_path / "own.blend", "-o", tmp_path / "o.png",
                              "--size", 48, 48, "--save-blend", tmp_path / "own_out.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "own_out.blend"), load_ui=False)
    assert bpy.context.scene.camera.name == own_name
    assert np.allclose(np.array(bpy.context.scene.camera.matrix_world), own_matrix, atol=1e-6)


# -- Blender: Frame Label, Frame Envelope, Frame Visible Content -------------------------------------

@pytest.fixture
def labelled(empty_scene, tmp_path):
    """A volume with a bright off-centre ball grown into a label, and a camera looking at it askew."""
    import bpy
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    idx = np.indices((40, 32, 28)).astype(float)
    values = np.where(((idx[0] - 26) ** 2 + (idx[1] - 10) ** 2 + (idx[2] - 9) ** 2) <= 36.0, 100.0, 0.0)
    values[3:12, 20:30, 16:26] = 60.0                      # another structure, outside the label
    path = helpers.write_vdb(tmp_path / "v.vdb", values.astype(np.float32), voxel_size=(0.5, 0.5, 0.5))
    obj = helpers.add_volume(path, low=50.0, high=150.0)
    obj.location = (1.0, -2.0, 0.5)
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    seed = np.array(obj.matrix_world) @ np.array([26 * 0.5, 10 * 0.5, 9 * 0.5, 1.0])
    assert bpy.ops.mida.grow_label(location=tuple(seed[:3]), label_name="Ball", use_style_range=False,
                                   range_low=90.0, range_high=150.0) == {'FINISHED'}
    helpers.setup_render(40, 30)
    helpers.add_camera((30.0, -25.0, 20.0), target=(5.0, 3.0, 4.0))
    bpy.context.view_layer.update()
    return obj


def _assert_framed(scene, points, limit=1 / MARGIN, slack=0.08):
    """Every point in the frame, and the extremes of some axis reach it on both sides (centred)."""
    ndc = _projected(scene, points)
    assert np.abs(ndc).max() <= limit + 1e-6
    reach = np.abs(ndc).max(axis=0)
    binding = int(np.argmax(reach))
    assert ndc[:, binding].max() > limit - slack and ndc[:, binding].min() < -(limit - slack)


def test_frame_label_moves_the_camera_to_the_label_undoably(labelled):
    import bpy
    scene = bpy.context.scene
    cam = scene.camera
    rotation, start = np.array(cam.matrix_world)[:3, :3], np.array(cam.matrix_world.translation)
    with pytest.raises(RuntimeError, match="no 3D view here"):     # headless there is no 3D view
        bpy.ops.mida.frame_label()
    assert np.allclose(np.array(cam.matrix_world.translation), start)
    bpy.ops.ed.undo_push(message="before")
    assert bpy.ops.mida.frame_label(use_camera=True) == {'FINISHED'}
    assert np.allclose(np.array(cam.matrix_world)[:3, :3], rotation, atol=1e-6)     # the view kept
    ball = _voxel_corners(np.argwhere(_label_mask(labelled))) * 0.5 + np.array(labelled.matrix_world.translation)
    _assert_framed(scene, ball)
    bpy.ops.ed.undo()
    assert np.allclose(np.array(bpy.context.scene.camera.matrix_world.translation), start, atol=1e-6)


def _label_mask(obj):
    from mida_paint.operators import label_ops
    entry, _ = label_ops.volume_data(obj)
    return label_ops.label_mask(obj, obj.data.mida.labels[0], entry)


def test_frame_envelope_and_visible_content_with_the_camera(labelled):
    import bpy
    from mida_paint.envelope import field
    scene = bpy.context.scene
    with pytest.raises(RuntimeError):
        bpy.ops.mida.frame_envelope(use_camera=True)            # no envelope yet: not available
    centre, radius = np.array([4.0, -1.0, 3.0]), 2.5
    helpers.add_envelope(labelled, [(tuple(centre), radius)])
    bpy.context.view_layer.update()
    assert bpy.ops.mida.frame_envelope(use_camera=True) == {'FINISHED'}
    surface = field.enclosed_radius(radius, field.DEFAULT_THRESHOLD, field.DEFAULT_STIFFNESS)
    sphere = centre + surface * DIRECTIONS
    _assert_framed(scene, sphere, limit=1 / MARGIN + 0.02)      # the sampled surface: within a sample
    assert bpy.ops.mida.frame_volume(use_camera=True) == {'FINISHED'}
    visible = _visible_world_corners(labelled, 50.0, 150.0)
    ndc = _projected(scene, visible)
    assert np.abs(ndc).max() < 1.0 and np.abs(ndc).max() > 0.7   # the cells' hull: a little more than the voxels


def test_frame_view_moves_a_3d_views_centre_and_distance():
    """The 3D view's own framing: its rotation kept, the points' middle its centre, the distance the
    fit's for its lens (36 mm / lens at twice the camera's zoom) and region; an orthographic view the
    same half height at its distance; a camera view leaves the camera."""
    from mathutils import Quaternion, Vector
    from mida_paint.engine import framing
    from mida_paint.operators import view_framing
    rng = np.random.default_rng(9)
    points = rng.normal(size=(30, 3)) * (2.0, 1.0, 3.0) + (5.0, 0.0, -2.0)
    rotation = Quaternion((0.8, 0.3, -0.2, 0.4)).normalized()
    rv3d = SimpleNamespace(view_perspective='CAMERA', view_rotation=rotation, view_location=Vector(),
                           view_distance=10.0)
    centre, distance = view_framing.frame_view(rv3d, 50.0, 400, 300, points, MARGIN)
    assert rv3d.view_perspective == 'PERSP'
    tan_x, tan_y = 36.0 / 50.0, 36.0 / 50.0 * 300 / 400
    matrix = np.array(rotation.to_matrix())
    expected = framing.fit_view(points, matrix, tan_x, tan_y, MARGIN)
    assert np.allclose(np.array(rv3d.view_location), expected[0]) and math.isclose(rv3d.view_distance, expected[1])
    eye = np.array(rv3d.view_location) + rv3d.view_distance * matrix[:, 2]
    assert np.isclose(np.abs(_ndc(points, matrix, eye, tan_x, tan_y)).max(), 1 / MARGIN)
    rv3d.view_perspective = 'ORTHO'
    view_framing.frame_view(rv3d, 50.0, 400, 300, points, MARGIN)
    x, y, _ = ((points - np.array(rv3d.view_location)) @ matrix).T
    half_height = rv3d.view_distance * tan_y
    assert np.isclose(max(np.abs(y).max() / half_height, np.abs(x).max() / (half_height * 4 / 3)), 1 / MARGIN)
