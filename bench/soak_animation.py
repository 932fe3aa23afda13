"""Soak: a long background animation of the demo scene with an envelope, logging per frame.

    .venv/bin/python bench/soak_animation.py [--frames 300] [--size 640 360] [--budget 300] [--no-doc]

The demo's MNI T1 scan (tools/fetch_demo_data.py), imported as examples/demo.py does, the
demo's cortex style and its three-ball window envelope, plus a fourth ball keyframed growing over
the whole shot (so the field is re-baked every frame), a turntable (mida.flythrough) and a
keyframed range sweep (cortex to white matter), rendered with one
bpy.ops.render.render(animation=True) to PNGs, as `blender -b -a` would. Each frame (render_post)
logs: wall time since the previous frame, the engine's render() time
(render_engine.last_frame_times), resident memory (VmRSS), the GPU textures Python holds (those the
engine's caches hold: volume textures, macro cells, baked fields, placeholders), and the volume cache's load/upload counters. Growth = least-squares slope of resident
memory and texture count after the first 10 frames.

The envelope MetaBall renders with the coarsest render resolution (as `mida render` does, see
the per-frame cost section of docs/benchmarks.md). If --frames would take longer than --budget
seconds (estimated from 3 warm-up frames), fewer frames are rendered and the report says so.
Afterwards --plain-frames frames of the same shot without the envelope give the demo scan's
per-frame ratio without one, and --crowd-frames frames with a new 200-ball envelope (one ball
moving) its ratio with the MetaBall render resolution ensure_envelope sets and the coarsest. Writes out/soak/soak_log.csv and the <!-- soak_animation --> section of docs/benchmarks.md.
"""

import argparse
import datetime
import os
import statistics
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)
sys.path.insert(0, os.path.join(ROOT, "examples"))
sys.path.insert(0, os.path.join(ROOT, "tools"))

import bench_render as br  # noqa: E402

MARK = "soak_animation"


def resident_mib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def gpu_textures():
    """GPU textures the engine's caches hold: volume textures and macro cells, baked envelope
    fields (field, cells, per-slice ranges), placeholders. (GPUTexture objects are not tracked
    by Python's garbage collector, so the caches are walked.)"""
    import gpu
    from mida_paint.engine import envelope_gpu, frame, volume_cache
    count = 0
    for entry in list(volume_cache._entries.values()):
        count += len(entry.textures) + (entry.cells_texture is not None)
    for baked in envelope_gpu.cached().values():
        count += sum(isinstance(v, gpu.types.GPUTexture) for v in vars(baked).values())
    return count + len(frame._placeholders)


def build(args, out):
    import bpy
    import demo
    import fetch_demo_data
    from mida_paint.operators import cli, flythrough_ops
    (nifti,) = fetch_demo_data.fetch()
    obj = demo.import_scan(nifti, os.path.join(out, "soak.blend"))
    demo.build_scene(obj)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = args.size
    scene.mida.render_samples = 1  # one jittered sample a pixel, as the figures in docs/benchmarks.md were measured
    cam = cli.place_orbit_camera(obj, demo.STILL_AZIMUTH, demo.ELEVATION, name="Window Camera")
    demo.add_window_envelope(obj, cam)
    env = obj.data.mida.envelope
    grow = env.data.elements.new(type='BALL')
    grow.co = env.data.elements[0].co
    for frame, radius in ((1, 0.2 * env.data.elements[0].radius), (args.frames, 1.5 * env.data.elements[0].radius)):
        grow.radius = radius
        grow.keyframe_insert("radius", frame=frame)
    env.data.render_resolution = env.data.bl_rna.properties["render_resolution"].hard_max
    bpy.context.view_layer.objects.active = obj
    flythrough_ops.make_flythrough(bpy.context, 'TURNTABLE', 1, args.frames, volume=obj.name,
                                   elevation=demo.ELEVATION, start_angle=demo.STILL_AZIMUTH, fov=24.0)
    style = obj.data.mida.outside
    for frame, values in ((1, demo.CORTEX_STYLE), (args.frames, demo.WHITE_MATTER_STYLE)):
        style.range_low, style.range_high = values["range_low"], values["range_high"]
        style.keyframe_insert("range_low", frame=frame)
        style.keyframe_insert("range_high", frame=frame)
    obj.hide_viewport = True        # as `mida render` in background: Blender loads no copy of the grid
    return scene


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", nargs=2, type=int, default=(640, 360))
    ap.add_argument("--budget", type=float, default=300.0, help="seconds for the timed animation")
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "soak"))
    ap.add_argument("--doc", default=br.DOC)
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--crowd-elements", type=int, default=200, help="afterwards: a new envelope of this many balls "
                    "inside the brain, one moving, with both MetaBall render resolutions (0: none)")
    ap.add_argument("--crowd-frames", type=int, default=24)
    ap.add_argument("--plain-frames", type=int, default=60, help="frames of the same shot without the envelope "
                    "afterwards (0: none)")
    args = ap.parse_args(argv)
    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    os.makedirs(args.out, exist_ok=True)
    br.load_addon()
    import bpy
    bpy.context.preferences.filepaths.save_version = 0
    scene = build(args, args.out)
    scene.render.image_settings.file_format = 'PNG'
    scene.render.filepath = os.path.join(args.out, "frames", "soak_")

    # warm-up (shader variants, texture upload, first bake): frames 1-3, also the time estimate
    scene.frame_start, scene.frame_end = 1, 3
    t0 = time.perf_counter()
    bpy.ops.render.render(animation=True)
    per_frame = (time.perf_counter() - t0) / 3
    frames = max(10, min(args.frames, int(args.budget / max(per_frame, 1e-3))))
    print(f"soak: {per_frame:.2f} s a warm-up frame; rendering {frames} of {args.frames} frames", flush=True)

    log, total = animate(scene, frames)
    with open(os.path.join(args.out, "soak_log.csv"), "w") as f:
        keys = list(log[0])
        f.write(",".join(keys) + "\n")
        for r in log:
            f.write(",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + "\n")
    summary = summarise(log, total)
    for k, v in summary.items():
        print(f"soak: {k}: {v}")
    plain = None
    if args.plain_frames:
        # the same shot without the envelope: the demo scan's per-frame ratio with and without one
        volume = next(o for o in scene.objects if o.type == 'VOLUME')
        volume.data.mida.envelope = None
        plain_log, plain_total = animate(scene, min(args.plain_frames, frames), quiet=True)
        plain = summarise(plain_log, plain_total)
        print(f"soak: without envelope: {plain['frames']} frames, frame {plain['frame_median_s'] * 1e3:.0f} ms, "
              f"engine {plain['engine_median_s'] * 1e3:.0f} ms, ratio {plain['ratio']:.2f}")
    crowd = crowd_runs(scene, args) if args.crowd_elements else None
    if not args.no_doc:
        br.update_doc_section(args.doc, MARK, report(args, frames, summary, command, plain, crowd))
        print(f"updated {os.path.relpath(args.doc, ROOT)}")
    br.exit_process(0)


def crowd_runs(scene, args):
    """The demo scan with a crowded envelope: crowd_elements balls inside the brain, one of them
    moving, rendered as animations with the MetaBall render resolution ensure_envelope sets and with
    the coarsest one; frame-to-frame time against the engine's render()."""
    import demo
    from mathutils import Vector
    from mida_paint.operators import envelope_ops
    volume = next(o for o in scene.objects if o.type == 'VOLUME')
    volume.data.mida.envelope = None
    env = envelope_ops.ensure_envelope(volume)
    fine = env.data.render_resolution
    centre, radius = demo.visible_sphere(volume, demo.CORTEX_STYLE["range_low"])
    rng = np.random.default_rng(1)
    to_local = env.matrix_world.inverted()
    scale = env.matrix_world.to_scale()[0]
    for _ in range(args.crowd_elements):
        direction = rng.normal(size=3)
        point = centre + radius * 0.8 * rng.random() ** (1 / 3) * direction / np.linalg.norm(direction)
        element = env.data.elements.new(type='BALL')
        element.co = to_local @ Vector(point)
        element.radius = radius * rng.uniform(0.06, 0.1) / scale
    volume.data.mida.envelope_opacity = 0.3
    mover = env.data.elements[0]
    start = mover.co.copy()
    for frame, shift in ((1, 0.0), (args.crowd_frames, 0.3 * radius / scale)):
        mover.co = start + Vector((shift, 0.0, 0.0))
        mover.keyframe_insert("co", frame=frame)
    out = {"elements": args.crowd_elements}
    for label, resolution in (("fine", fine), ("coarse", env.data.bl_rna.properties["render_resolution"].hard_max)):
        env.data.render_resolution = resolution
        log, total = animate(scene, args.crowd_frames, quiet=True)
        out[label] = summarise(log, total)
        out[label]["render_resolution"] = resolution
        print(f"soak: {args.crowd_elements} elements, render resolution {resolution:g}: frame "
              f"{out[label]['frame_median_s'] * 1e3:.0f} ms, engine {out[label]['engine_median_s'] * 1e3:.0f} ms, "
              f"ratio {out[label]['ratio']:.2f}", flush=True)
    return out


def animate(scene, frames, quiet=False):
    """One render(animation=True) of frames 1..frames; the per-frame log and the total seconds."""
    import bpy
    from mida_paint.engine import render_engine, volume_cache
    log = []
    last = [time.perf_counter()]

    def post(scene_rendered, *_):
        now = time.perf_counter()
        log.append({"frame": scene_rendered.frame_current, "wall_s": now - last[0],
                    "engine_s": render_engine.last_frame_times.get("render_s", float("nan")),
                    "rss_mib": resident_mib(), "gpu_textures": gpu_textures(),
                    "cache_entries": len(volume_cache.cached_keys()), **dict(volume_cache.counters)})
        last[0] = time.perf_counter()
        if len(log) % 25 == 0 and not quiet:
            r = log[-1]
            print(f"  frame {r['frame']}: {r['wall_s'] * 1e3:.0f} ms, rss {r['rss_mib']:.0f} MiB, "
                  f"textures {r['gpu_textures']}", flush=True)

    scene.frame_start, scene.frame_end = 1, frames
    bpy.app.handlers.render_post.append(post)
    last[0] = started = time.perf_counter()
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_post.remove(post)
    return log, time.perf_counter() - started


def summarise(log, total):
    after = [r for r in log if r["frame"] > 10] or log
    x = np.array([r["frame"] for r in after], float)
    rss = np.array([r["rss_mib"] for r in after])
    tex = np.array([r["gpu_textures"] for r in after], float)
    slope = lambda y: float(np.polyfit(x, y, 1)[0]) if len(x) > 1 else 0.0     # noqa: E731
    wall = [r["wall_s"] for r in log[1:]] or [log[0]["wall_s"]]
    engine = [r["engine_s"] for r in log]
    return {
        "frames": len(log), "total_s": total,
        "frame_median_s": statistics.median(wall), "engine_median_s": statistics.median(engine),
        "ratio": statistics.median(wall) / statistics.median(engine),
        "rss_first_mib": log[0]["rss_mib"], "rss_at_10_mib": log[min(9, len(log) - 1)]["rss_mib"],
        "rss_last_mib": log[-1]["rss_mib"], "rss_max_mib": max(r["rss_mib"] for r in log),
        "rss_slope_mib_per_100_frames": 100 * slope(rss),
        "textures_first": log[0]["gpu_textures"], "textures_last": log[-1]["gpu_textures"],
        "textures_min_after_10": int(tex.min()), "textures_max_after_10": int(tex.max()),
        "textures_slope_per_100_frames": 100 * slope(tex),
        "loads": log[-1]["loads"] - log[0]["loads"], "texture_uploads": log[-1]["texture_uploads"] - log[0]["texture_uploads"],
        "cache_entries_max": max(r["cache_entries"] for r in log),
    }


def report(args, frames, s, command, plain=None, crowd=None):
    shortened = "" if frames == args.frames else \
        f" ({frames} of the {args.frames} frames asked for: that many fit the {args.budget:.0f} s budget here)"
    return "\n".join([
        "## Soak: a long background animation", "",
        f"- Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"- Machine: {br.machine_line()}", f"- Engine source: {br.source_state()}", f"- Command: `{command}`",
        f"- Shot: the demo's MNI T1 scan, {args.size[0]}x{args.size[1]}, cortex style, the demo's window envelope "
        "plus a ball keyframed growing (field re-baked every frame), a turntable camera (mida.flythrough) and a "
        f"keyframed range sweep to white matter; one `render.render(animation=True)` writing PNGs; "
        f"**{s['frames']} frames**{shortened} in {s['total_s']:.0f} s.", "",
        "| per frame | median | note |", "|---|---:|---|",
        f"| wall time, frame to frame | {s['frame_median_s'] * 1e3:.0f} ms | PNG writing and Blender's frame change included |",
        f"| engine render() | {s['engine_median_s'] * 1e3:.0f} ms | |",
        f"| **ratio** | **{s['ratio']:.2f}** | target 1.2 |",
        *([f"| the same shot without envelope ({plain['frames']} frames): frame to frame / engine render() | "
           f"{plain['frame_median_s'] * 1e3:.0f} / {plain['engine_median_s'] * 1e3:.0f} ms | "
           f"ratio **{plain['ratio']:.2f}** |"] if plain else []),
        *([f"| {crowd['elements']} elements inside the brain, one moving ({crowd[k]['frames']} frames), MetaBall "
           f"render resolution {'as ensure_envelope sets it' if k == 'fine' else 'coarsest'} "
           f"({crowd[k]['render_resolution']:g}): frame to frame / engine render() | "
           f"{crowd[k]['frame_median_s'] * 1e3:.0f} / {crowd[k]['engine_median_s'] * 1e3:.0f} ms | "
           f"ratio **{crowd[k]['ratio']:.2f}** |" for k in ("fine", "coarse")] if crowd else []), "",
        "| resource | frame 1 | frame 10 | last | max | slope after frame 10 |", "|---|---:|---:|---:|---:|---:|",
        f"| resident memory MiB | {s['rss_first_mib']:.0f} | {s['rss_at_10_mib']:.0f} | {s['rss_last_mib']:.0f} | "
        f"{s['rss_max_mib']:.0f} | {s['rss_slope_mib_per_100_frames']:+.2f} MiB / 100 frames |",
        f"| GPU textures in the caches | {s['textures_first']} | | {s['textures_last']} | {s['textures_max_after_10']} "
        f"(min {s['textures_min_after_10']}) | {s['textures_slope_per_100_frames']:+.2f} / 100 frames |", "",
        f"Volume cache over the shot: {s['loads']} loads, {s['texture_uploads']} texture uploads after frame 1 "
        f"(the file does not change), at most {s['cache_entries_max']} entries. Per-frame log: out/soak/soak_log.csv.",
        "",
        "Resident memory: before the engine handed freed heap pages back after each final frame "
        "(`render_engine._return_freed_memory`, glibc `malloc_trim`, 1.4 ms a frame), this shot grew by "
        "6.3 MiB every 100 frames (520 to 541 MiB over 300 frames) with the texture count flat and Python's "
        "own allocations growing by 0.1 MiB (tracemalloc): the frames' large buffers, freed on the render "
        "thread, stayed in glibc's arenas. A 48^3 volume at 640x360 without envelope grew the same "
        "(5.5 MiB / 100 frames; 3.6 without writing PNGs), 0.05 with malloc_trim after each frame.",
    ])


if __name__ == "__main__":
    main()
