"""Time to first frame (TTFF) and host-memory peak when a saved .blend with a 512^3 volume is opened.

    .venv/bin/python bench/ttff.py [--n 512] [--size 400] [--rounds 3] [--formats R32F,R16F]
        [--reuse] [--no-doc]

1. A builder process makes the 512^3 phantom (bench/phantom.py, float32), writes it as a .vdb
   (every voxel active) and saves one .blend per texture format: an empty scene, the volume
   object (cli.new_volume_scene), an orbit camera framing the box, the range 1150-3100,
   `size` x `size` pixels, 1 render sample.
2. Each round runs, each in a NEW process (imports bpy and registers the add-on first; that
   start-up is not counted):
   - *peer*: `openvdb.read(path, grid)` of the same file with Blender's bundled openvdb, alone
     (and, separately timed, `copyToArray` of the grid into a dense float32 array);
   - *F12*: `bpy.ops.wm.open_mainfile` then `bpy.ops.render.render()`, as a user's F12 or a
     farm's `blender -b file.blend -f 1` would;
   - *interactive*: `open_mainfile`, then the viewport (active) depsgraph is evaluated as when
     the file opens with the object visible (`context.evaluated_depsgraph_get()`), then the
     first frame, drawn through `render.render()` (headless Blender draws no viewport; the
     frame renderer is the same one).
   TTFF = from the open_mainfile call to the end of render.render(). Memory: VmHWM reset
   (/proc/self/clear_refs) just before open_mainfile, peak over the resident size there.
   Phases: the engine's load steps are wrapped (time and the growth of VmHWM within each).
3. Medians over the rounds; the targets: peak <= 2.5x the dense float32 size (n^3 * 4 bytes)
   in the interactive case, TTFF <= 1.5x the peer's openvdb.read(). Writes the
   <!-- memory_load --> section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import time

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

MARK = "memory_load"
MEMORY_TARGET = 2.5
TIME_TARGET = 1.5
MiB = 2**20
RANGE = (1150.0, 3100.0)


from memory_load import mib, proc_status, reset_peak   # noqa: E402  (VmHWM, reset at a phase's start)


# ---------------------------------------------------------------------------
# step 1: the volume and the .blend files (own process)

def blend_path(vdb_path: str, fmt: str) -> str:
    return os.path.splitext(vdb_path)[0] + f"_{fmt}.blend"


def build(vdb_path: str, n: int, size: int, formats: list, reuse: bool) -> dict:
    import numpy as np
    import bpy
    from bench_render import load_addon, write_vdb
    load_addon()
    from mida_paint.engine import framing, volume_cache
    from mida_paint.operators import cli
    info = {}
    if not (reuse and os.path.exists(vdb_path)):
        import phantom
        t0 = time.perf_counter()
        vol = phantom.make_phantom(n).astype(np.float32)
        info["build_s"] = round(time.perf_counter() - t0, 2)
        t0 = time.perf_counter()
        write_vdb(vdb_path, vol)
        info["write_s"] = round(time.perf_counter() - t0, 2)
        del vol
    meta = volume_cache.bundled_openvdb().readAllGridMetadata(vdb_path)[0]
    lo, hi = meta["file_bbox_min"], meta["file_bbox_max"]
    shape = tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi))
    index_to_object = np.eye(4)
    index_to_object[:3, 3] = lo
    for fmt in formats:
        obj = cli.new_volume_scene(vdb_path)
        scene = bpy.context.scene
        scene.render.resolution_x = scene.render.resolution_y = size
        scene.render.resolution_percentage = 100
        scene.mida.texture_format = fmt
        scene.mida.render_samples = 1     # one jittered sample a pixel: the load path is what is timed
        for style in (obj.data.mida.outside, obj.data.mida.inside):
            style.range_low, style.range_high = RANGE
        obj.data.mida.ranges_initialized = True
        cli.place_orbit_camera(obj, 30.0, 15.0, box=(index_to_object, shape))
        bpy.ops.wm.save_as_mainfile(filepath=blend_path(vdb_path, fmt))
    info.update(shape=list(shape), file_bytes=os.path.getsize(vdb_path))
    assert framing is not None
    return info


# ---------------------------------------------------------------------------
# step 2: one case (own process)

# (module, function, label): the engine's load steps, wrapped to time them
PHASES = [
    ("mida_paint.volume.vdb", "read_dense", "vdb_read"),
    ("mida_paint.volume.vdb", "_copy_slabs", "copy_to_dense"),
    ("mida_paint.volume.stats", "default_range", "default_range"),
    ("mida_paint.volume.macro", "min_max_cells", "macro_cells"),
    ("mida_paint.engine.volume_cache", "texture", "texture_upload"),
    ("mida_paint.engine.volume_cache", "cells_texture", "cells_upload"),
    ("mida_paint.engine.frame.FrameRenderer", "draw", "frame_draw"),
    ("mida_paint.engine.render_engine.MIDA_RenderEngine", "render", "engine_render"),
]


class Phases:
    """Wraps the load steps: seconds, RSS before/after and the VmHWM growth within each call.
    VmHWM is reset when a step starts, so a nested step ends the outer step's peak record;
    the outer peak is kept as the max seen."""

    def __init__(self):
        import importlib
        self.data = {}
        self.max_seen = 0
        for module_name, name, label in PHASES:
            owner_name, _, cls = module_name.rpartition(".") if module_name.endswith(("Renderer", "Engine")) \
                else (module_name, "", "")
            module = importlib.import_module(owner_name)
            owner = getattr(module, cls) if cls else module
            if hasattr(owner, name):
                self._wrap(owner, name, label)

    def _wrap(self, owner, name, label):
        orig = getattr(owner, name)
        phases = self

        def timed(*args, **kwargs):
            before = proc_status()
            phases.max_seen = max(phases.max_seen, before["VmHWM"])
            reset_peak()
            t0 = time.perf_counter()
            try:
                return orig(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                after = proc_status()
                phases.max_seen = max(phases.max_seen, after["VmHWM"])
                rec = phases.data.setdefault(label, {"calls": 0, "seconds": 0.0, "growth": 0})
                rec["calls"] += 1
                rec["seconds"] += dt
                rec["growth"] = max(rec["growth"], after["VmHWM"] - before["VmRSS"])
                rec["kept"] = after["VmRSS"] - before["VmRSS"]

        if name == "render":
            # Blender checks a registered RenderEngine callback's argument count
            def wrapped(self, depsgraph):
                return timed(self, depsgraph)
        else:
            wrapped = timed
        setattr(owner, name, wrapped)


def run_case(blend: str, case: str, save_png: str = "") -> dict:
    import bpy
    from bench_render import load_addon
    load_addon()
    from mida_paint.engine import render_engine, volume_cache
    if case == "interactive":
        # the bpy module always runs in background mode, where final renders free Blender's own
        # volume trees (render_engine.release_blender_volume_trees); an interactive session keeps them
        render_engine.release_blender_volume_trees = lambda: None
    phases = Phases()
    captured = []
    render_engine.CAPTURE_HOOKS.append(lambda color, depth: captured.append(color.copy()))
    import gpu  # noqa: F401  (the module import, not a context)
    baseline = proc_status()["VmRSS"]
    reset_peak()
    t0 = time.perf_counter()
    bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False)
    t_open = time.perf_counter() - t0
    t_eval = 0.0
    after_open = proc_status()
    if case == "interactive":
        t1 = time.perf_counter()
        bpy.context.evaluated_depsgraph_get()
        t_eval = time.perf_counter() - t1
    after_eval = proc_status()
    t1 = time.perf_counter()
    bpy.ops.render.render()
    t_render = time.perf_counter() - t1
    ttff = time.perf_counter() - t0
    after = proc_status()
    peak = max(after["VmHWM"], phases.max_seen, after_open["VmHWM"], after_eval["VmHWM"])
    objects = [o for o in bpy.data.objects if o.type == 'VOLUME']
    image_mean = float(captured[-1][..., :3].mean()) if captured else None
    if save_png and captured:
        h, w = captured[-1].shape[:2]
        img = bpy.data.images.new("ttff", w, h, float_buffer=True)
        img.pixels.foreach_set(captured[-1].ravel())
        img.filepath_raw = save_png
        img.file_format = 'PNG'
        img.save()
    entries = list(volume_cache._entries.values())
    return {
        "case": case, "blend": os.path.basename(blend), "ttff_s": ttff, "open_s": t_open,
        "viewport_eval_s": t_eval, "render_s": t_render,
        "baseline": baseline, "peak": peak, "peak_over_baseline": peak - baseline,
        "after_open_over_baseline": after_open["VmRSS"] - baseline,
        "after_eval_over_baseline": after_eval["VmRSS"] - baseline,
        "resident_after_over_baseline": after["VmRSS"] - baseline,
        "phases": phases.data, "image_mean": image_mean,
        "grid_shape": list(entries[0].grid.shape) if entries and entries[0].grid is not None else None,
        "volume_objects": len(objects),
    }


def run_peer(vdb_path: str) -> dict:
    import numpy as np
    import bpy
    bpy.utils.expose_bundled_modules()
    import openvdb
    name = openvdb.readAllGridMetadata(vdb_path)[0].name
    baseline = proc_status()["VmRSS"]
    reset_peak()
    t0 = time.perf_counter()
    grid = openvdb.read(vdb_path, name)
    t_read = time.perf_counter() - t0
    after_read = proc_status()
    lo, hi = grid.evalLeafBoundingBox()
    shape = tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi))
    t0 = time.perf_counter()
    dense = np.empty(shape, np.float32)
    grid.copyToArray(dense, ijk=tuple(int(v) for v in lo))
    t_copy = time.perf_counter() - t0
    return {"case": "peer", "read_s": t_read, "copy_s": t_copy, "baseline": baseline,
            "grid_bytes": after_read["VmRSS"] - baseline, "read_peak": after_read["VmHWM"] - baseline,
            "dense_mean": float(dense.mean())}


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


def median(rows, key):
    values = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(values) if values else float("nan")


def phase_median(rows, label, field="seconds"):
    values = [r["phases"][label][field] for r in rows if label in r["phases"]]
    return statistics.median(values) if values else float("nan")


def report(args, built, peers, cases, command, cpu, stamp=None) -> str:
    """stamp: (date, engine source) of the run; now and the tree as it is when not given."""
    from bench_render import machine_line, source_state
    date, source = stamp or (datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z'), source_state())
    dense = args.n ** 3 * 4
    read = median(peers, "read_s")
    L = [f"## Memory peak and time to first frame: a saved .blend with a {args.n}^3 volume (`bench/ttff.py`)", ""]
    L.append(f"- Date: {date}")
    L.append(f"- Machine: {machine_line()}; Mesa llvmpipe (textures live in host memory, so they count "
             "in the peak)")
    L.append(f"- Engine source: {source}")
    L.append(f"- Command: `{command}`")
    L.append(f"- Volume: {args.n}^3 phantom as float32 .vdb ({built['file_bytes'] / MiB:.0f} MiB file, every voxel "
             f"active); dense float32 size {mib(dense)} MiB. Frame {args.size}x{args.size}, 1 render sample, "
             f"range {RANGE[0]:.0f}-{RANGE[1]:.0f}; {args.rounds} rounds, medians; every figure a new process. "
             f"Other processes used {100 * cpu.get('other_cpu_frac', 0):.0f}% of the CPUs during the rounds "
             "(the machine is shared).")
    L.append("- *TTFF*: from `bpy.ops.wm.open_mainfile` to the end of `bpy.ops.render.render()` (bpy import and add-on "
             "registration before it are not counted). *F12*: open, render (as `blender -b file.blend -f 1`). "
             "*interactive*: open, the viewport depsgraph evaluated as when the file opens with the object "
             "visible, then the frame. *peer*: `openvdb.read()` of the same file alone, Blender's bundled openvdb, "
             "its own process. Peak: VmHWM over the resident size just before the open (reset there).")
    L.append("")
    rounds = ", ".join(f"{p['read_s']:.2f}" for p in peers)
    L.append(f"Peer: `openvdb.read()` **{read:.2f} s** (rounds {rounds}); "
             f"its grid holds {median(peers, 'grid_bytes') / dense:.2f}x the dense size; `copyToArray` of the whole "
             f"grid into a dense array afterwards {median(peers, 'copy_s'):.2f} s.")
    L.append("")
    L.append("| format | case | **TTFF s** | **TTFF / openvdb.read** | open s | viewport depsgraph s | render.render() s "
             "| **peak / dense** | peak MiB | after open / dense | after viewport eval / dense | kept after / dense "
             "| image mean |")
    L.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    verdicts = []
    for (fmt, case), rows in cases.items():
        ttff = median(rows, "ttff_s")
        peak = median(rows, "peak_over_baseline")
        L.append(f"| {fmt} | {case} | **{ttff:.2f}** | **{ttff / read:.2f}** | {median(rows, 'open_s'):.2f} "
                 f"| {median(rows, 'viewport_eval_s'):.2f} | {median(rows, 'render_s'):.2f} "
                 f"| **{peak / dense:.2f}** | {mib(peak)} | {median(rows, 'after_open_over_baseline') / dense:.2f} "
                 f"| {median(rows, 'after_eval_over_baseline') / dense:.2f} "
                 f"| {median(rows, 'resident_after_over_baseline') / dense:.2f} | {median(rows, 'image_mean'):.4f} |")
        verdicts.append((fmt, case, ttff / read, peak / dense))
    L.append("")
    L.append("Where the time and memory go (medians; seconds, and the growth of VmHWM within the step over the "
             "resident size when it started, in units of the dense size):")
    L.append("")
    L.append("| format | case | " + " | ".join(label.replace("_", " ") for *_, label in PHASES) + " |")
    L.append("|---|---|" + "---:|" * len(PHASES))
    for (fmt, case), rows in cases.items():
        cells = []
        for *_, label in PHASES:
            s, g = phase_median(rows, label), phase_median(rows, label, "growth")
            cells.append("-" if s != s else f"{s:.2f} s, +{g / dense:.2f}")
        L.append(f"| {fmt} | {case} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("*vdb read* is the engine's whole load (openvdb.read + *copy to dense*, which it contains); "
             "*engine render* contains *frame draw*, which contains the load steps of its first call.")
    L.append("")
    L.append("Targets:")
    L.append("")
    for fmt, case, t, m in verdicts:
        L.append(f"- {fmt} {case}: TTFF {t:.2f}x openvdb.read (target {TIME_TARGET}x: "
                 f"{'met' if t <= TIME_TARGET else 'missed'}); peak {m:.2f}x dense (target {MEMORY_TARGET}x"
                 f"{'' if case == 'interactive' else ', set for the interactive case'}: "
                 f"{'met' if m <= MEMORY_TARGET else 'missed'})")
    L += findings(peers, cases, dense)
    L += bullets("Blender's own copy (Blender 5.0.1; tests/test_memory_ttff.py measures it through the process's "
                 "anonymous memory, since `VolumeGrid.is_loaded` reads False even after `load()`)", BLENDER_COPY)
    return "\n".join(L) + "\n"


BLENDER_COPY = [
    "Evaluating the viewport (active) depsgraph with a visible Volume object reads every grid of its file whole, "
    "for the object's bounds (`BKE_volume_min_max` in `BKE_object_handle_data_update`); `open_mainfile` does it "
    "before any script runs (*after open* above). The trees stay in Blender's global memory cache, whose limit is "
    "Preferences > System > Memory Cache Limit (4096 MiB by default).",
    "`VolumeGrid.unload()`, `VolumeGrids.unload()` (original or evaluated), removing the datablock and "
    "`read_homefile` free nothing; display settings (wireframe, density) do not take part in the depsgraph's "
    "bounds; hiding the object in viewports keeps the depsgraph from reading it but takes the object out of the "
    "viewport. Lowering the cache limit evicts the trees at once and the object keeps its bounds.",
    "Every edit of a volume's properties (the add-on's properties tag the Volume datablock, the only `update_tag` "
    "a Volume takes) re-evaluates its geometry and so its bounds, which find the trees in the cache; once evicted, "
    "they are read from disk again (measured once on this 512^3 file: 0.69 s for the first edit after the eviction, 1 ms with the trees cached). So the engine evicts them "
    "only in background renders, once a volume, before its first final frame "
    "(`render_engine.release_blender_volume_trees`): the F12 rows. An interactive session keeps them.",
    "What stays in an interactive session besides Blender's 1.07x: the GPU context and render result (about "
    "0.18x), the engine's dense float32 copy (1x, for histograms, picking and labels) and its texture (R32F 1x, "
    "R16F 0.5x, in host memory on llvmpipe), both alive during the upload; a texture streamed slab by slab from "
    "the file without the dense copy (a compute pass writing each slab into the 3D texture) would bring the peak "
    "to about Blender's copy + the engine's openvdb grid (about 2.35x), but every CPU user of the voxels "
    "(histogram panel, surface picking, labels) would then need its own sample or a second read.",
]


def bullets(title, lines):
    from bench_render import bullets as titled
    return titled(title, lines)


def findings(peers, cases, dense) -> list:
    """Where the time and the memory go, from the medians (units of the dense size)."""
    read = median(peers, "read_s")
    L = ["", "Where it goes:", ""]
    for (fmt, case), rows in cases.items():
        opened = median(rows, "after_open_over_baseline") / dense
        peak = median(rows, "peak_over_baseline") / dense
        load = phase_median(rows, "vdb_read")
        copy = phase_median(rows, "copy_to_dense")
        cells = phase_median(rows, "macro_cells")
        upload = phase_median(rows, "texture_upload")
        draw = phase_median(rows, "frame_draw")
        rest = draw - load - cells - upload - (phase_median(rows, "default_range") if "default_range" in
                                                 rows[0]["phases"] else 0.0)
        L.append(f"- {fmt} {case}: `open_mainfile` {median(rows, 'open_s'):.2f} s, after which Blender holds "
                 f"{opened:.2f}x (its own read of the grid, for the object's bounds); the engine's read "
                 f"{load:.2f} s (openvdb.read {load - copy:.2f} s + copy to the dense array {copy:.2f} s), macro "
                 f"cells {cells:.2f} s, texture upload {upload:.2f} s, the rest of the first frame {rest:.2f} s; "
                 f"peak {peak:.2f}x" + (", Blender's trees released before the engine's read (background render)"
                                       if case == "F12" else ", Blender's trees kept (an interactive session)"))
    rows = next(iter(cases.values()))
    floor = median(rows, "open_s") + phase_median(rows, "vdb_read")
    if TIME_TARGET * read < floor:
        L.append(f"- The time target, {TIME_TARGET}x openvdb.read = {TIME_TARGET * read:.2f} s, is less than "
                 f"Blender's own read at open plus the engine's read alone ({floor:.2f} s): both read the whole "
                 "file, and bpy gives no access to Blender's voxels.")
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--size", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--formats", default="R32F,R16F")
    ap.add_argument("--cases", default="F12,interactive")
    ap.add_argument("--vdb", default=None, help="volume path (default out/bench/ttff<n>.vdb)")
    ap.add_argument("--reuse", action="store_true", help="keep an existing .vdb instead of rebuilding it")
    ap.add_argument("--doc", default=os.path.join(ROOT, "docs", "benchmarks.md"))
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--from-json", action="store_true", help="rewrite the doc section from the last run's ttff.json")
    ap.add_argument("--child-build", metavar="VDB", help=argparse.SUPPRESS)
    ap.add_argument("--child-case", metavar="BLEND", help=argparse.SUPPRESS)
    ap.add_argument("--child-peer", metavar="VDB", help=argparse.SUPPRESS)
    ap.add_argument("--case", default="F12", help=argparse.SUPPRESS)
    ap.add_argument("--png", default="", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]

    if args.child_build:
        print(json.dumps(build(args.child_build, args.n, args.size, formats, args.reuse)), flush=True)
        return 0
    if args.child_case:
        print(json.dumps(run_case(args.child_case, args.case, args.png)), flush=True)
        return 0
    if args.child_peer:
        print(json.dumps(run_peer(args.child_peer)), flush=True)
        return 0

    path = args.vdb or os.path.join(ROOT, "out", "bench", f"ttff{args.n}.vdb")
    if args.from_json:
        # rewrite the report of a finished run (its own command line, date and source are not re-measured)
        from bench_render import update_doc_section
        with open(os.path.join(os.path.dirname(path), "ttff.json")) as f:
            data = json.load(f)
        cases = {tuple(k.split(" ", 1)): v for k, v in data["cases"].items()}
        update_doc_section(args.doc, MARK, report(args, data["built"], data["peers"], cases, data["command"],
                                                  data["cpu"], (data["date"], data["source"])))
        return 0
    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    from bench_render import source_state
    stamp = (datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z'), source_state())
    os.makedirs(os.path.dirname(path), exist_ok=True)
    build_args = ["--child-build", path, "--n", str(args.n), "--size", str(args.size), "--formats", args.formats]
    built = run_child(build_args + (["--reuse"] if args.reuse else []))
    print(f"built {built}", flush=True)
    peers, cases = [], {}
    case_names = [c.strip() for c in args.cases.split(",") if c.strip()]
    from bench_render import CpuMeter
    meter = CpuMeter()
    for round_index in range(args.rounds):
        with meter:
            peers.append(run_child(["--child-peer", path]))
            print(f"round {round_index + 1}: peer openvdb.read {peers[-1]['read_s']:.2f} s", flush=True)
            for fmt in formats:
                for case in case_names:
                    png = os.path.join(os.path.dirname(path), f"ttff_{fmt}_{case}.png") if round_index == 0 else ""
                    r = run_child(["--child-case", blend_path(path, fmt), "--case", case, "--png", png])
                    assert r["grid_shape"] == [args.n] * 3, r["grid_shape"]
                    cases.setdefault((fmt, case), []).append(r)
                    dense = args.n ** 3 * 4
                    print(f"  {fmt} {case}: TTFF {r['ttff_s']:.2f} s (open {r['open_s']:.2f}, viewport eval "
                          f"{r['viewport_eval_s']:.2f}, render {r['render_s']:.2f}); peak {r['peak_over_baseline'] / dense:.2f}x "
                          f"dense; phases " + ", ".join(f"{k} {v['seconds']:.2f} s +{v['growth'] / dense:.2f}"
                                                        for k, v in r["phases"].items()), flush=True)
    from bench_render import write_results
    write_results(os.path.join(os.path.dirname(path), "ttff.json"),
                  {"built": built, "peers": peers, "cpu": meter.summary(), "command": command,
                   "date": stamp[0], "source": stamp[1],
                   "cases": {f"{k[0]} {k[1]}": v for k, v in cases.items()}},
                  None if args.no_doc else args.doc, MARK,
                  lambda: report(args, built, peers, cases, command, meter.summary(), stamp))
    return 0


if __name__ == "__main__":
    code = main()
    from bench_render import exit_process
    exit_process(code)
