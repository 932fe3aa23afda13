"""Bricking: what reading each sample from its brick costs, and a volume beyond one texture.

    .venv/bin/python bench/bench_bricks.py [--n 256] [--size 400] [--frames 8] [--rounds 2]
        [--limits-mb 0,24,12,7] [--format R32F] [--style mida] [--vdb FILE]

The engine's own frame work (FrameRenderer.draw + read_texture, the read waits for the GPU) inside
MIDA_RenderEngine.render, on the phantom of bench/phantom.py (or --vdb), SIZE x SIZE, orbit
cameras (one azimuth a frame), for each Largest Volume Texture limit (0: the volume's one
texture; otherwise the limit in MiB, so the volume is split into bricks, volume/bricks.py).
Limits are timed in blocks (a change of plan uploads the bricks again), rounds rotate their
order; the first frame of each block, which uploads, is timed apart. Also prints the largest
difference of each configuration's first picture from the one-texture picture. Prints a table;
writes out/bench/bricks_<limit>.png.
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
    parser.add_argument("--vdb", default="", help="render this .vdb instead of the n^3 phantom")
    parser.add_argument("--size", type=int, default=400)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--limits-mb", default="0,33,12,9")
    parser.add_argument("--format", default="R32F", choices=("R16F", "R32F"))
    parser.add_argument("--style", default="mida")
    parser.add_argument("--range", nargs=2, type=float, default=(1150.0, 3100.0))
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "bench"))
    args = parser.parse_args(argv)

    import bpy
    load_addon()
    from mida_paint.engine import frame, render_engine, status, volume_bricks, volume_cache
    from mida_paint.operators import cli
    vdb_path = args.vdb
    if not vdb_path:
        vdb_path = os.path.join(tempfile.mkdtemp(prefix="mida_bricks_"), "phantom.vdb")
        write_vdb(vdb_path, make_phantom(args.n).astype(np.float32))
    obj = cli.new_volume_scene(vdb_path)
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = args.size
    scene.render.resolution_percentage = 100
    scene.mida.texture_format = args.format
    set_style(obj.data, args.style, *args.range)
    limits = [int(x) for x in args.limits_mb.split(",")]
    azimuths = [i * 360.0 / args.frames for i in range(args.frames)]
    times, first_frames, pictures, plans = {}, {}, {}, {}
    size = (args.size, args.size)

    def draw(renderer, azimuth):
        return timed_orbit_frame(renderer, obj, azimuth, size)

    def timed_frames(engine, depsgraph):
        renderer = frame.FrameRenderer()
        for rnd in range(args.rounds):
            order = limits[rnd % len(limits):] + limits[:rnd % len(limits)]
            for limit in order:
                volume_cache.set_limits(texture_bytes=(limit << 20) if limit else 1 << 40)
                seconds, color = draw(renderer, azimuths[0])      # uploads the bricks
                first_frames.setdefault(limit, []).append(seconds)
                pictures.setdefault(limit, color)
                entry = volume_cache.get(vdb_path)
                plans[limit] = (volume_bricks.plan_for(entry, args.format), entry.grid.shape,
                                status.note_for(obj.name))
                for azimuth in azimuths:
                    times.setdefault(limit, []).append(draw(renderer, azimuth)[0])

    render_engine.MIDA_RenderEngine.render = timed_frames
    cli.place_orbit_camera(obj, azimuths[0], 20.0)
    bpy.ops.render.render()
    os.makedirs(args.out, exist_ok=True)
    base = statistics.median(times[limits[0]])
    print(f"{vdb_path}, {args.format}, style {args.style}, {args.size}x{args.size}, "
          f"{args.rounds} rounds x {args.frames} frames (medians)")
    print("| limit MiB | voxels | bricks | brick stride | frame ms | x first row | first frame s | max |diff| vs first row |")
    print("|---:|---|---:|---|---:|---:|---:|---:|")
    for limit in limits:
        plan, shape, _ = plans[limit]
        median = statistics.median(times[limit]) * 1e3
        diff = float(np.abs(pictures[limit] - pictures[limits[0]]).max())
        print(f"| {limit or 'one texture'} | {' x '.join(map(str, shape))} | {plan.count} | "
              f"{' x '.join(map(str, plan.stride))} | {median:.1f} | {median / (base * 1e3):.2f} | "
              f"{statistics.median(first_frames[limit]):.2f} | {diff:.2e} |")
        save_png(os.path.join(args.out, f"bricks_{limit}.png"), pictures[limit])
    for limit in limits:
        if plans[limit][2]:
            print(f"note at {limit} MiB: {plans[limit][2]}")


if __name__ == "__main__":
    main()
