"""Host memory and upload time of a 512^3 float32 volume through the MIDA engine, per phase.

bench/ttff.py is the benchmark of record for the memory peak and the time to first frame (a saved
.blend opened in a fresh process, F12 and interactive, against openvdb.read); it writes the
<!-- memory_load --> section of docs/benchmarks.md. This script is the older diagnostic (scene
built in the process, per-phase peaks, the _novp variant) and writes <!-- memory_load_phases -->.

    .venv/bin/python bench/memory_load.py [--n 512] [--formats R16F,R32F] [--scenarios engine,cli]
        [--reuse] [--no-doc]

1. A fresh process builds the 512^3 phantom (bench/phantom.py, as float32) and
   writes it as a .vdb (every voxel active, so the dense box is the full array).
2. For each texture format and scenario, a NEW process imports bpy, loads the
   add-on from the source tree, creates the scene with cli.new_volume_scene and
   renders one 64x64 frame with bpy.ops.render.render(); it reports
   - the texture upload time (the volume_cache.texture() call) and the VDB
     read time (vdb.read_dense), and the first frame's render() time;
   - host memory: ru_maxrss, VmHWM and VmRSS from /proc/self/status, the
     resident size just before the frame (baseline) and the peak over it,
     with the peak of each phase (VDB read, texture upload) measured by
     resetting VmHWM (/proc/self/clear_refs) when the phase starts.
   Scenarios: "engine" places the camera from the known box (no voxels are
   loaded before the frame), so the engine loads the VDB straight into its GPU
   buffer inside render(); "cli" does what `mida render X.vdb` does: the volume
   is loaded first for the histogram range and the orbit camera (CPU layer),
   then rendered; its baseline is taken before that load. A "_novp" suffix
   also sets obj.hide_viewport (render visibility is unchanged), which keeps
   Blender's viewport depsgraph from loading its own copy of the grid.
3. Prints the figures, the ratios to the float32 dense size (n^3 * 4 bytes)
   and appends/replaces the <!-- memory_load --> section of docs/benchmarks.md.
Target: peak over baseline < 2.5x the dense size.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import resource
import subprocess
import sys
import time

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

MARK = "memory_load_phases"
TARGET = 2.5
MiB = 2**20


# ---------------------------------------------------------------------------
# /proc helpers

def proc_status() -> dict:
    """VmRSS, VmHWM (kB) of this process, as bytes."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            key = line.split(":", 1)[0]
            if key in ("VmRSS", "VmHWM", "RssAnon", "RssFile"):
                out[key] = int(line.split()[1]) * 1024
    return out


def reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False where not allowed."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def maxrss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024   # kB on Linux


# ---------------------------------------------------------------------------
# step 1: build the volume (own process)

def build(path: str, n: int) -> dict:
    import numpy as np
    import phantom
    from bench_render import load_addon, write_vdb
    t0 = time.perf_counter()
    vol = phantom.make_phantom(n).astype(np.float32)
    t_build = time.perf_counter() - t0
    load_addon()
    t0 = time.perf_counter()
    write_vdb(path, vol)
    t_write = time.perf_counter() - t0
    return {"shape": list(vol.shape), "min": float(vol.min()), "max": float(vol.max()),
            "build_s": round(t_build, 2), "write_s": round(t_write, 2),
            "file_bytes": os.path.getsize(path), "builder_maxrss": maxrss_bytes()}


# ---------------------------------------------------------------------------
# step 2: one render (own process)

# (module, function, label): the steps of a first frame; missing ones are skipped
PHASES = [
    ("mida_paint.volume.vdb", "read_dense", "vdb_read"),
    ("mida_paint.volume.stats", "default_range", "histogram"),
    ("mida_paint.volume.macro", "min_max_cells", "macro_cells"),
    ("mida_paint.engine.volume_cache", "texture", "texture_upload"),
    ("mida_paint.engine.volume_cache", "cells_texture", "cells_upload"),
]


class Phases:
    """Wraps vdb.read_dense and volume_cache.texture: time, RSS before/after and the phase's peak."""

    def __init__(self):
        import importlib
        from mida_paint.engine import volume_cache
        self.data = {}
        self.max_seen = 0           # highest VmHWM read at any phase boundary
        self.can_reset = reset_peak()
        for module_name, name, label in PHASES:
            try:
                module = importlib.import_module(module_name)
            except ImportError:
                continue
            if hasattr(module, name):
                self._wrap(module, name, label)
        assert "texture_upload" in [p[2] for p in PHASES] and hasattr(volume_cache, "texture")

    def _wrap(self, module, name, label):
        orig = getattr(module, name)
        phases = self

        def wrapped(*args, **kwargs):
            before = proc_status()
            reset_peak()
            t0 = time.perf_counter()
            result = orig(*args, **kwargs)
            dt = time.perf_counter() - t0
            after = proc_status()
            rec = phases.data.setdefault(label, {"calls": 0, "seconds": 0.0})
            rec["calls"] += 1
            rec["seconds"] += dt
            rec.update(rss_before=before["VmRSS"], rss_after=after["VmRSS"], phase_peak=after["VmHWM"],
                       outer_peak_before=before["VmHWM"])
            phases.max_seen = max(phases.max_seen, before["VmHWM"], after["VmHWM"])
            return result

        setattr(module, name, wrapped)


def render_once(vdb_path: str, fmt: str, scenario: str, size: int) -> dict:
    import numpy as np
    t_start = time.perf_counter()
    import bpy
    from bench_render import load_addon
    load_addon()
    from mida_paint.engine import framing, render_engine
    from mida_paint.operators import cli
    from mida_paint.volume import vdb
    from mida_paint.engine import volume_cache
    t_import = time.perf_counter() - t_start
    status0 = proc_status()

    obj = cli.new_volume_scene(vdb_path)
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.mida.texture_format = fmt
    scene.mida.render_samples = 1  # one jittered sample a pixel, as the figures in docs/benchmarks.md were measured
    phases = Phases()
    baseline = proc_status()["VmRSS"]
    reset_peak()
    t0 = time.perf_counter()
    if scenario.endswith("_novp"):
        # Out of the viewport depsgraph (render visibility unchanged): Blender then does not
        # load its own copy of the grid, which it does to evaluate the viewport object.
        obj.hide_viewport = True
    if scenario.startswith("cli"):
        # what `mida render X.vdb` does before the frame: histogram range + orbit camera (loads the CPU layer)
        from mida_paint.operators.volume_ops import set_ranges_from_histogram
        error = set_ranges_from_histogram(obj.data)
        assert not error, error
        cli.place_orbit_camera(obj, 30.0, 15.0)
    else:
        # the box from the header only: no voxels are read before the frame
        meta = {m.name: m for m in volume_cache.bundled_openvdb().readAllGridMetadata(vdb_path)}
        name = vdb.choose_grid([(k, vdb._value_type(m)) for k, m in meta.items()])
        lo, hi = meta[name]["file_bbox_min"], meta[name]["file_bbox_max"]
        shape = tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi))
        corners = framing.box_corners(np.array(obj.matrix_world), shape)
        location, cam_to_world, clip = framing.orbit_camera(corners, 30.0, 15.0, cli.FOV_DEG)
        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        scene.collection.objects.link(cam)
        cam.data.lens_unit = 'FOV'
        cam.data.angle = math.radians(cli.FOV_DEG)
        cam.data.clip_start, cam.data.clip_end = clip
        from mathutils import Matrix
        cam.matrix_world = Matrix(cam_to_world.tolist())
        scene.camera = cam
        for style in (obj.data.mida.outside, obj.data.mida.inside):
            style.range_low, style.range_high = 1150.0, 3100.0
        obj.data.mida.ranges_initialized = True
    t_prepare = time.perf_counter() - t0
    before_render = proc_status()
    prepare_peak = max(before_render["VmHWM"], phases.max_seen)

    engine = {"seconds": 0.0, "renderer": None}
    orig_render = render_engine.MIDA_RenderEngine.render

    def timed_render(self, depsgraph):
        import gpu
        engine["renderer"] = gpu.platform.renderer_get()
        t = time.perf_counter()
        orig_render(self, depsgraph)
        engine["seconds"] += time.perf_counter() - t

    render_engine.MIDA_RenderEngine.render = timed_render
    captured = []
    render_engine.CAPTURE_HOOKS.append(lambda color, depth: captured.append(float(color[..., :3].mean())))
    reset_peak()
    t0 = time.perf_counter()
    bpy.ops.render.render()
    t_render = time.perf_counter() - t0
    after = proc_status()
    peak = max(prepare_peak, phases.max_seen, after["VmHWM"])
    entries = list(volume_cache._entries.values())
    grid = entries[0].grid if entries else None
    return {
        "format": fmt, "scenario": scenario, "size": size,
        "renderer": engine["renderer"],
        "import_s": t_import, "prepare_s": t_prepare,
        "first_frame_s": t_render, "engine_render_s": engine["seconds"],
        "vdb_read_s": phases.data.get("vdb_read", {}).get("seconds"),
        "texture_upload_s": phases.data.get("texture_upload", {}).get("seconds"),
        "phases": phases.data, "peak_reset_supported": phases.can_reset,
        "rss_after_import": status0["VmRSS"],
        "baseline_rss": baseline, "rss_before_render": before_render["VmRSS"],
        "prepare_peak": prepare_peak, "render_peak": after["VmHWM"], "peak_since_baseline": peak,
        "rss_after": after["VmRSS"], "ru_maxrss": maxrss_bytes(),
        "grid_shape": list(grid.shape) if grid is not None else None,
        "grid_owner": type(grid.owner).__name__ if grid is not None else None,
        "image_mean": captured[-1] if captured else None,
    }


# ---------------------------------------------------------------------------
# step 3: orchestration and report

def run_child(args_list: list) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__)] + args_list
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        raise SystemExit(f"failed ({proc.returncode}): {' '.join(cmd)}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    return json.loads(lines[-1])


def summarise(r: dict, dense: int) -> dict:
    base = r["baseline_rss"]
    peak = r["peak_since_baseline"]     # highest VmHWM since the baseline (reset there)
    s = {
        "peak_over_baseline": peak - base,
        "ratio_over_baseline": (peak - base) / dense,
        "ru_maxrss_ratio": r["ru_maxrss"] / dense,
        "resident_after_over_baseline": (r["rss_after"] - base) / dense,
    }
    for label, p in r["phases"].items():
        if p:
            s[f"{label}_peak_over_baseline"] = (p["phase_peak"] - base) / dense
            s[f"{label}_phase_growth"] = (p["phase_peak"] - p["rss_before"]) / dense
            s[f"{label}_kept"] = (p["rss_after"] - p["rss_before"]) / dense
    return s


def mib(b):
    return f"{b / MiB:.0f}"


def report(args, built: dict, results: list, command: str) -> str:
    from bench_render import machine_line, source_state
    dense = args.n ** 3 * 4
    L = ["## Memory and upload: one 512^3 float32 volume (`bench/memory_load.py`)".replace("512", str(args.n)), ""]
    L.append(f"- Date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}")
    L.append(f"- Machine: {machine_line()}; OpenGL renderer `{results[0].get('renderer')}` "
             "(textures live in host memory)")
    L.append(f"- Engine source: {source_state()}")
    L.append(f"- Command: `{command}`")
    L.append(f"- Volume: {args.n}^3 phantom as float32 .vdb ({built['file_bytes'] / MiB:.0f} MiB file, every "
             f"voxel active); dense float32 size {mib(dense)} MiB. Built in {built.get('build_s', '-')} s, "
             f"written in {built.get('write_s', '-')} s (builder process peak {mib(built['builder_maxrss'])} MiB).")
    L.append(f"- Each row is a new process: import bpy, load the add-on, `cli.new_volume_scene`, one {args.size}x"
             f"{args.size} `bpy.ops.render.render()`. *engine*: camera from the box, the frame loads the VDB "
             "into the engine's GPU buffer; *cli*: histogram range + orbit camera first (as `mida render`), "
             "which loads the CPU layer before the frame; *_novp*: the object hidden in viewports (still rendered), so Blender's viewport depsgraph does not load its own copy of the grid. Baseline: resident size just before the first voxel "
             "is read; peaks from VmHWM reset there (`/proc/self/clear_refs`).")
    L.append("")
    L.append("| format | scenario | VDB read s | texture upload s | load before the frame s | first frame `render.render()` s "
             "| baseline MiB | peak over baseline MiB | **peak / dense** | read phase peak / dense "
             "| upload phase peak / dense | kept after / dense | ru_maxrss MiB (/ dense) | image mean |")
    L.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        s = r["summary"]
        L.append(f"| {r['format']} | {r['scenario']} | {r['vdb_read_s']:.2f} | {r['texture_upload_s']:.2f} "
                 f"| {r['prepare_s'] if r['scenario'].startswith('cli') else 0:.2f} | {r['first_frame_s']:.2f} | {mib(r['baseline_rss'])} | {mib(s['peak_over_baseline'])} "
                 f"| **{s['ratio_over_baseline']:.2f}** | {s.get('vdb_read_peak_over_baseline', float('nan')):.2f} "
                 f"| {s.get('texture_upload_peak_over_baseline', float('nan')):.2f} "
                 f"| {s['resident_after_over_baseline']:.2f} | {mib(r['ru_maxrss'])} ({s['ru_maxrss_ratio']:.2f}) "
                 f"| {r['image_mean']:.4f} |")
    L.append("")
    ok = [r for r in results if r["summary"]["ratio_over_baseline"] < TARGET]
    L.append(f"Target peak over baseline < {TARGET}x dense: "
             + ("met by all rows." if len(ok) == len(results) else
                f"missed by {', '.join(r['format'] + '/' + r['scenario'] for r in results if r not in ok)}."))
    L.append("")
    L.append("Where the memory goes (per phase, in units of the dense size, growth of VmHWM within the phase "
             "over the RSS when it started):")
    L.append("")
    for r in results:
        s = r["summary"]
        parts = [f"{label.replace('_', ' ')} {r['phases'][label]['seconds']:.2f} s: "
                 f"+{s[label + '_phase_growth']:.2f} peak / +{s[label + '_kept']:.2f} kept"
                 for label in r["phases"]
                 if max(abs(s[label + '_phase_growth']), abs(s[label + '_kept'])) >= 0.01]
        pre = ""
        first = next(iter(r["phases"].values()), None)
        if first and not r["scenario"].startswith("cli"):
            pre = (f"render set-up before the engine reads voxels +{(first['rss_before'] - r['rss_before_render']) / dense:.2f} "
                   "(GPU context, render result, and without _novp Blender's own grid); ")
        L.append(f"- {r['format']}/{r['scenario']}: " + pre + "; ".join(parts)
                 + f"; after the frame {s['resident_after_over_baseline']:.2f} resident over baseline")
    from bench_render import bullets
    L += bullets("Findings", findings(results, dense))
    return "\n".join(L) + "\n"


def findings(results: list, dense: int) -> list:
    """Where the peak comes from, from the measured phases (units of the dense size)."""
    out = []
    by = {(r["format"], r["scenario"]): r for r in results}

    def pre(r):
        first = next(iter(r["phases"].values()), None)
        return (first["rss_before"] - r["rss_before_render"]) / dense if first else float("nan")

    for fmt in ("R32F", "R16F"):
        a, b = by.get((fmt, "engine")), by.get((fmt, "engine_novp"))
        if a and b:
            out.append(f"{fmt}: Blender's own copy of the grid costs {pre(a) - pre(b):.2f}x: the viewport "
                       "depsgraph (evaluated by render.render() too) loads the whole VDB tree for the Volume "
                       f"object; with the object hidden in viewports the peak drops from "
                       f"{a['summary']['ratio_over_baseline']:.2f}x to {b['summary']['ratio_over_baseline']:.2f}x "
                       f"and the first frame from {a['first_frame_s']:.2f} s to {b['first_frame_s']:.2f} s.")
    for r in results:
        if r["scenario"] == "engine_novp" or (r["scenario"] == "engine" and not by.get((r["format"], "engine_novp"))):
            s = r["summary"]
            read, up = r["phases"].get("vdb_read"), r["phases"].get("texture_upload")
            if read and up:
                out.append(f"{r['format']}/{r['scenario']}: GPU context + render result {pre(r):.2f}x (fixed, "
                           f"about {(r['phases']['vdb_read']['rss_before'] - r['rss_before_render']) / MiB:.0f} MiB); "
                           f"VDB read holds the openvdb grid and the dense buffer together "
                           f"(+{s['vdb_read_phase_growth']:.2f}x peak, {s['vdb_read_kept']:.2f}x kept); the texture "
                           f"adds +{s['texture_upload_kept']:.2f}x kept"
                           + (f" and +{s['texture_upload_phase_growth'] - s['texture_upload_kept']:.2f}x transient "
                              "during the upload (most likely the float to half conversion)" if s['texture_upload_phase_growth'] - s['texture_upload_kept']
                              > 0.05 else "")
                           + "; the engine keeps its dense float32 copy (1x) next to the texture.")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--formats", default="R16F,R32F")
    ap.add_argument("--scenarios", default="engine,cli,engine_novp",
                    help="engine, cli, and either with _novp (object hidden in viewports)")
    ap.add_argument("--vdb", default=None, help="volume path (default out/bench/memory<n>.vdb)")
    ap.add_argument("--reuse", action="store_true", help="keep an existing .vdb instead of rebuilding it")
    ap.add_argument("--doc", default=os.path.join(ROOT, "docs", "benchmarks.md"))
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--child-build", metavar="VDB", help=argparse.SUPPRESS)
    ap.add_argument("--child-render", metavar="VDB", help=argparse.SUPPRESS)
    ap.add_argument("--format", default="R32F", help=argparse.SUPPRESS)
    ap.add_argument("--scenario", default="engine", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.child_build:
        print(json.dumps(build(args.child_build, args.n)), flush=True)
        return 0
    if args.child_render:
        print(json.dumps(render_once(args.child_render, args.format, args.scenario, args.size)), flush=True)
        return 0

    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    path = args.vdb or os.path.join(ROOT, "out", "bench", f"memory{args.n}.vdb")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if args.reuse and os.path.exists(path):
        built = {"file_bytes": os.path.getsize(path), "builder_maxrss": 0, "build_s": "(reused)", "write_s": "-"}
    else:
        print(f"building {args.n}^3 phantom -> {path}", flush=True)
        built = run_child(["--child-build", path, "--n", str(args.n)])
        print(f"  {built}", flush=True)
    dense = args.n ** 3 * 4
    results = []
    for scenario in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        for fmt in [f.strip() for f in args.formats.split(",") if f.strip()]:
            r = run_child(["--child-render", path, "--format", fmt, "--scenario", scenario,
                           "--size", str(args.size), "--n", str(args.n)])
            assert r["grid_shape"] == [args.n] * 3, r["grid_shape"]
            r["summary"] = s = summarise(r, dense)
            results.append(r)
            print(f"{fmt} {scenario}: vdb read {r['vdb_read_s']:.2f} s, texture upload {r['texture_upload_s']:.2f} s, "
                  f"first frame {r['first_frame_s']:.2f} s (engine {r['engine_render_s']:.2f} s); baseline "
                  f"{mib(r['baseline_rss'])} MiB, peak over baseline {mib(s['peak_over_baseline'])} MiB = "
                  f"{s['ratio_over_baseline']:.2f}x dense ({'OK' if s['ratio_over_baseline'] < TARGET else 'OVER'} "
                  f"{TARGET}x); ru_maxrss {mib(r['ru_maxrss'])} MiB = {s['ru_maxrss_ratio']:.2f}x; read phase "
                  f"+{s.get('vdb_read_phase_growth', float('nan')):.2f}x, upload phase "
                  f"+{s.get('texture_upload_phase_growth', float('nan')):.2f}x peak / "
                  f"+{s.get('texture_upload_kept', float('nan')):.2f}x kept; after {s['resident_after_over_baseline']:.2f}x",
                  flush=True)
    print(f"renderer: {results[0].get('renderer')}")
    from bench_render import write_results
    write_results(os.path.join(os.path.dirname(path), "memory_load.json"), {"built": built, "results": results},
                  None if args.no_doc else args.doc, MARK, lambda: report(args, built, results, command))
    return 0


if __name__ == "__main__":
    code = main()
    from bench_render import exit_process
    exit_process(code)
