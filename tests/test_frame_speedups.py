"""The frame's speed-ups change no pixel: the march limited to the rect whose rays can meet the
visible box (engine/frame.py march_rect), the variants without the 2D envelope's and the meshes'
code, the render targets kept between draws."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random
from test_painting import look_at, orthographic, perspective

W, H = 64, 48


class View:
    def __init__(self, view, proj, full_size, rect):
        self.view, self.proj, self.full_size, self.rect = view, proj, full_size, rect


def rays_meeting_box(view, proj, full, lo, hi, index_to_world):
    """(h, w) pixels whose centre ray meets the index-space box: a slab test per pixel, in numpy."""
    ndc_to_world = np.linalg.inv(proj @ view)
    world_to_index = np.linalg.inv(index_to_world)
    ys, xs = np.mgrid[0:full[1], 0:full[0]]
    ndc = np.stack([(xs + 0.5) / full[0] * 2 - 1, (ys + 0.5) / full[1] * 2 - 1], -1)

    def unproject(z):
        h = np.concatenate([ndc, np.full(ndc.shape[:2] + (1,), z), np.ones(ndc.shape[:2] + (1,))], -1) @ ndc_to_world.T
        return (np.concatenate([h[..., :3] / h[..., 3:], np.ones(ndc.shape[:2] + (1,))], -1) @ world_to_index.T)[..., :3]
    near, far = unproject(-1.0), unproject(1.0)
    d = far - near
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (np.asarray(lo) - near) / d, (np.asarray(hi) - near) / d
    t_in = np.maximum(np.nanmax(np.minimum(t0, t1), -1), 0.0)
    t_out = np.minimum(np.nanmin(np.maximum(t0, t1), -1), 1.0)
    return t_in <= t_out


@pytest.mark.parametrize("eye, rect, ortho", [((3.0, -2.5, 1.5), (0, 0, W, H), False),
                                              ((0.5, -4.0, -1.0), (0, 0, W, H), False),
                                              ((3.0, -2.5, 1.5), (5, 20, 40, 17), False),
                                              ((3.0, -2.5, 1.5), (0, 0, W, H), True)])
def test_march_rect_holds_every_ray_that_meets_the_box(eye, rect, ortho):
    from mida_paint.engine import frame
    index_to_world = np.diag([0.05, 0.07, 0.04, 1.0])
    index_to_world[:3, 3] = (-0.4, -0.3, 0.2)
    lo, hi = (-0.5, 2.0, 1.0), (13.5, 11.0, 7.5)
    proj = orthographic(1.2 * W / H, 1.2, 0.1, 100.0) if ortho else perspective(40.0, W / H, 0.1, 100.0)
    view = View(look_at(eye, (0.0, 0.0, 0.0)), proj, (W, H), rect)
    got = frame.march_rect(index_to_world, lo, hi, view)
    x, y, w, h = got
    meets = rays_meeting_box(view.view, view.proj, (W, H), lo, hi, index_to_world)
    meets = meets[rect[1]:rect[1] + rect[3], rect[0]:rect[0] + rect[2]]
    assert meets.any() and not meets.all()
    inside = np.zeros_like(meets)
    inside[y:y + h, x:x + w] = True
    assert not np.any(meets & ~inside)                  # no ray that meets the box is left out
    assert inside.sum() < 0.6 * inside.size             # and most of the rest is
    assert 0 <= x and 0 <= y and x + w <= rect[2] and y + h <= rect[3]


def test_march_rect_of_an_empty_box_and_of_a_box_behind_the_eye():
    from mida_paint.engine import frame
    view = View(look_at((3.0, -2.5, 1.5), (0.0, 0.0, 0.0)), perspective(40.0, W / H, 0.1, 100.0), (W, H),
                (0, 0, W, H))
    assert frame.march_rect(np.eye(4), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), view) == (0, 0, 0, 0)
    # the eye inside the box: some corners lie behind it, so every pixel may see the box
    assert frame.march_rect(np.eye(4), (-5.0, -5.0, -5.0), (5.0, 5.0, 5.0), view) is None
    # a box in front of the eye, wholly beside the view (79 degrees off its axis): nothing to march
    eye, right, forward = np.array((3.0, -2.5, 1.5)), view.view[0, :3], -view.view[2, :3]
    centre = eye + 10.0 * right + 2.0 * forward
    assert frame.march_rect(np.eye(4), centre - 0.5, centre + 0.5, view) == (0, 0, 0, 0)


def small_volume_scene(tmp_path, transparent, world=(0.2, 0.3, 0.4)):
    """A volume covering a small part of the frame, in front of a coloured world."""
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((12, 10, 8), 3), voxel_size=(0.05,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9)
    obj.location = (-0.3, -0.25, -0.2)
    scene = helpers.setup_render(W, H, transparent=transparent, jitter=True)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = world
    helpers.add_camera((2.4, -2.0, 1.4))
    return obj, scene


def record_rects(monkeypatch):
    """The list the rects FrameRenderer._pass_rect returns are appended to, in order."""
    from mida_paint.engine import frame
    rects = []
    pass_rect = frame.FrameRenderer._pass_rect

    def recorded(*args):
        rects.append(pass_rect(*args))
        return rects[-1]
    monkeypatch.setattr(frame.FrameRenderer, "_pass_rect", staticmethod(recorded))
    return rects


def render_unlimited(monkeypatch):
    """The frame with every pass marched over the whole rect (the speed-up turned off)."""
    from mida_paint.engine import frame
    with monkeypatch.context() as patch:
        patch.setattr(frame.FrameRenderer, "_pass_rect", staticmethod(lambda *args: None))
        return helpers.render_frame()


@pytest.mark.parametrize("transparent", [True, False])
def test_limited_march_changes_no_pixel(empty_scene, tmp_path, monkeypatch, transparent):
    obj, scene = small_volume_scene(tmp_path, transparent)
    rects = record_rects(monkeypatch)
    color, depth = helpers.render_frame()
    x, y, w, h = rects[0]
    assert 0 < w * h < 0.5 * W * H                      # the march ran on a part of the frame
    full_color, full_depth = render_unlimited(monkeypatch)
    assert np.array_equal(color, full_color) and np.array_equal(depth, full_depth)
    background = np.zeros(4) if transparent else np.array([*scene.world.color, 1.0])
    drawn = np.any(np.abs(color - background) > 1e-6, axis=-1)
    assert drawn.sum() > 20                             # the volume is in the picture ...
    outside = np.ones((H, W), bool)
    outside[y:y + h, x:x + w] = False
    assert not np.any(drawn & outside)                  # ... and within the rect
    ref, _ = helpers.reference_frame(obj, scene)
    ref = ref + (1.0 - ref[..., 3:4]) * background      # the reference renders over nothing
    assert_close(color, ref)
    helpers.save_png_if_asked("limited_march", color)


def test_invisible_styles_draw_nothing_and_keep_the_world(empty_scene, tmp_path, monkeypatch):
    obj, scene = small_volume_scene(tmp_path, transparent=False)
    for region in (obj.data.mida.outside, obj.data.mida.inside):
        region.range_low = region.range_high = 0.5       # lo == hi: nothing visible, nothing marched
    color, depth = helpers.render_frame()
    assert np.allclose(color, (*scene.world.color, 1.0), atol=1e-6)
    full_color, full_depth = render_unlimited(monkeypatch)
    assert np.array_equal(color, full_color) and np.array_equal(depth, full_depth)


def test_two_volumes_and_a_mesh_match_the_unlimited_frame(empty_scene, tmp_path, monkeypatch):
    """Only a first pass without meshes is limited; with a second volume and a cube the frame
    still equals the one marched everywhere."""
    import bpy
    obj, scene = small_volume_scene(tmp_path, transparent=False)
    second = helpers.add_volume(obj.data.filepath, name="Second", low=0.2, high=0.8)
    second.location = (0.2, 0.3, 0.1)
    color, depth = helpers.render_frame()
    full_color, full_depth = render_unlimited(monkeypatch)
    assert np.array_equal(color, full_color) and np.array_equal(depth, full_depth)
    bpy.ops.mesh.primitive_cube_add(size=0.3, location=(0.4, -0.4, 0.0))
    with_cube, _ = helpers.render_frame()
    assert np.abs(with_cube - color).max() > 0.05       # the cube shows
    full_cube, _ = render_unlimited(monkeypatch)
    assert np.array_equal(with_cube, full_cube)


def test_screen_envelope_frames_match_the_unlimited_frame(empty_scene, tmp_path, monkeypatch):
    """With a 2D envelope every pixel may show its overlay: the pixels outside the marched rect
    come from the variant without the march, and the frame equals the one marched everywhere."""
    obj, scene = small_volume_scene(tmp_path, transparent=False)
    obj.data.mida.inside.base_color = (0.1, 0.3, 1.0)
    plain, _ = helpers.render_frame()
    stroke = scene.mida.screen_strokes.add()
    stroke.location, stroke.radius = (0.15, 0.2), 0.4       # a corner the volume does not cover
    scene.mida.screen_opacity = 0.3
    rects = record_rects(monkeypatch)
    color, depth = helpers.render_frame()
    x, y, w, h = rects[0]
    outside = np.ones((H, W), bool)
    outside[y:y + h, x:x + w] = False
    assert outside.any() and np.abs(color - plain).max(axis=-1)[outside].max() > 0.05   # the overlay there
    full_color, full_depth = render_unlimited(monkeypatch)
    assert np.array_equal(color, full_color) and np.array_equal(depth, full_depth)
    helpers.save_png_if_asked("limited_march_screen", color)


def test_variants_compile_the_screen_and_mesh_code_only_where_used(empty_scene, tmp_path):
    import bpy
    from mida_paint import gpu_shaders
    obj, scene = small_volume_scene(tmp_path, transparent=True)
    gpu_shaders._compiled.clear()
    helpers.render_frame()
    bpy.ops.mesh.primitive_cube_add(size=0.3, location=(0.4, -0.4, 0.0))
    helpers.render_frame()
    variants = [dict(defines) for name, defines in gpu_shaders._compiled if name == "mida_raymarch"]
    assert [("WITH_MESHES" in d, "WITH_SCREEN" in d, "NO_MARCH" in d) for d in variants] == \
        [(False, False, False), (True, False, False), (True, False, True)]
    assert variants[0] == gpu_shaders.raymarch_defines()    # the scene without meshes: the plain variant
    # with meshes the pixels outside the marched rect are drawn by the variant without the march
    assert {**variants[1], "NO_MARCH": ""} == variants[2]
    gpu_shaders._compiled.clear()


def test_targets_are_kept_between_draws_of_one_size(empty_scene, tmp_path, monkeypatch):
    """Two samples of a frame draw into the same two targets (no new textures per draw), and
    the second sample's frame is not the first's."""
    from mida_paint.engine import frame
    small_volume_scene(tmp_path, transparent=True)
    helpers.setup_render(W, H, jitter=True, samples=2)
    returned = []
    draw = frame.FrameRenderer.draw

    def recorded(renderer, *args):
        color, depth = draw(renderer, *args)
        returned.append((color, depth, frame.read_texture(color, 4)))
        return color, depth
    monkeypatch.setattr(frame.FrameRenderer, "draw", recorded)
    helpers.render_frame()
    assert len(returned) == 2
    assert returned[0][0] is returned[1][0] and returned[0][1] is returned[1][1]
    assert np.abs(returned[0][2] - returned[1][2]).max() > 1e-3     # other jitter, drawn anew


@pytest.mark.parametrize("sample_rate", [1.0, 2.0, 0.5])
def test_opacity_exponent_is_compiled_in_where_the_rate_is_not_one(empty_scene, tmp_path, sample_rate):
    """One sample per voxel needs no pow (exponent 1); other rates compile the step-size
    correction in; either way the GPU matches the reference."""
    from mida_paint import gpu_shaders
    obj, scene = small_volume_scene(tmp_path, transparent=True)
    obj.data.mida.sample_rate = sample_rate
    gpu_shaders._compiled.clear()
    color, _ = helpers.render_frame()
    variants = [dict(defines) for name, defines in gpu_shaders._compiled if name == "mida_raymarch"]
    assert [("OPACITY_EXPONENT" in d) for d in variants] == [sample_rate != 1.0]
    ref, _ = helpers.reference_frame(obj, scene)
    assert color[..., 3].max() > 0.3
    assert_close(color, ref)
    gpu_shaders._compiled.clear()


def test_resolved_volumes_are_kept_for_their_snapshot_only():
    """The bands and samples of a frame share one resolve(); once the frame's snapshot is gone,
    the renderer holds none of its volumes."""
    import gc
    from mida_paint.engine import frame

    class Snapshot:
        volumes = ()

    renderer = frame.FrameRenderer()
    snap = Snapshot()
    first, _, _ = renderer._resolve(snap, None)
    assert renderer._resolved[1] and renderer._resolve(snap, None)[1] is renderer._resolved[1][0][1]
    del snap
    gc.collect()
    assert renderer._resolved[1] == []                  # let go with the snapshot
    other = Snapshot()
    renderer._resolve(other, None)
    assert renderer._resolved[0]() is other


def test_a_frame_in_bands_equals_the_frame_in_one(empty_scene, tmp_path, monkeypatch):
    """A final render is drawn in bands of about BAND_PIXELS pixels (a small frame is one band);
    a frame cut into bands of uneven heights has no seam: every pixel equals the one-band frame's."""
    from mida_paint.engine import render_engine
    small_volume_scene(tmp_path, transparent=True)
    helpers.setup_render(W, H, jitter=True)
    assert render_engine.band_rows(W) >= H and render_engine.band_rows(1920) == 256
    bands = []
    band_means = render_engine.MIDA_RenderEngine._band_means

    def recorded(engine, snaps, view, proj, full_size, band, samples):
        bands.append(band)
        return band_means(engine, snaps, view, proj, full_size, band, samples)
    monkeypatch.setattr(render_engine.MIDA_RenderEngine, "_band_means", recorded)
    one_color, one_depth = helpers.render_frame()
    assert [b[3] for b in bands] == [H]
    bands.clear()
    monkeypatch.setattr(render_engine, "BAND_PIXELS", 20 * W)       # rows of 20, 20 and 8
    color, depth = helpers.render_frame()
    assert [b[3] for b in bands] == [20, 20, 8] and [b[1] for b in bands] == [0, 20, 40]
    assert color[..., 3].max() > 0.3
    assert np.array_equal(color, one_color) and np.array_equal(depth, one_depth)


def test_final_renders_share_one_renderer_and_its_targets(empty_scene, tmp_path, monkeypatch):
    """Blender makes a new engine for every final render: the frames draw through one renderer,
    into the targets of the frame before (no new textures per frame)."""
    from mida_paint.engine import frame, render_engine
    small_volume_scene(tmp_path, transparent=True)
    targets = []
    draw = frame.FrameRenderer.draw

    def recorded(renderer, *args):
        color, depth = draw(renderer, *args)
        targets.append((renderer, color, depth))
        return color, depth
    monkeypatch.setattr(frame.FrameRenderer, "draw", recorded)
    first, _ = helpers.render_frame()
    second, _ = helpers.render_frame()
    assert len(targets) == 2 and targets[0] == targets[1]
    assert targets[0][0] is render_engine.final_renderer()
    assert np.array_equal(first, second)
    render_engine.release_gpu_resources()
    assert render_engine.final_renderer() is not targets[0][0]    # released with the other GPU objects


def test_visible_box_is_remembered_per_intervals():
    """frame.visible_box is computed once per visible intervals of an entry's cells (every frame
    asks for it) and is the box of the cells some interval meets."""
    from types import SimpleNamespace
    from mida_paint.engine import frame
    from mida_paint.volume import macro
    values = np.zeros((24, 16, 8), np.float32)
    values[9:11, 3:5, 2:4] = 1.0
    cells = macro.min_max_cells(values, (8, 8, 8))
    entry = SimpleNamespace(cells=cells, cell_size=(8, 8, 8), visible_boxes={})
    style = SimpleNamespace(mode="mida", low=0.5, high=2.0, visible=True)
    dims = np.array(values.shape, float)
    lo, hi = frame.visible_box(entry, dims, (style, style))
    assert lo[:3] == [8 - 1e-3, -0.5, -0.5] and hi[:3] == [16 + 1e-3, 8 + 1e-3, 7.5]
    assert len(entry.visible_boxes) == 1
    assert frame.visible_box(entry, dims, (style, style)) is entry.visible_boxes[next(iter(entry.visible_boxes))]
    style.low = 1.5                                       # no cell holds a value in 1.5 .. 2
    lo, hi = frame.visible_box(entry, dims, (style, style))
    assert lo[0] > hi[0] and len(entry.visible_boxes) == 2


def test_a_render_says_which_volume_it_reads(empty_scene, tmp_path, monkeypatch):
    """The stats line names the volume a final render is about to read (a large one takes minutes
    with the line still at band 1), and says nothing of it once the volume is in the cache."""
    from mida_paint.engine import render_engine, volume_cache
    obj, _ = small_volume_scene(tmp_path, transparent=True)
    volume_cache.clear()
    notes = []
    reading_note = render_engine.reading_note

    def recorded(frame, snap):
        notes.append(reading_note(frame, snap))
        return notes[-1]
    monkeypatch.setattr(render_engine, "reading_note", recorded)
    helpers.render_frame()
    helpers.render_frame()
    assert notes == [f"MIDA | Frame 1 | reading {obj.name} (v.vdb)", None]
