"""Sample accumulation on the GPU (FrameRenderer.accumulate): a final render's band averages its
jittered samples in float targets, each pass variant in its own, and reads each back once.

The truth here is the samples themselves: each drawn alone as a one-sample frame (by a renderer of
its own, so nothing is shared with the accumulation) and averaged by numpy in float64."""

import gc
import sys

import numpy as np

import helpers
from test_meshes import add_cube
from test_passes import PASS_NAMES, PassCapture, enable_passes, volume_scene

from mida_paint.engine import frame, meshes, passes, progressive, render_engine

W, H = 48, 40
SAMPLES = 5


def scene_with_passes_and_meshes(tmp_path):
    """The passes' volume and envelope, a half-transparent cube (peeled layers) through the volume
    and an opaque one at its edge, jittered."""
    obj, scene = volume_scene(tmp_path)
    add_cube((0.1, 0.0, 0.1), 0.6, (0.2, 0.6, 1.0, 0.4))
    add_cube((0.6, 0.5, -0.3), 0.3, (1.0, 0.8, 0.2, 1.0))
    scene.mida.use_jitter = True
    scene.mida.render_samples = SAMPLES
    enable_passes(scene)
    return obj, scene


def render_all():
    """(combined, depth, {pass: array}) of one final render."""
    with PassCapture() as cap, helpers.FrameCapture() as frames:
        import bpy
        bpy.ops.render.render()
    color, depth = frames.frames[-1]
    return color, depth, cap.frames[-1]


def samples_drawn_alone(monkeypatch, count):
    """{None: the frame's, variant: the variant's} lists of count (colour, depth) arrays: sample
    index k drawn as a one-sample frame by a new FrameRenderer each, inside a render's GPU context."""
    import bpy
    from mida_paint.engine import snapshot
    drawn = {}

    def fake_render(engine, depsgraph):
        scene = depsgraph.scene
        full, rect = render_engine.render_rect(scene.render)
        view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
        snap = snapshot.take(depsgraph)
        snaps = {None: snap, **{which: passes.variant(snap, which) for which in set(passes.VARIANT_OF.values())}}
        for slot, snap_of in snaps.items():
            drawn[slot] = []
            for index in range(count):
                view_k = frame.FrameView(view, proj, full, rect, proj @ view, sample=index)
                color, depth = frame.FrameRenderer().draw(snap_of, view_k, lambda *a: None)
                drawn[slot].append((frame.read_texture(color, 4), frame.read_texture(depth, 1)[..., 0]))

    with monkeypatch.context() as patch:
        patch.setattr(render_engine.MIDA_RenderEngine, "render", fake_render)
        bpy.ops.render.render()
    return drawn


def test_accumulated_frame_and_passes_equal_the_mean_of_their_samples(empty_scene, tmp_path, monkeypatch):
    obj, scene = scene_with_passes_and_meshes(tmp_path)
    combined, depth, extra = render_all()
    assert set(extra) == set(PASS_NAMES)
    drawn = samples_drawn_alone(monkeypatch, SAMPLES)

    def mean(slot):
        return np.mean([color for color, _ in drawn[slot]], axis=0, dtype=np.float64)

    frame_samples = np.array([color for color, _ in drawn[None]])
    # the samples are different pictures (their own jitter seeds), so the mean is not any one of them
    assert min(np.abs(frame_samples[i] - frame_samples[j]).max()
               for i in range(SAMPLES) for j in range(i)) > 4 / 255
    assert combined[..., 3].max() > 0.3 and np.abs(combined - frame_samples[0]).max() > 4 / 255
    # within float32 rounding of the float64 mean (on llvmpipe the running mean is the CPU's, bit for bit)
    assert np.abs(combined - mean(None)).max() < 2e-6
    # and of the CPU running mean final renders used before (progressive.SampleMean: 0 here on llvmpipe)
    twin = progressive.SampleMean()
    for color, _ in drawn[None]:
        twin.add(color)
    assert np.abs(combined - twin.color).max() < 2e-7
    assert np.array_equal(depth, drawn[None][0][1])          # the first sample's depth
    assert np.abs(extra["Inside Only"] - mean("inside")).max() < 2e-6
    assert np.abs(extra["Outside Only"] - mean("outside")).max() < 2e-6
    assert np.abs(extra["Inside Mask"][..., 0] - mean("inside")[..., 3]).max() < 2e-6
    assert np.abs(extra["Envelope"][..., 0] - mean("envelope")[..., 3]).max() < 2e-6
    for name in PASS_NAMES:
        assert extra[name].max() > 0.2, f"{name} should show something"

    # one sample: the frame is its sample 0 exactly
    scene.mida.render_samples = 1
    one, one_depth, one_extra = render_all()
    assert np.array_equal(one, frame_samples[0]) and np.array_equal(one_depth, drawn[None][0][1])
    assert np.array_equal(one_extra["Outside Only"], drawn["outside"][0][0])


def test_meshes_are_rasterised_once_per_band(empty_scene, tmp_path, monkeypatch):
    """The samples of a band share its mesh layers (the meshes do not depend on the jitter), and the
    pass variants share their holdouts' layers: two rasterisations a band with passes, one
    without, whatever the sample count."""
    obj, scene = scene_with_passes_and_meshes(tmp_path)
    calls = []
    rasterize = meshes.rasterize
    monkeypatch.setattr(meshes, "rasterize", lambda *args: calls.append(args[5]) or rasterize(*args))
    draws = []
    draw = frame.FrameRenderer.draw
    monkeypatch.setattr(frame.FrameRenderer, "draw", lambda self, *a: draws.append(a[1].rect) or draw(self, *a))
    with_passes, _, _ = render_all()
    assert len(draws) == 4 * SAMPLES and len(calls) == 2         # the frame's meshes, the variants' holdouts
    calls.clear()
    monkeypatch.setattr(render_engine, "BAND_PIXELS", 16 * W)   # bands of 16, 16 and 8 rows
    banded, _, _ = render_all()
    assert calls == [(0, 0, W, 16)] * 2 + [(0, 16, W, 16)] * 2 + [(0, 32, W, 8)] * 2
    assert np.array_equal(banded, with_passes)
    enable_passes(scene, ())
    calls.clear()
    alone, _, _ = render_all()
    assert len(calls) == 3 and np.array_equal(alone, with_passes)


def test_the_gpu_running_mean_of_many_samples(empty_scene, monkeypatch):
    """add_sample over 300 random samples (a cinematic render's count) against numpy's float64 mean:
    float32 rounding only; the first sample's depth is kept; a new index 0 starts again."""
    import bpy
    import gpu
    rng = np.random.default_rng(19)
    colors = rng.random((300, 6, 10, 4)).astype(np.float32) * np.float32(1.5)
    depths = rng.random((2, 6, 10)).astype(np.float32)
    found = {}

    def texture(values):
        return gpu.types.GPUTexture((values.shape[1], values.shape[0]), format='RGBA32F' if values.ndim == 3
                                    else 'R32F', data=gpu.types.Buffer('FLOAT', values.size, values.ravel()))

    def fake_render(engine, depsgraph):
        renderer = frame.FrameRenderer()
        for index, color in enumerate(colors):
            count = renderer.add_sample("test", texture(color), texture(depths[min(index, 1)]), index)
        mean, depth = renderer.mean_of("test", 10, 6)
        found["mean"], found["depth"], found["count"] = frame.read_texture(mean, 4), frame.read_texture(depth, 1), count
        renderer.add_sample("test", texture(colors[7]), texture(depths[1]), 0)
        found["again"] = frame.read_texture(renderer.mean_of("test", 10, 6)[0], 4)

    monkeypatch.setattr(render_engine.MIDA_RenderEngine, "render", fake_render)
    helpers.setup_render(10, 6)
    helpers.add_camera((0.0, -3.0, 0.0))
    bpy.ops.render.render()
    assert found["count"] == 300
    error = np.abs(found["mean"] - colors.mean(axis=0, dtype=np.float64)).max()
    assert error < 1e-5, error
    assert np.array_equal(found["depth"][..., 0], depths[0])
    assert np.array_equal(found["again"], colors[7])


def test_release_frees_the_accumulation_targets(empty_scene, tmp_path):
    obj, scene = scene_with_passes_and_meshes(tmp_path)
    render_all()
    renderer = render_engine.final_renderer()
    held = [t for means in renderer._accumulations.values() for t in means[:3]]
    assert len(renderer._accumulations) == 4 and renderer._layers is not None      # the frame and 3 variants
    # GPUTexture takes no weak reference: count the references against an object only a list holds
    alone = [object()]
    only_listed = [sys.getrefcount(o) for o in alone][0]
    assert all(count == only_listed + 1 for count in [sys.getrefcount(t) for t in held])     # the renderer's
    render_engine.release_gpu_resources()
    gc.collect()
    assert renderer._accumulations == {} and renderer._layers is None and renderer._targets == {}
    assert [sys.getrefcount(t) for t in held] == [only_listed] * len(held)     # freed with the list


def test_a_cancelled_accumulation_stops_between_samples(empty_scene, tmp_path, monkeypatch):
    """should_stop (a cancelled render's test_break) is asked before each sample after the first:
    the mean is of the samples drawn, and says how many."""
    import bpy
    from mida_paint.engine import snapshot
    scene_with_passes_and_meshes(tmp_path)
    drawn, found = [], {}
    draw = frame.FrameRenderer.draw
    monkeypatch.setattr(frame.FrameRenderer, "draw", lambda self, snap, view, rep: drawn.append(
        view.sample) or draw(self, snap, view, rep))

    def fake_render(engine, depsgraph):
        full, rect = render_engine.render_rect(depsgraph.scene.render)
        view, proj = snapshot.camera_matrices(depsgraph, depsgraph.scene.camera, *full)
        snap = snapshot.take(depsgraph)
        frame_view = frame.FrameView(view, proj, full, rect, proj @ view)
        renderer = frame.FrameRenderer()
        color, _, found["count"] = renderer.accumulate(snap, frame_view, None, 5, lambda: len(drawn) >= 2)
        found["mean"] = frame.read_texture(color, 4)
        found["alone"] = [frame.read_texture(frame.FrameRenderer().draw(
            snap, frame.FrameView(view, proj, full, rect, proj @ view, sample=k), None)[0], 4) for k in (0, 1)]

    monkeypatch.setattr(render_engine.MIDA_RenderEngine, "render", fake_render)
    bpy.ops.render.render()
    assert found["count"] == 2 and drawn[:2] == [0, 1]
    twin = progressive.SampleMean()
    for color in found["alone"]:
        twin.add(color)
    assert np.abs(found["mean"] - twin.color).max() < 2e-7
    assert np.abs(found["alone"][0] - found["alone"][1]).max() > 4 / 255
