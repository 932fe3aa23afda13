"""Sample accumulation (render_samples): the running mean, the GPU against the numpy reference's
same accumulation, and the noise falling as 1 / sqrt(samples)."""

import numpy as np

import helpers
from test_gpu_vs_reference import assert_close, scene_with_volume
from test_passes import enable_passes, render_with_passes

W, H = 40, 32


def test_sample_mean_is_the_mean_of_the_samples_and_keeps_the_first_depth():
    from mida_paint.engine import progressive
    rng = np.random.default_rng(4)
    colors = rng.random((5, 3, 2, 4)).astype(np.float32)
    depths = rng.random((5, 3, 2, 1)).astype(np.float32)
    mean = progressive.SampleMean()
    for color, depth in zip(colors, depths):
        mean.add(color, depth)
    assert mean.count == 5
    np.testing.assert_allclose(mean.color, colors.mean(axis=0), atol=1e-6)
    assert np.array_equal(mean.depth, depths[0])
    mean.reset()
    mean.add(colors[3], depths[3])
    assert mean.count == 1 and np.array_equal(mean.color, colors[3]) and np.array_equal(mean.depth, depths[3])
    # a sample of another size (the viewport resized) starts again
    mean.add(colors[0][:2], depths[0][:2])
    assert mean.count == 1 and mean.color.shape == (2, 2, 4)


def jittered_scene(tmp_path, samples):
    obj = scene_with_volume(tmp_path, gamma=0.0)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H, jitter=True, samples=samples)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


def test_accumulated_frames_match_the_reference_accumulation(empty_scene, tmp_path):
    obj, scene = jittered_scene(tmp_path, samples=4)
    enable_passes(scene, ("Outside Only",))
    gpu, extra = render_with_passes()
    _, gpu_depth = helpers.render_frame()
    ref, ref_depth = helpers.reference_frame(obj, scene)
    assert ref[..., 3].max() > 0.3, "the volume should show"
    assert_close(gpu, ref)
    # no envelope: every sample is outside, so Outside Only is the same average (passes average alike)
    assert_close(extra["Outside Only"], ref)
    # the depth is the first sample's: the one-sample frame's
    scene.mida.render_samples = 1
    one, one_depth = helpers.render_frame()
    assert np.array_equal(gpu_depth, one_depth)
    hit = np.abs(ref_depth - gpu_depth) < 1e-3
    assert hit.mean() > 0.99
    # and the average really is a different image from its first sample
    assert np.abs(one - gpu).max() > 4 / 255


def test_accumulation_noise_falls_as_one_over_sqrt_samples(empty_scene, tmp_path):
    """The error against a many-sample reference (other frame seeds, so independent jitter): about
    halved for 4x the samples. With a 64-sample truth the expected ratios are sqrt(1 + 1/64) /
    sqrt(1/n + 1/64): 1.97 for 4 samples, 3.6 for 16."""
    obj, scene = jittered_scene(tmp_path, samples=64)
    truth, _ = helpers.reference_frame(obj, scene, frame=1000)
    errors = {}
    for samples in (1, 4, 16):
        scene.mida.render_samples = samples
        gpu, _ = helpers.render_frame()
        errors[samples] = float(np.sqrt(np.mean((gpu - truth) ** 2)))
    assert errors[1] > 2e-3, f"one sample should show grain (rms {errors[1]:.4f})"
    assert 1.5 < errors[1] / errors[4] < 2.6, errors
    assert 2.6 < errors[1] / errors[16] < 5.0, errors


def test_without_jitter_one_frame_is_drawn_whatever_the_samples(empty_scene, tmp_path, monkeypatch):
    from mida_paint.engine import frame
    obj, scene = jittered_scene(tmp_path, samples=8)
    scene.mida.use_jitter = False
    draws = []
    original = frame.FrameRenderer.draw
    monkeypatch.setattr(frame.FrameRenderer, "draw", lambda self, *a: draws.append(a[1].sample) or original(self, *a))
    helpers.render_frame()
    assert draws == [0]
    scene.mida.use_jitter = True
    draws.clear()
    helpers.render_frame()
    assert draws == list(range(8))


def test_viewport_accumulation_refines_to_the_target_and_restarts_on_any_change():
    from mida_paint.engine import progressive
    acc = progressive.ViewportAccumulation()
    key = ("view", "proj", (4, 3))
    drawn = []
    for _ in range(6):                       # six redraws with nothing changing, target 4
        index = acc.next_sample(key, 4)
        if index is None:
            assert not acc.wants_more(4)
            continue
        drawn.append(index)
        assert acc.add() == len(drawn)       # the samples in the mean shown
    assert drawn == [0, 1, 2, 3]             # sample indices 0, 1, 2, 3: each a new jitter
    # the view moved: from sample 0 again
    assert acc.next_sample(("moved", "proj", (4, 3)), 4) == 0 and acc.wants_more(4)
    acc.add()
    assert acc.next_sample(("moved", "proj", (4, 3)), 4) == 1
    # a depsgraph update (view_update) restarts at the same view too
    acc.invalidate()
    assert acc.next_sample(("moved", "proj", (4, 3)), 4) == 0
    # a region resize is a new key: from sample 0 again
    acc.add()
    assert acc.next_sample(("moved", "proj", (8, 3)), 4) == 0
    # target 0 refines without end; target 1 (no jitter) draws once
    acc.invalidate()
    for index in range(20):
        assert acc.next_sample(key, 0) == index
        acc.add()
        assert acc.wants_more(0)
    acc.invalidate()
    assert acc.next_sample(key, 1) == 0
    acc.add()
    assert acc.next_sample(key, 1) is None and not acc.wants_more(1)


def test_sample_settings_are_keyframable_scene_data(empty_scene):
    scene = empty_scene
    assert scene.mida.viewport_samples == 16 and scene.mida.render_samples == 8
    scene.mida.keyframe_insert("render_samples", frame=1)   # keyframable like every setting


def test_view_draw_refines_one_sample_per_redraw(empty_scene, tmp_path, monkeypatch):
    """view_draw never runs headless; here it is called from inside a final render (which has the
    GPU context) with a stand-in context: the samples it draws, and the mean it shows (equal to a
    3-sample final render's: the same accumulation)."""
    from types import SimpleNamespace
    from mida_paint.engine import frame, render_engine
    obj, scene = jittered_scene(tmp_path, samples=1)
    scene.mida.viewport_samples = 3
    drawn, shown, wants = [], [], []
    original = frame.FrameRenderer.draw
    sizes = []
    monkeypatch.setattr(frame.FrameRenderer, "draw", lambda self, snap, view, rep: drawn.append(view.sample) or
                        sizes.append(view.full_size) or original(self, snap, view, rep))

    def fake_render(self, depsgraph):
        from mida_paint.engine import snapshot
        view, proj = snapshot.camera_matrices(depsgraph, depsgraph.scene.camera, W, H)
        context = SimpleNamespace(region=SimpleNamespace(width=W, height=H), space_data=None,
                                  region_data=SimpleNamespace(view_perspective='PERSP', view_matrix=view,
                                                              window_matrix=proj))
        for _ in range(5):
            self.view_draw(context, depsgraph)
            shown.append(frame.read_texture(self._shown, 4))
            wants.append(self.accumulation.wants_more(3))
        self.view_update(context, depsgraph)
        self.view_draw(context, depsgraph)
        # navigating at a rate no frame holds: the next change draws at the smallest resolution,
        # the redraw after it (nothing changed) at full resolution again
        render_engine.navigation_fps = lambda: 1e6
        self.view_update(context, depsgraph)
        self.view_draw(context, depsgraph)
        self.view_draw(context, depsgraph)

    monkeypatch.setattr(render_engine, "_debug_traceback", lambda: (_ for _ in ()).throw(AssertionError("view_draw failed")))
    monkeypatch.setattr(render_engine.MIDA_RenderEngine, "render", fake_render)
    monkeypatch.setattr(render_engine, "navigation_fps", lambda: 1e-3)    # any frame holds it: full frames
    import bpy
    bpy.ops.render.render()
    assert drawn == [0, 1, 2, 0, 0, 0]       # three samples, two redraws that draw nothing, restarts
    assert sizes == [(W, H)] * 4 + [(W // 4, H // 4), (W, H)]
    assert wants == [True, True, False, False, False]     # redraws are tagged while samples remain
    assert np.array_equal(shown[2], shown[4]) and not np.array_equal(shown[0], shown[2])
    monkeypatch.undo()
    scene.mida.render_samples = 3
    final, _ = helpers.render_frame()
    np.testing.assert_allclose(shown[2], final, atol=1e-6)


def test_navigation_resolution_holds_the_target_from_measured_times():
    from mida_paint.engine import progressive
    nav = progressive.NavigationResolution()
    assert nav.divisor(30) == 1                      # nothing measured: full resolution, measured
    nav.record(0.020, 1)                             # 20 ms full frames hold 30 FPS
    assert nav.divisor(30) == 1
    nav.record(0.100, 1)
    nav.record(0.100, 1)                             # median 100 ms: 1/4 of the pixels -> 25 ms
    assert nav.estimate(2) == 0.025 and nav.divisor(30) == 2
    # the reduced frame measured slower than the pixel count says (fixed costs): go lower
    for _ in range(4):
        nav.record(0.040, 2)
    assert nav.estimate(2) == 0.040
    assert abs(nav.estimate(3) - 0.040 * 4 / 9) < 1e-12 and nav.divisor(30) == 3
    # only the recent frames count: the view got cheap again
    for _ in range(4):
        nav.record(0.010, 1)
    assert nav.divisor(30) == 1
    # no divisor holds the rate: the smallest frames
    slow = progressive.NavigationResolution()
    slow.record(2.0, 1)
    assert slow.divisor(30) == progressive.NAVIGATION_DIVISORS[-1] == 4
    assert progressive.reduced_size((400, 301), 3) == (134, 101)
    assert progressive.reduced_size((1, 1), 4) == (1, 1)
