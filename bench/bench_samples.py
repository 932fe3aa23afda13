"""Render samples against jitter grain and time, on the demo scan (out/demo.blend, `./mida demo`).

    .venv/bin/python bench/bench_samples.py [--blend out/demo.blend] [--size 400] [--samples 1,4,8,16]
        [--sample-rate R]

For each sample count the still is rendered twice, at two frame numbers (each frame has its own
jitter seeds; the turntable's keyframes are cleared so that nothing else changes), and
the grain is the standard deviation of the difference of the two renders over the pixels the
volume covers, divided by sqrt(2): the noise of one render, in 8-bit display levels of the
premultiplied RGB. Writes out/bench/samples_<n>.png (what to look at) and prints a table with
the median render() time of the two.

    .venv/bin/python bench/bench_samples.py --speed [--root TREE] [--n 128] [--size 400] [--samples 8]
        [--repeats 5] [--vdb PATH] [--mesh] [--look]

The cost of a final render's sample accumulation: the bench phantom (bench/phantom.py, n^3, as
float32 .vdb), MIDA outside and inside styles with one envelope ball, render_samples 8, one
bpy.ops.render.render() after another, alternating without and with all four passes (Inside Only,
Outside Only, Inside Mask, Envelope), after a warm-up of each; --mesh adds a half-transparent
sphere through the volume (its opaque depth and peeled layers). --root loads the add-on from another
tree (an older commit's worktree), so the same script times both: run it against each tree in
turn, alternating, and compare the medians. Prints one JSON line.
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

from bench_render import load_addon  # noqa: E402


def render(scene, frame, samples):
    import bpy
    from mida_paint.engine import render_engine
    frames = []
    hook = lambda color, depth: frames.append(color.copy())     # noqa: E731
    render_engine.CAPTURE_HOOKS.append(hook)
    try:
        scene.frame_current = frame        # frame_set would evaluate the turntable's animation
        scene.mida.render_samples = samples
        started = time.perf_counter()
        bpy.ops.render.render()
        return frames[-1], time.perf_counter() - started
    finally:
        render_engine.CAPTURE_HOOKS.remove(hook)


def save_png(path, rgba):
    import bpy
    h, w, _ = rgba.shape
    image = bpy.data.images.new(os.path.basename(path), w, h, alpha=True, float_buffer=True)
    image.pixels.foreach_set(np.clip(rgba, 0, 1).astype(np.float32).ravel())
    image.filepath_raw = path
    image.file_format = 'PNG'
    image.save()
    bpy.data.images.remove(image)


def load_tree(root):
    """Import the add-on tree at root as the package mida_paint and register it, with that tree's own
    loader (tools/mida_cli.py: unregistered at exit, so nothing GPU is left for Blender's leak check)."""
    sys.path.insert(0, os.path.join(root, "tools"))
    import mida_cli
    module = mida_cli.load_addon()
    module.register()
    return module


def cpu_band_means(engine, snaps, view, proj, full_size, band, samples):
    """The band loop of before the accumulation on the GPU (2defb0c): every sample a FrameRenderer.draw
    with its meshes rasterised again, read back, averaged in numpy (progressive.SampleMean)."""
    from mida_paint.engine import frame, progressive, render_engine
    renderer = render_engine.final_renderer()
    out = {}
    for slot, snap in snaps.items():
        mean = progressive.SampleMean()
        for index in range(max(1, int(samples))):
            if index and engine.test_break():
                break
            renderer._layers = None
            view_k = frame.FrameView(view, proj, full_size, band, proj @ view, sample=index)
            color, depth = renderer.draw(snap, view_k, engine._report_volume)
            mean.add(frame.read_texture(color, 4), frame.read_texture(depth, 1) if index == 0 else None)
        out[slot] = (mean.color, mean.depth if slot is None else None)
    return out


def speed(args):
    """Medians of render() with and without passes, alternating (see the module's doc)."""
    import json
    import tempfile
    import bpy
    from phantom import make_phantom
    load_tree(os.path.abspath(args.root))
    from mida_paint.engine import volume_cache
    from mida_paint.operators import cli, envelope_ops
    from mida_paint.volume import vdb
    with tempfile.TemporaryDirectory() as folder:
        path = args.vdb
        if path is None:
            path = os.path.join(folder, f"phantom{args.n}.vdb")
            values = make_phantom(args.n).astype(np.float32)
            vdb.write_dense(volume_cache.bundled_openvdb(), path, values, (1.0, 1.0, 1.0),
                            background=float(values.min()) - 1.0)
        obj = cli.new_volume_scene(path)
        scene = bpy.context.scene
        scene.render.resolution_x = scene.render.resolution_y = args.size
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        scene.mida.use_jitter = True
        scene.mida.render_samples = args.samples
        settings = obj.data.mida
        settings.ranges_initialized = True
        for region, (low, high, color) in ((settings.outside, (900.0, 2600.0, (0.9, 0.8, 0.7))),
                                           (settings.inside, (1500.0, 3200.0, (1.0, 0.3, 0.2)))):
            region.mode = 'mida'
            region.range_low, region.range_high, region.base_color = low, high, color
        entry = cli.loaded_volume(obj)
        cli.place_orbit_camera(obj, 30.0, 20.0)
        # one envelope ball at the volume's centre, a third of its size across
        env = envelope_ops.ensure_envelope(obj)
        bpy.context.view_layer.update()
        centre = np.array(obj.matrix_world) @ entry.grid.index_to_object @ np.append(
            (np.array(entry.grid.shape) - 1) / 2.0, 1.0)
        ball = env.data.elements.new(type='BALL')
        from mathutils import Vector
        ball.co = env.matrix_world.inverted() @ Vector(centre[:3])
        ball.radius = (max(entry.grid.shape) / 3.0) / env.matrix_world.to_scale()[0]
        if args.mesh:
            # a half-transparent sphere through the volume: opaque depth and peeled layers per rasterisation
            bpy.ops.mesh.primitive_uv_sphere_add(radius=max(entry.grid.shape) / 4.0, location=centre[:3])
            material = bpy.data.materials.new("Glass")
            material.diffuse_color = (0.3, 0.6, 1.0, 0.4)
            bpy.context.active_object.data.materials.append(material)
        layer = scene.view_layers[0].mida

        def timed_render(with_passes):
            for toggle in ("use_pass_envelope", "use_pass_inside_mask", "use_pass_inside_only",
                           "use_pass_outside_only"):
                setattr(layer, toggle, with_passes)
            started = time.perf_counter()
            bpy.ops.render.render()
            return time.perf_counter() - started

        from mida_paint.engine import render_engine
        # a tree with the accumulation on the GPU also times its own per-sample path of before, in
        # the same process, interleaved (what the load on a shared machine cannot skew)
        kinds = [("plain", False, None), ("passes", True, None)]
        if hasattr(render_engine.MIDA_RenderEngine, "_band_means"):
            kinds += [("plain_cpu_mean", False, cpu_band_means), ("passes_cpu_mean", True, cpu_band_means)]
        new_path = render_engine.MIDA_RenderEngine.__dict__.get("_band_means")

        def timed(with_passes, band_means=None):
            render_engine.MIDA_RenderEngine._band_means = band_means or new_path
            try:
                return timed_render(with_passes)
            finally:
                if new_path is not None:
                    render_engine.MIDA_RenderEngine._band_means = new_path

        for _, with_passes, band_means in kinds:      # warm-up: shaders, volume upload, field bake
            timed(with_passes, band_means)
        if args.look:
            from mida_paint.engine import render_engine
            frames = []
            render_engine.CAPTURE_HOOKS.append(lambda color, depth: frames.append(color.copy()))
            render_engine.PASS_HOOKS.append(lambda extra: frames.extend(extra[n] for n in sorted(extra)))
            timed(True)
            os.makedirs(args.out, exist_ok=True)
            for number, image in enumerate(frames):
                rgba = image if image.shape[-1] == 4 else np.concatenate([np.repeat(image, 3, -1),
                                                                         np.ones_like(image)], -1)
                save_png(os.path.join(args.out, f"speed_{number}.png"), rgba)
            del render_engine.CAPTURE_HOOKS[-1], render_engine.PASS_HOOKS[-1]
        times = {name: [] for name, _, _ in kinds}
        for _ in range(args.repeats):
            for name, with_passes, band_means in kinds:
                times[name].append(timed(with_passes, band_means))
    print(json.dumps({"root": os.path.abspath(args.root), "n": args.n, "size": args.size, "mesh": args.mesh,
                      "samples": args.samples, "load": os.getloadavg()[0],
                      **{f"{k}_median_s": round(statistics.median(v), 4) for k, v in times.items()},
                      **{f"{k}_s": [round(t, 4) for t in v] for k, v in times.items()}}))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blend", default=os.path.join(ROOT, "out", "demo.blend"))
    parser.add_argument("--size", type=int, default=400)
    parser.add_argument("--samples", default="1,4,8,16")
    parser.add_argument("--sample-rate", type=float, default=None,
                        help="override the volumes' samples per voxel (the demo's 2; a new import's 1)")
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "bench"))
    parser.add_argument("--speed", action="store_true", help="time the accumulation instead (see above)")
    parser.add_argument("--root", default=ROOT, help="--speed: the add-on tree to load")
    parser.add_argument("--n", type=int, default=128, help="--speed: the phantom's edge in voxels")
    parser.add_argument("--vdb", default=None, help="--speed: a .vdb instead of the phantom")
    parser.add_argument("--repeats", type=int, default=5, help="--speed: renders of each kind")
    parser.add_argument("--mesh", action="store_true", help="--speed: a half-transparent sphere through the volume")
    parser.add_argument("--look", action="store_true", help="--speed: save the frame and passes as PNGs in --out")
    args = parser.parse_args(argv)
    if args.speed:
        args.samples = int(args.samples) if args.samples.isdigit() else 8
        return speed(args)
    import bpy
    load_addon()
    bpy.ops.wm.open_mainfile(filepath=args.blend)
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = args.size
    scene.render.resolution_percentage = 100
    scene.mida.use_jitter = True
    for datablock in (*bpy.data.objects, *bpy.data.volumes, *bpy.data.cameras):
        datablock.animation_data_clear()     # the turntable: only the jitter seed may change
    if args.sample_rate is not None:
        for volume in bpy.data.volumes:
            volume.mida.sample_rate = args.sample_rate
    os.makedirs(args.out, exist_ok=True)
    render(scene, 1, 1)      # warm-up: shaders, volume upload
    print(f"{args.size}x{args.size}, {os.path.basename(args.blend)}")
    print("samples  grain (8-bit levels, p50 / p99 of |a - b| / sqrt 2, std)   render s")
    for samples in (int(s) for s in args.samples.split(",")):
        a, time_a = render(scene, 1, samples)
        b, time_b = render(scene, 2, samples)
        covered = np.maximum(a[..., 3], b[..., 3]) > 0.02
        diff = (a[..., :3] - b[..., :3])[covered] * 255.0 / np.sqrt(2.0)
        save_png(os.path.join(args.out, f"samples_{samples}.png"), a)
        # a 3x nearest-neighbour blow-up of the centre, where grain would show
        h, w, _ = a.shape
        crop = a[h // 2 - h // 6:h // 2 + h // 6, w // 2 - w // 6:w // 2 + w // 6]
        save_png(os.path.join(args.out, f"samples_{samples}_crop3x.png"), crop.repeat(3, 0).repeat(3, 1))
        print(f"{samples:7d}  {np.median(np.abs(diff)):6.2f} / {np.quantile(np.abs(diff), 0.99):6.2f}  "
              f"std {diff.std():6.3f}        {statistics.median((time_a, time_b)):.2f}")


if __name__ == "__main__":
    main()
