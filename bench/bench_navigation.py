"""Navigation frames: the Rendered viewport's reduced-resolution frame time on the 256^3 phantom.

    .venv/bin/python bench/bench_navigation.py [--n 256] [--size 400] [--frames 12] [--fps 30]
        [--styles mida,dvr]

view_draw cannot run headless, so this times what it draws: FrameRenderer.draw + read_texture
(the read waits for the GPU) inside MIDA_RenderEngine.render (which has the GPU context) for a
SIZE x SIZE view at full resolution and at each navigation divisor (1/2, 1/3, 1/4 of the pixels
per axis), one orbit azimuth per frame, the same cameras at every divisor, after warm-up frames.
Then progressive.NavigationResolution, fed the full frames' times, names the divisor it would
draw to hold --fps. Prints a table; writes nothing else (out/bench/navigation_<d>.png, the
first camera at each divisor upscaled, for looking at).
"""

import argparse
import os
import statistics
import sys
import tempfile

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

from bench_render import load_addon, save_png, set_style, timed_orbit_frame, write_vdb  # noqa: E402
from phantom import make_phantom  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=256)
    parser.add_argument("--size", type=int, default=400)
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--styles", default="mida,dvr")
    parser.add_argument("--range", nargs=2, type=float, default=(1150.0, 3100.0))
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "bench"))
    args = parser.parse_args(argv)

    import bpy
    load_addon()
    from mida_paint.engine import frame, progressive, render_engine
    from mida_paint.operators import cli
    vdb_path = os.path.join(tempfile.mkdtemp(prefix="mida_nav_"), "phantom.vdb")
    write_vdb(vdb_path, make_phantom(args.n).astype(np.float32))
    obj = cli.new_volume_scene(vdb_path)
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = args.size
    scene.render.resolution_percentage = 100
    azimuths = [i * 360.0 / args.frames for i in range(args.frames)]
    times, pictures = {}, {}

    def timed_frames(engine, depsgraph):
        renderer = frame.FrameRenderer()
        for style in args.styles.split(","):
            set_style(obj.data, style, *args.range)
            for divisor in progressive.NAVIGATION_DIVISORS:
                small = progressive.reduced_size((args.size, args.size), divisor)
                for i, az in enumerate(azimuths[:args.warmup] + azimuths):
                    seconds, color = timed_orbit_frame(renderer, obj, az, small)
                    if i >= args.warmup:
                        times.setdefault((style, divisor), []).append(seconds)
                    if i == args.warmup:
                        pictures[(style, divisor)] = color

    render_engine.MIDA_RenderEngine.render = timed_frames
    cli.place_orbit_camera(obj, azimuths[0], 20.0)
    bpy.ops.render.render()
    os.makedirs(args.out, exist_ok=True)
    print(f"{args.n}^3 phantom, {args.size}x{args.size} view, {args.frames} frames per row (medians, ms)")
    print("style  divisor  pixels    frame ms   chosen for", args.fps, "FPS")
    for style in args.styles.split(","):
        nav = progressive.NavigationResolution(history=args.frames)
        for seconds in times[(style, 1)]:
            nav.record(seconds, 1)
        first = nav.divisor(args.fps)              # from the full frames alone
        for seconds in times[(style, first)]:
            nav.record(seconds, first)             # then corrected by the frames it drew
        chosen = nav.divisor(args.fps)
        for divisor in progressive.NAVIGATION_DIVISORS:
            small = progressive.reduced_size((args.size, args.size), divisor)
            median = statistics.median(times[(style, divisor)]) * 1e3
            mark = " <-" if divisor == chosen else ""
            print(f"{style:6s} 1/{divisor}      {small[0]}x{small[1]:<4d}  {median:8.1f}{mark}")
            up = pictures[(style, divisor)].repeat(divisor, 0).repeat(divisor, 1)[:args.size, :args.size]
            save_png(os.path.join(args.out, f"navigation_{style}_{divisor}.png"), up)


if __name__ == "__main__":
    main()
