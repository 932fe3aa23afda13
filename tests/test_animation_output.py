"""Animations in background mode, farm-style runs and the CLI's output formats.

Background renders (bpy.ops.render.render(animation=True), frame_set + render) must give the same
pixels as a single F12 of the frame, across runs and processes; uploads happen once per animation
unless the data changes; numbered .vdb sequences play frame by frame; outputs are what their
extension says and read back."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import helpers
from conftest import ROOT
from test_cli import png_pixels as _pixels
from test_gpu_vs_reference import assert_close, smooth_random

SIZE = (40, 32)


def animated_scene(folder, frames=12, moving=True):
    """A volume with a two-ball envelope (ball 0 keyframed moving when `moving`), a keyframed
    range sweep and a turntable camera over `frames` frames."""
    import bpy
    from mida_paint.operators import flythrough_ops
    vdb = helpers.write_vdb(os.path.join(folder, "vol.vdb"), smooth_random((20, 18, 16), 4) * 1000.0)
    obj = helpers.add_volume(vdb, name="Head", low=250, high=900)
    obj.data.mida.inside.base_color = (1.0, 0.3, 0.2)
    obj.data.mida.inside.range_low = 500
    env = helpers.add_envelope(obj, [((6, 8, 8), 5.0), ((14, 10, 8), 4.0)], opacity=0.3)
    scene = helpers.setup_render(*SIZE, transparent=False, jitter=True)
    bpy.context.view_layer.objects.active = obj
    flythrough_ops.make_flythrough(bpy.context, 'TURNTABLE', 1, frames, elevation=20.0)
    flythrough_ops.make_style_sweep(bpy.context, region='OUTSIDE', from_preset='CURRENT', to_preset="CT Skin",
                                    frame_start=1, frames=frames)
    if moving:
        ball = env.data.elements[0]
        for frame, x in ((1, 4.0), (frames, 12.0)):
            ball.co.x = x
            ball.keyframe_insert("co", frame=frame)
    return scene, obj


def render_animation(scene, pattern):
    """bpy.ops.render.render(animation=True) to PNGs; returns the engine's float frames."""
    import bpy
    scene.render.image_settings.file_format = 'PNG'
    scene.render.filepath = str(pattern)
    with helpers.FrameCapture() as capture:
        bpy.ops.render.render(animation=True)
    return [color for color, _depth in capture.frames]


def test_twelve_frames_distinct_and_any_frame_alone_equal(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import volume_cache
    scene, _obj = animated_scene(str(tmp_path))
    before = dict(volume_cache.counters)
    frames = render_animation(scene, tmp_path / "anim_####")
    assert len(frames) == 12
    assert all(os.path.isfile(tmp_path / f"anim_{n:04d}.png") for n in range(1, 13))
    for a, b in zip(frames, frames[1:]):
        assert np.abs(a - b).mean() > 1e-3, "consecutive frames should differ (camera, range, element)"
    # the unchanged volume file: read and uploaded once for the whole animation
    assert volume_cache.counters["texture_uploads"] - before["texture_uploads"] == 1
    assert volume_cache.counters["loads"] - before["loads"] <= 1
    for n in (7, 1):
        scene.frame_set(n)
        alone, _ = helpers.render_frame()
        # Exact but for the envelope field's float rounding: the animation updates the bake
        # incrementally from the previous frame (engine/envelope_gpu.py), a lone frame bakes afresh
        # (one pixel differs by 3e-8 here); the written images are identical.
        assert np.abs(alone - frames[n - 1]).max() < 1e-6, f"frame {n} alone differs from frame {n} of the animation"
    scene.frame_set(7)
    scene.render.filepath = str(tmp_path / "still.png")
    bpy.ops.render.render(write_still=True)
    assert np.array_equal(_pixels(tmp_path / "still.png"), _pixels(tmp_path / "anim_0007.png"))


def test_static_envelope_is_baked_once_per_animation(empty_scene, tmp_path):
    from mida_paint.engine import envelope_gpu, volume_cache
    scene, _obj = animated_scene(str(tmp_path), frames=4, moving=False)
    render_animation(scene, tmp_path / "a_####")
    baked = list(envelope_gpu.cached().values())
    assert len(baked) == 1
    bakes, increments = baked[0].full_bakes, baked[0].increments
    uploads = volume_cache.counters["texture_uploads"]
    render_animation(scene, tmp_path / "b_####")
    assert list(envelope_gpu.cached().values())[0] is baked[0]
    assert (baked[0].full_bakes, baked[0].increments) == (bakes, increments)
    assert volume_cache.counters["texture_uploads"] == uploads


WORKER = """
import sys
sys.path.insert(0, {tests!r})
import conftest, bpy
conftest.mida_paint.register()
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
scene = bpy.context.scene
scene.frame_start, scene.frame_end = int(sys.argv[2]), int(sys.argv[3])
scene.render.filepath = sys.argv[4]
bpy.ops.render.render(animation=True)
"""


def test_frames_split_across_two_processes_equal_one_process(empty_scene, tmp_path):
    import bpy
    scene, _ = animated_scene(str(tmp_path), frames=6)
    scene.render.image_settings.file_format = 'PNG'
    blend = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), relative_remap=True)
    worker = tmp_path / "worker.py"
    worker.write_text(WORKER.format(tests=os.path.join(ROOT, "tests")))
    procs = [subprocess.Popen([sys.executable, str(worker), str(blend), str(s), str(e), str(tmp_path / "farm_####")],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for s, e in ((1, 3), (4, 6))]
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    render_animation(bpy.context.scene, tmp_path / "one_####")
    for proc in procs:
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, out[-2000:]
    for n in range(1, 7):
        assert np.array_equal(_pixels(tmp_path / f"farm_{n:04d}.png"), _pixels(tmp_path / f"one_{n:04d}.png")), n


def test_copied_blend_and_vdb_render_in_another_folder(empty_scene, tmp_path):
    import bpy
    first, second = tmp_path / "studio", tmp_path / "worker"
    first.mkdir()
    scene, obj = animated_scene(str(first), frames=3)
    bpy.ops.wm.save_as_mainfile(filepath=str(first / "shot.blend"), relative_remap=True)
    scene.frame_set(2)
    here, _ = helpers.render_frame()
    assert bpy.data.objects["Head"].data.filepath.startswith("//")
    shutil.copytree(first, second)
    os.remove(first / "vol.vdb")                 # the copy cannot read the studio's file
    bpy.ops.wm.open_mainfile(filepath=str(second / "shot.blend"))
    bpy.context.scene.frame_set(2)
    there, _ = helpers.render_frame()
    assert here[..., 3].max() > 0.5 and np.array_equal(here, there)


def test_missing_vdb_fails_its_volume_others_render(empty_scene, tmp_path, capsys):
    import bpy
    from mida_paint.engine import status
    from mida_paint.operators import cli
    good = helpers.write_vdb(tmp_path / "good.vdb", smooth_random((16, 16, 16), 1) * 1000.0)
    gone = helpers.write_vdb(tmp_path / "gone.vdb", smooth_random((16, 16, 16), 2) * 1000.0)
    helpers.add_volume(good, name="Good", low=200, high=900)
    lost = helpers.add_volume(gone, name="Lost", low=200, high=900)
    lost.location = (20, 0, 0)
    scene = helpers.setup_render(*SIZE, transparent=False)
    helpers.add_camera((18, -60, 8), target=(18, 8, 8))
    scene.frame_start, scene.frame_end = 1, 2
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "two.blend"))
    os.remove(gone)
    frames = render_animation(scene, tmp_path / "m_####")
    assert len(frames) == 2 and os.path.isfile(tmp_path / "m_0002.png")
    assert str(gone) in status.error_for("Lost")
    lost.hide_render = True
    alone, _ = helpers.render_frame()
    assert alone[..., :3].max() > 0.2 and np.array_equal(frames[-1], alone)    # the good volume, unchanged
    capsys.readouterr()
    code = cli.main(["render", str(tmp_path / "two.blend"), "-o", str(tmp_path / "cli.png")])
    err = capsys.readouterr().err
    assert code == 1 and str(gone) in err and len(err.strip().splitlines()) == 1
    assert not os.path.exists(tmp_path / "cli.png")


def frames_against_reference(obj, scene, frames, after_each=None):
    """Render each frame and compare it with the numpy reference of that frame; the frames' colours."""
    images = []
    for frame in frames:
        scene.frame_set(frame)
        color, _ = helpers.render_frame()
        reference, _ = helpers.reference_frame(obj, scene)
        assert_close(color, reference)
        images.append(color)
        assert after_each is None or after_each(), f"frame {frame}"
    return images


def test_sequence_frame_and_path_follow_blender(addon):
    from mida_paint.engine.volume_cache import sequence_frame, sequence_path
    assert [sequence_frame(f, 1, 3, 0, 'CLIP') for f in range(0, 5)] == [None, 1, 2, 3, None]
    assert [sequence_frame(f, 1, 3, 0, 'EXTEND') for f in range(0, 5)] == [1, 1, 2, 3, 3]
    assert [sequence_frame(f, 1, 3, 0, 'REPEAT') for f in range(1, 8)] == [1, 2, 3, 1, 2, 3, 1]
    assert [sequence_frame(f, 1, 3, 0, 'PING_PONG') for f in range(1, 8)] == [1, 2, 3, 2, 1, 2, 3]
    assert sequence_frame(12, 10, 5, 100, 'CLIP') == 103
    assert sequence_path("/a/b7/heart_0001.vdb", 12) == "/a/b7/heart_0012.vdb"
    assert sequence_path("/a/t2_frame9.vdb", 10) == "/a/t2_frame10.vdb"
    assert sequence_path("/a/static.vdb", 3) == "/a/static.vdb"


def test_numbered_vdb_sequence_plays_frame_by_frame(empty_scene, tmp_path):
    import bpy
    from mida_paint.engine import volume_cache
    for n in (1, 2, 3):
        helpers.write_vdb(tmp_path / f"beat_{n:04d}.vdb", smooth_random((16, 14, 12), 10 + n) * 1000.0)
    obj = helpers.add_volume(tmp_path / "beat_0001.vdb", name="Beat", low=300, high=800)
    volume = obj.data
    volume.is_sequence, volume.frame_start, volume.frame_duration, volume.sequence_mode = True, 1, 3, 'CLIP'
    scene = helpers.setup_render(32, 32)
    helpers.add_camera((8, -40, 6), target=(8, 7, 6))
    resident = lambda: len(volume_cache.resident_keys(str(tmp_path / "beat_0001.vdb")))    # noqa: E731
    images = frames_against_reference(obj, scene, (1, 2, 3),
                                      lambda: resident() <= volume_cache.SEQUENCE_FRAMES_RESIDENT)
    assert np.abs(images[0] - images[1]).mean() > 0.01 and np.abs(images[1] - images[2]).mean() > 0.01
    scene.frame_set(4)                               # past the Clip range: nothing, as in Blender
    color, _ = helpers.render_frame()
    assert color[..., 3].max() == 0.0


# -- CLI outputs -----------------------------------------------------------------------------

@pytest.fixture
def small_vdb(tmp_path, empty_scene):
    return str(helpers.write_vdb(tmp_path / "in.vdb", smooth_random((16, 14, 12), 5) * 1000.0))


def _cli(capsys, *args):
    from mida_paint.operators import cli
    capsys.readouterr()
    code = cli.main([str(a) for a in args])
    return code, capsys.readouterr().err


def _exr_parts(path):
    import bpy
    bpy.utils.expose_bundled_modules()
    import OpenImageIO as oiio
    image = oiio.ImageInput.open(str(path))
    parts, n = {}, 0
    while image.seek_subimage(n, 0):
        spec = image.spec()
        pixels = image.read_image(n, 0, 0, spec.nchannels, 'float')
        for c, name in enumerate(spec.channelnames):
            parts[name] = pixels[::-1, :, c]          # OIIO rows top-down; the engine's bottom-up
        n += 1
    image.close()
    return parts


def test_each_cli_format_round_trips(small_vdb, tmp_path, capsys):
    out = tmp_path / "out"
    with helpers.FrameCapture() as capture:
        for name in ("a.png", "a.jpg", "a.tif", "a.exr"):
            code, err = _cli(capsys, "render", small_vdb, "-o", out / name, "--size", 40, 30)
            assert code == 0, err
        code, err = _cli(capsys, "render", small_vdb, "-o", out / "layers.exr", "--multilayer", "--size", 40, 30)
        assert code == 0, err
    color, depth = capture.frames[-1]
    png = _pixels(out / "a.png")[..., :3]
    assert png.shape == (30, 40, 3) and png.max() > 0.3
    assert np.array_equal(_pixels(out / "a.tif")[..., :3], png)              # both 8-bit display values
    assert np.abs(_pixels(out / "a.jpg")[..., :3] - png).mean() < 0.03       # lossy, close
    with open(out / "a.jpg", "rb") as f:
        assert f.read(2) == b"\xff\xd8"                                        # JPEG data, not PNG
    exr = _exr_parts(out / "a.exr")
    rgb = np.dstack([exr[c] for c in "RGB"])
    assert np.allclose(rgb, color[..., :3], atol=2e-3, rtol=2e-3)            # scene-linear, half floats
    layers = _exr_parts(out / "layers.exr")
    assert {"ViewLayer.Combined.R", "ViewLayer.Combined.A", "ViewLayer.Depth.Z"} <= set(layers)
    hit = depth < 1e3
    assert hit.mean() > 0.2
    assert np.allclose(layers["ViewLayer.Depth.Z"][hit], depth[hit], rtol=2e-3)
    assert np.allclose(layers["ViewLayer.Combined.G"], color[..., 1], atol=2e-3, rtol=2e-3)


def test_unknown_extension_refused_in_one_line(small_vdb, tmp_path, capsys):
    for args in (["-o", tmp_path / "x.gif"], ["-o", tmp_path / "x.png", "--video"],
                 ["-o", tmp_path / "x.png", "--multilayer"]):
        code, err = _cli(capsys, "render", small_vdb, *args, "--size", 8, 8)
        assert code == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "unknown output extension '.gif'" in _cli(capsys, "render", small_vdb, "-o", tmp_path / "x.gif")[1]
    assert sorted(os.listdir(tmp_path)) == ["in.vdb"]


def test_video_has_its_frames(small_vdb, tmp_path, capsys):
    import bpy
    code, err = _cli(capsys, "render", small_vdb, "-o", tmp_path / "turn.mp4", "--turntable", 6, "--size", 32, 24,
                     "--save-blend", tmp_path / "turn.blend")
    assert code == 0, err
    clip = bpy.data.movieclips.load(str(tmp_path / "turn.mp4"))
    assert (clip.frame_duration, tuple(clip.size)) == (6, (32, 24))
    with open(tmp_path / "turn.mp4", "rb") as f:
        assert f.read(12)[4:8] == b"ftyp"
    # the saved .blend's own output settings (video, relative path) when rendered without -o
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "turn.blend"))
    scene = bpy.context.scene
    scene.frame_end = 3
    scene.render.filepath = "//movie_"
    bpy.ops.wm.save_mainfile()
    code, err = _cli(capsys, "render", tmp_path / "turn.blend")
    assert code == 0, err
    clip = bpy.data.movieclips.load(str(tmp_path / "movie_0001-0003.mp4"))
    assert clip.frame_duration == 3
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".part")]


def test_keyframed_transform_sampling_styles_and_2d_envelope_match_the_reference(empty_scene, tmp_path):
    """Each frame of an animation of the volume's transform, its sample rate, the inside style and a
    2D envelope stroke is the numpy reference of that frame."""
    vdb = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 12), 7) * 1000.0)
    obj = helpers.add_volume(vdb, low=250, high=850)
    inside = obj.data.mida.inside
    inside.range_low, inside.base_color = 550, (1.0, 0.4, 0.2)
    scene = helpers.setup_render(32, 32)
    helpers.add_camera((8, -45, 6), target=(8, 8, 6))
    stroke = scene.mida.screen_strokes.add()
    stroke.location = (0.5, 0.5)
    keys = {1: ((0.0, 0.0, 0.0), 1.0, -1.0, 0.1), 3: ((2.0, 0.0, 1.0), 2.0, 0.5, 0.3)}
    for frame, (location, rate, gamma, radius) in keys.items():
        obj.location, obj.data.mida.sample_rate, inside.gamma, stroke.radius = location, rate, gamma, radius
        obj.keyframe_insert("location", frame=frame)
        obj.data.mida.keyframe_insert("sample_rate", frame=frame)
        inside.keyframe_insert("gamma", frame=frame)
        stroke.keyframe_insert("radius", frame=frame)
    images = frames_against_reference(obj, scene, (1, 2, 3))
    assert np.abs(images[0] - images[2]).mean() > 0.01


def test_a_video_that_does_not_read_back_leaves_nothing(small_vdb, tmp_path, capsys, monkeypatch):
    from mida_paint.operators import cli
    real = cli._video_check
    monkeypatch.setattr(cli, "_video_check", lambda expected, count: real(expected, count + 1))
    code, err = _cli(capsys, "render", small_vdb, "-o", tmp_path / "made" / "v.mp4", "--turntable", 3,
                     "--size", 16, 16)
    errors = [line for line in err.splitlines() if line.startswith("mida_paint: error")]
    assert code == 1 and len(errors) == 1 and "holds 3 frames, expected 4" in errors[0]
    assert [line for line in err.splitlines() if " done " in line] == [
        f"mida_paint: frame {n} done ({n}/3)" for n in (1, 2, 3)]       # progress, a line a frame
    assert sorted(os.listdir(tmp_path)) == ["in.vdb"]      # no video, no temporary file, no folder it made
