"""Render samples against jitter grain and time, on the demo scan (out/demo.blend, `./mida demo`).

    .venv/bin/python bench/bench_samples.py [--blend out/demo.blend] [--size 400] [--samples 1,4,8,16]
        [--sample-rate R]

For each sample count the still is rendered twice, at two frame numbers (each frame has its own
jitter seeds; the turntable's keyframes are cleared so that nothing else changes), and
the grain is the standard deviation of the difference of the two renders over the pixels the
volume covers, divided by sqrt(2): the noise of one render, in 8-bit display levels of the
premultiplied RGB. Writes out/bench/samples_<n>.png (what to look at) and prints a table with
the median render() time of the two.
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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blend", default=os.path.join(ROOT, "out", "demo.blend"))
    parser.add_argument("--size", type=int, default=400)
    parser.add_argument("--samples", default="1,4,8,16")
    parser.add_argument("--sample-rate", type=float, default=None,
                        help="override the volumes' samples per voxel (the demo's 2; a new import's 1)")
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "bench"))
    args = parser.parse_args(argv)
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
