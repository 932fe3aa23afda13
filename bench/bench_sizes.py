"""Frame time, memory peak and time to first frame against volume size: MIDA vs VTK.

    .venv/bin/python bench/bench_sizes.py [--sizes 64,128,256,512,1024] [--size 400] [--frames 12]
        [--large-frames 6] [--warmup 2] [--rounds 2] [--styles mida,dvr] [--rebuild] [--fresh]
        [--no-memory] [--no-doc]

For each edge n of --sizes, on the phantom of bench/phantom.py at n^3 (uint16; the same
normalised anatomy at every size, built slab by slab and reused from out/bench/sizes/):

 1. Frame time at SIZE x SIZE, sample distance 1 voxel, the transfer function and orbit
    cameras of bench/bench_render.py: the MIDA engine (styles mida and dvr, the scene's default
    texture format) in a fresh bpy process per round (bench_render.MidaBench's timed blocks:
    FrameRenderer.draw + read_texture), then VTK's GPU ray caster and CPU fixed-point mapper
    (bench/vtk_peer.py, each in its own process, on the same cameras); --rounds rounds
    alternating MIDA and VTK, frames pooled, medians. Whether MIDA drew the volume at full
    resolution is recorded from the cached entry (grid.reduction, its note).
 2. Time to first frame and memory, in a fresh process per size: bench/memory_load.py's
    render_once (scene for the .vdb, camera from the file's header, the first SIZE x SIZE
    bpy.ops.render.render(), peak resident size over the baseline from VmHWM reset through
    /proc/self/clear_refs), timed from cli.new_volume_scene to the end of that render; against
    the time openvdb alone takes to read the same file (openvdb.read in a fresh process, run
    before and after, the faster kept).
 3. Writes out/bench/sizes/results.json (sizes not run this time are kept from earlier runs,
    each with its own date and commit, unless --fresh), the plot docs/images/bench_sizes.png
    and the <!-- bench_sizes --> section of docs/benchmarks.md.

1024^3 needs about 12 GiB of memory for MIDA (check `free -g`) and minutes for VTK: run it on
its own (--sizes 1024) and it joins the earlier sizes' results.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import statistics
import subprocess
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

from bench_render import (  # noqa: E402
    DOC, CpuMeter, MidaBench, compare_images, cpu_model, exit_process,
    load_addon, machine_line, merge_vtk, run_vtk, source_state, update_doc_section, write_vdb)

MARK = "bench_sizes"
OUT = os.path.join(ROOT, "out", "bench", "sizes")
PLOT = os.path.join(ROOT, "docs", "images", "bench_sizes.png")
MiB = 2**20
VTK_MAPPERS = ("gpu", "fixed")
LARGE = 1024        # edges from here on time --large-frames frames (VTK's frames take seconds)
# Run from an export of a commit (git archive), so that others' uncommitted engine work is not timed,
# the commit the export was made from, which git cannot tell there
SOURCE_ENV = "MIDA_BENCH_COMMIT"


def engine_source() -> str:
    exported = os.environ.get(SOURCE_ENV)
    return f"commit {exported} (clean export of it)" if exported else source_state()


# The largest 3D texture the VTK GPU mapper gets here: llvmpipe refuses a 2 GiB one (the engine's
# bricks default to 1 GiB too, volume/bricks.py); beyond it vtk_peer splits the volume (SetPartitions).
VTK_TEXTURE_BYTES = 1 << 30


def vtk_partitions(n: int):
    """[k, k, k] blocks for VTK's GPU mapper so that each uint16 block fits VTK_TEXTURE_BYTES; None: one."""
    k = 1
    while n ** 3 * 2 / k ** 3 > VTK_TEXTURE_BYTES:
        k *= 2
    return [k, k, k] if k > 1 else None


def volume_paths(out: str, n: int):
    return os.path.join(out, f"phantom{n}.npy"), os.path.join(out, f"phantom{n}.vdb")


def commit() -> str:
    if os.environ.get(SOURCE_ENV):
        return os.environ[SOURCE_ENV]
    try:
        return subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def frames_for(args, n: int) -> int:
    return args.large_frames if n >= LARGE else args.frames


# ---------------------------------------------------------------------------
# children (each in its own process)

def child_build(args, n: int) -> dict:
    """uint16 .npy for VTK, then the float32 .vdb for MIDA written from it slab by slab."""
    import phantom
    npy, vdb_path = volume_paths(args.out, n)
    t0 = time.perf_counter()
    tmp = npy[:-4] + ".part.npy"
    phantom.save_phantom_npy(tmp, n)
    os.replace(tmp, npy)
    build_s = time.perf_counter() - t0
    load_addon()
    t0 = time.perf_counter()
    # A read-only memory map: write_grid converts it to float32 one slab at a time.
    write_vdb(vdb_path, np.load(npy, mmap_mode="r"))
    return {"n": n, "build_s": round(build_s, 2), "write_s": round(time.perf_counter() - t0, 2),
            "npy_bytes": os.path.getsize(npy), "vdb_bytes": os.path.getsize(vdb_path)}


class SizeBench(MidaBench):
    """bench_render's MIDA side on a volume that may load reduced (block means of a grid over the
    texture size or memory budget), so MidaBench's full-resolution assertions do not hold: the
    cameras frame the loaded box (the same world box either way) and the reduction is recorded."""

    def check_grid(self, grid):
        """Any resolution: resolution() records how the engine holds the volume."""
        self.texture_format = self.scene.mida.texture_format     # the scene's default

    def resolution(self) -> dict:
        """How the engine holds the volume: the loaded grid's reduction and shape, its bricks, and
        the notes and errors of the last frame (engine/status.py)."""
        from mida_paint.engine import status
        grid = self.entry.grid
        return {"reduction": int(getattr(grid, "reduction", 1)), "shape": list(grid.shape),
                "full_shape": list(getattr(grid, "full_shape", None) or grid.shape),
                "note": status.note_for(self.obj.name) or self.entry.note,
                "error": status.error_for(self.obj.name), **brick_layout(self.entry, self.texture_format)}


def brick_layout(entry, texture_format) -> dict:
    """The textures the engine splits the volume into (engine/volume_bricks.py; one where it has none)."""
    try:
        from mida_paint.engine import volume_bricks
    except ImportError:          # a tree from before bricking: one texture
        return {"bricks": 1}
    plan = volume_bricks.plan_for(entry, texture_format)
    if plan is None:
        return {"bricks": None}
    return {"bricks": plan.count, "brick_sizes": [list(size) for _, size in plan.bricks()]}


def child_frames(args, n: int, rnd: int) -> dict:
    """One MIDA round: a timed block per style (order rotated by the round), in a fresh process."""
    _, vdb_path = volume_paths(args.out, n)
    out_dir = os.path.join(args.out, str(n))
    os.makedirs(out_dir, exist_ok=True)
    args.frames = frames_for(args, n)
    bench = SizeBench(args, vdb_path, out_dir)
    if rnd == 0:
        if vtk_partitions(n):
            bench.params["gpu_partitions"] = vtk_partitions(n)
        with open(os.path.join(out_dir, "vtk_params.json"), "w") as f:
            json.dump(bench.params, f, indent=1)
    order = args.styles[rnd % len(args.styles):] + args.styles[:rnd % len(args.styles)]
    meter = CpuMeter()
    with meter:
        for style in order:
            bench.block(style, bench.texture_format)
    out = bench.results()
    out.pop("params")
    out.update(texture_format=bench.texture_format, resolution=bench.resolution(), cpu_meter=meter.summary())
    bench.timer.restore()
    return out


def child_first_frame(args, n: int) -> dict:
    """memory_load.render_once on the size's .vdb, timed from the scene's creation to the first frame."""
    import bpy
    import memory_load
    load_addon()
    from mida_paint.engine import status, volume_cache
    from mida_paint.operators import cli
    _, vdb_path = volume_paths(args.out, n)
    made = {}
    new_volume_scene = cli.new_volume_scene

    def timed_new_volume_scene(*a, **k):
        t0 = time.perf_counter()
        obj = new_volume_scene(*a, **k)
        made.update(scene_s=time.perf_counter() - t0, name=obj.name)
        return obj

    cli.new_volume_scene = timed_new_volume_scene
    # the bricked upload has its own phase (one texture: volume_cache.texture, already one)
    memory_load.PHASES.append(("mida_paint.engine.volume_bricks", "_upload", "brick_upload"))
    fmt = bpy.types.Scene.bl_rna.properties["mida"].fixed_type.properties["texture_format"].default
    t0 = time.perf_counter()
    r = memory_load.render_once(vdb_path, fmt, "engine", args.size)
    total = time.perf_counter() - t0
    entries = list(volume_cache._entries.values())
    grid = entries[0].grid if entries else None
    bricked = r["phases"].get("brick_upload")
    r.update(ttff_s=total - r["import_s"], scene_s=made.get("scene_s"),
             upload_s=(bricked or {}).get("seconds") or r.get("texture_upload_s"),
             bricks=(bricked or {}).get("calls") or 1,
             reduction=int(getattr(grid, "reduction", 1)) if grid is not None else None,
             note=(entries[0].note if entries else "") or status.note_for(made.get("name", "")),
             error=status.error_for(made.get("name", "")),
             dense_float32_bytes=n ** 3 * 4)
    r.pop("phases", None)
    return r


def child_openvdb(args, n: int) -> dict:
    """openvdb alone: read the size's grid (fresh process); seconds and peak over the baseline."""
    import bpy
    from memory_load import proc_status, reset_peak
    bpy.utils.expose_bundled_modules()
    import openvdb
    _, vdb_path = volume_paths(args.out, n)
    name = openvdb.readAllGridMetadata(vdb_path)[0].name
    base = proc_status()["VmRSS"]
    reset_peak()
    t0 = time.perf_counter()
    grid = openvdb.read(vdb_path, name)
    seconds = time.perf_counter() - t0
    peak = proc_status()["VmHWM"]
    return {"read_s": seconds, "peak_over_baseline": peak - base, "active_voxels": int(grid.activeVoxelCount())}


def run_child(flag: str, args, n: int, extra=()) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), flag, str(n), "--size", str(args.size),
           "--frames", str(args.frames), "--large-frames", str(args.large_frames), "--warmup",
           str(args.warmup), "--styles", ",".join(args.styles), "--range", *map(str, args.range),
           "--out", args.out, *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        sys.stderr.write(proc.stderr[-3000:])
        return {"failed": f"exit {proc.returncode}: {(proc.stderr.strip().splitlines() or ['no output'])[-1]}"}
    return json.loads(lines[-1])


# ---------------------------------------------------------------------------
# one size

def ensure_volume(args, n: int) -> dict:
    npy, vdb_path = volume_paths(args.out, n)
    if not args.rebuild and os.path.exists(npy) and os.path.exists(vdb_path):
        shape = np.load(npy, mmap_mode="r").shape
        if shape == (n, n, n):
            return {"n": n, "reused": True, "npy_bytes": os.path.getsize(npy),
                    "vdb_bytes": os.path.getsize(vdb_path)}
    print(f"  building the {n}^3 phantom", flush=True)
    built = run_child("--child-build", args, n)
    if "failed" in built:
        raise SystemExit(f"building the {n}^3 phantom failed: {built['failed']}")
    return built


def run_vtk_mapper(args, n: int, mapper: str, png_dir) -> dict:
    """One vtk_peer process for one mapper (so that one failing does not lose the other)."""
    npy, _ = volume_paths(args.out, n)
    peer_args = argparse.Namespace(frames=frames_for(args, n), warmup=args.warmup, vtk_mappers=mapper)
    try:
        return run_vtk(peer_args, npy, os.path.join(args.out, str(n), "vtk_params.json"), png_dir)
    except SystemExit as exc:
        return {"failed": str(exc)}


def bench_size(args, n: int) -> dict:
    print(f"{n}^3:", flush=True)
    rec = {"n": n, "voxels": n ** 3, "date": datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
           "commit": commit(), "engine_source": engine_source(), "frames": frames_for(args, n),
           "rounds": args.rounds, "warmup": args.warmup}
    rec["volume"] = ensure_volume(args, n)
    if not args.no_memory:
        reads = [run_child("--child-openvdb", args, n)]
        rec["first_frame"] = run_child("--child-first", args, n)
        reads.append(run_child("--child-openvdb", args, n))
        rec["openvdb_reads"] = reads
        ok = [r["read_s"] for r in reads if "read_s" in r]
        rec["openvdb_read_s"] = min(ok) if ok else None
        ff = rec["first_frame"]
        if "failed" not in ff:
            print(f"  first frame {ff['ttff_s']:.2f} s (openvdb read {rec['openvdb_read_s']:.2f} s), peak over "
                  f"baseline {(ff['peak_since_baseline'] - ff['baseline_rss']) / MiB:.0f} MiB", flush=True)
        else:
            print(f"  first frame FAILED: {ff['failed']}", flush=True)
    mida_rounds, vtk_rounds = [], {m: [] for m in VTK_MAPPERS}
    vtk_meter = CpuMeter()
    for rnd in range(args.rounds):
        m = run_child("--child-frames", args, n, ["--round", str(rnd)])
        mida_rounds.append(m)
        if "failed" in m:
            print(f"  MIDA round {rnd + 1} FAILED: {m['failed']}", flush=True)
            break
        for style, r in m["runs"].items():
            print(f"  MIDA {style}: {statistics.median(r['engine_frame_times_s']) * 1e3:.1f} ms", flush=True)
        with vtk_meter:
            for mapper in VTK_MAPPERS:
                vtk_rounds[mapper].append(run_vtk_mapper(args, n, mapper, os.path.join(args.out, str(n))
                                                         if rnd == 0 else None))
    rec["mida"] = pool_mida(mida_rounds)
    rec["vtk"] = {}
    for mapper, rounds in vtk_rounds.items():
        good = [r for r in rounds if "failed" not in r]
        rec["vtk"][mapper] = (merge_vtk(good)["results"][mapper] if good and len(good) == len(rounds)
                              else {"failed": next((r["failed"] for r in rounds if "failed" in r), "not run")})
        if good:
            rec["vtk_version"] = good[0]["vtk_version"]
            rec["vtk_renderer"] = good[0].get("renderer")
            rec["vtk_command"] = good[0].get("command")
    rec["vtk_cpu_meter"] = vtk_meter.summary()
    rec["images"] = same_view(args, n, rec)
    return rec


def pool_mida(rounds: list) -> dict:
    """The rounds' frame times pooled per style; the rest from the first round."""
    good = [r for r in rounds if "failed" not in r]
    if not good or len(good) < len(rounds):
        return {"failed": next((r["failed"] for r in rounds if "failed" in r), "not run")}
    out = {k: v for k, v in good[0].items() if k != "runs"}
    out["styles"] = {}
    for key in good[0]["runs"]:
        e = [t for r in good for t in r["runs"][key]["engine_frame_times_s"]]
        c = [t for r in good for t in r["runs"][key]["call_frame_times_s"]]
        first = good[0]["runs"][key]
        out["styles"][first["style"]] = {
            "format": first["format"], "frames": len(e), "median_s": statistics.median(e), "min_s": min(e),
            "max_s": max(e), "call_median_s": statistics.median(c),
            "round_medians_s": [r["runs"][key]["engine_median_s"] for r in good],
            "first_call_s": first["first_call_s"], "image": first.get("image"), "engine_frame_times_s": e}
    out["cpu_meters"] = [r["cpu_meter"] for r in good]
    return out


def same_view(args, n: int, rec: dict) -> dict:
    """MIDA dvr against each VTK mapper's image of the first camera (silhouette IoU, mean difference)."""
    d = os.path.join(args.out, str(n))
    fmt = (rec["mida"].get("texture_format") or "R32F")
    mida_png = os.path.join(d, f"mida_{fmt}_dvr.png")
    out = {}
    for mapper in VTK_MAPPERS:
        vtk_png = os.path.join(d, f"vtk_{mapper}.png")
        if os.path.exists(mida_png) and os.path.exists(vtk_png) and "failed" not in rec["vtk"].get(mapper, {}):
            out[mapper] = compare_images(mida_png, vtk_png)
    return out


# ---------------------------------------------------------------------------
# report

def median_ms(rec: dict, renderer: str, stat: str = "median_s"):
    """Median (stat="min_s": fastest) frame time in ms of 'mida' / 'dvr' (MIDA styles) or 'gpu' /
    'fixed' (VTK); None if missing."""
    if renderer in VTK_MAPPERS:
        r = rec.get("vtk", {}).get(renderer, {})
    else:
        r = rec.get("mida", {}).get("styles", {}).get(renderer, {})
    return r[stat] * 1e3 if stat in r else None


def full_resolution(rec: dict):
    """True / False from the MIDA frame rounds' cached entry (None when they failed)."""
    res = rec.get("mida", {}).get("resolution")
    if not res:
        return None
    return res["reduction"] == 1 and not res.get("error")


RENDERERS = [("mida", "MIDA, mida style"), ("dvr", "MIDA, dvr style (VTK's transfer function)"),
             ("gpu", "VTK GPU ray cast"), ("fixed", "VTK fixed point (CPU)")]
STYLE = {"mida": dict(color="tab:red", marker="o"), "dvr": dict(color="tab:orange", marker="s"),
         "gpu": dict(color="tab:blue", marker="^"), "fixed": dict(color="tab:green", marker="v")}


def size_axis(ax, results: list) -> None:
    """Log voxel axis ticked at the sizes, labelled n^3; log y axis ticked at 1, 2, 5 x 10^k."""
    from matplotlib.ticker import FuncFormatter, LogLocator
    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.set_xscale("log")
    ax.set_xticks([r["voxels"] for r in results], [f"{r['n']}^3" for r in results])
    ax.minorticks_off()
    ax.set_xlabel("volume size (voxels, log)")


def plot(results: list, path: str, size: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(16, 5.2))
    for key, label in RENDERERS:
        pts = [(r["voxels"], median_ms(r, key), r) for r in results if median_ms(r, key) is not None]
        if not pts:
            continue
        ax1.plot([p[0] for p in pts], [p[1] for p in pts], label=label, lw=1.8, **STYLE[key])
        fastest = [(r["voxels"], median_ms(r, key, "min_s")) for _, _, r in pts]
        ax1.plot([p[0] for p in fastest], [p[1] for p in fastest], lw=0.8, ls="--", alpha=0.6,
                 color=STYLE[key]["color"])
        if key == "mida":       # how the engine held the volume, where not as one full-resolution texture
            for v, t, r in pts:
                res = r["mida"]["resolution"]
                text = (f"1/{res['reduction']} res." if full_resolution(r) is False else
                        f"{res['bricks']} bricks" if (res.get("bricks") or 1) > 1 else "")
                if text:
                    ax1.annotate(text, (v, t), textcoords="offset points", xytext=(-50, 8), fontsize=8,
                                 color=STYLE[key]["color"])
    # a cost proportional to the edge (samples per ray), through the first MIDA point
    base = next(((r["voxels"], median_ms(r, "mida")) for r in results if median_ms(r, "mida")), None)
    if base:
        vs = np.array([r["voxels"] for r in results], dtype=float)
        ax1.plot(vs, base[1] * (vs / base[0]) ** (1 / 3), "k:", lw=1, label="∝ edge (voxels^1/3)")
    ax1.plot([], [], lw=0.8, ls="--", color="gray", label="fastest frame (thin dashed)")
    ax1.set(yscale="log", ylabel="frame time, median ms (log)", title=f"Frame time at {size}x{size}, step 1 voxel")
    size_axis(ax1, results)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    mem = [r for r in results if "ttff_s" in r.get("first_frame", {})]
    if mem:
        vs = [r["voxels"] for r in mem]
        ax2.plot(vs, [r["first_frame"]["ttff_s"] for r in mem], label="MIDA: scene to first frame",
                 color="tab:red", marker="o")
        ax2.plot(vs, [r["first_frame"]["first_frame_s"] for r in mem], label="MIDA: first render.render()",
                 color="tab:red", marker="o", ls="--", alpha=0.6)
        ax2.plot(vs, [r["openvdb_read_s"] for r in mem], label="openvdb alone: read the file",
                 color="tab:gray", marker="D")
        ax2.set(yscale="log", ylabel="seconds (log)", title="Time to first frame (fresh process per size)")
        size_axis(ax2, mem)
        ax2.grid(True, which="both", alpha=0.3)
        ax2.legend(fontsize=8)
        ax3.plot(vs, [(r["first_frame"]["peak_since_baseline"] - r["first_frame"]["baseline_rss"]) / MiB
                      for r in mem], label="MIDA: peak over baseline, first frame", color="tab:red", marker="o")
        ax3.plot(vs, [r["voxels"] * 4 / MiB for r in mem], label="dense float32 size", color="k", ls=":")
        ax3.plot(vs, [r["voxels"] * 4 * 2.5 / MiB for r in mem], label="2.5x dense (issue 12 target)",
                 color="k", ls="--", lw=0.8)
        reads = [(r["voxels"], min(x["peak_over_baseline"] for x in r["openvdb_reads"] if "read_s" in x) / MiB)
                 for r in mem if any("read_s" in x for x in r["openvdb_reads"])]
        ax3.plot([p[0] for p in reads], [p[1] for p in reads], label="openvdb alone: peak of the read",
                 color="tab:gray", marker="D")
        ax3.set(yscale="log", ylabel="MiB (log)", title="Memory peak (VmHWM over baseline)")
        size_axis(ax3, mem)
        ax3.grid(True, which="both", alpha=0.3)
        ax3.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def slopes(results: list, key: str, stat: str = "median_s") -> list:
    """Local exponents of time against voxels between neighbouring sizes (t ~ voxels^a), and the
    whole range's last."""
    pts = [(r["voxels"], median_ms(r, key, stat)) for r in results if median_ms(r, key, stat)]
    pairs = list(zip(pts, pts[1:])) + ([(pts[0], pts[-1])] if len(pts) > 2 else [])
    return [(a[0], b[0], math.log(b[1] / a[1]) / math.log(b[0] / a[0])) for a, b in pairs]


def with_rounds(rec: dict, renderer: str) -> str:
    """The median, and the rounds' medians after it: "258 (205/330)"."""
    r = (rec.get("vtk", {}).get(renderer) if renderer in VTK_MAPPERS
         else rec.get("mida", {}).get("styles", {}).get(renderer)) or {}
    if "median_s" not in r:
        return "-"
    rounds = "/".join(fmt_ms(t * 1e3) for t in r.get("round_medians_s", []))
    return f"{fmt_ms(r['median_s'] * 1e3)}" + (f" ({rounds})" if rounds else "")


def fmt_ms(t):
    return f"{t:.0f}" if t is not None and t >= 10 else (f"{t:.1f}" if t is not None else "-")


def ratio(a, b):
    return f"{a / b:.2f}" if a is not None and b else "-"


def report(args, results: list, command: str) -> str:
    L = ["## Frame time, memory and first frame against volume size (`bench/bench_sizes.py`)", ""]
    first = results[0]
    gl = next((r["mida"].get("gl") for r in results if r.get("mida", {}).get("gl")), None) or {}
    runs = {}
    for r in results:       # the invocations the sizes come from, in order
        key = (r.get("run_started", r["date"]), r["engine_source"], r.get("command", command))
        runs.setdefault(key, []).append(f"{r['n']}^3")
    for (started, source, cmd), sizes in sorted(runs.items()):
        L.append(f"- Run of {', '.join(sizes)}: started {started}; engine source {source}; command `{cmd}`")
    L.append(f"- Machine: {machine_line()}")
    L.append(f"- Blender (bpy) {first.get('mida', {}).get('blender', '?')}, OpenGL `{gl.get('renderer')}` "
             f"`{gl.get('version')}`; VTK {first.get('vtk_version', '?')} on `{first.get('vtk_renderer')}`")
    if os.environ.get(SOURCE_ENV) or any("clean export" in source for _, source, _ in runs):
        L.append(f"- Run from a `git archive` export of the commit (so that uncommitted work of others in the "
                 f"checkout is not timed), with {SOURCE_ENV}=<commit> naming it and --out / --doc / --plot "
                 "pointing into the checkout.")
    L.append(f"- Workload: the phantom of `bench/phantom.py` at n^3 (uint16 .npy for VTK, float32 .vdb for "
             f"MIDA, voxel size 1, the same world box), {args.size}x{args.size} px, range "
             f"[{args.range[0]:g}, {args.range[1]:g}], step 1 voxel (sample_rate 1 / sample distance 1), "
             f"VTK's transfer function of bench_render (opacity and grey 0 -> 1 over the range); orbit cameras "
             f"of bench_render (elevation {args.elevation:g} deg, one azimuth per frame); per size and renderer "
             f"{first['rounds']} rounds x the frames in the table, each round after {first['warmup']} warm-up "
             "frames, MIDA and VTK rounds alternating, frames pooled, medians. MIDA: a fresh process per "
             "round, one jittered sample a pixel; its frame = FrameRenderer.draw + read_texture (as in "
             "bench_render). VTK: each mapper in its own process per round, Render() + WaitForCompletion().")
    L.append(f"- Not part of `./mida bench`: with {LARGE}^3 the sweep takes about 10 minutes and a 13 GiB memory "
             f"peak (check `free -g`); `--sizes 64,128,256,512` about 3 minutes. Fewer frames from {LARGE}^3 on "
             "(--large-frames), where a VTK GPU frame takes seconds.")
    fmts = sorted({r["mida"].get("texture_format") for r in results if r.get("mida", {}).get("texture_format")})
    L.append(f"- MIDA texture format: {', '.join(fmts) or '-'}, the scene's default (Volume Precision), at every "
             "size" + (": the engine picks no other format for large data on this tree." if fmts == ["R32F"] else "."))
    L.append("")
    L.append(f"![frame time, first frame and memory against volume size]"
             f"({os.path.relpath(args.plot, os.path.dirname(args.doc))})")
    L.append("")
    L.append("| n^3 | voxels | MIDA resolution | frames | MIDA mida ms | MIDA dvr ms | VTK GPU ms | VTK fixed ms "
             "| mida / VTK GPU | dvr / VTK GPU | mida / VTK fixed | dvr / VTK fixed "
             "| fastest frames ms: mida / dvr / GPU / fixed | other CPU use |")
    L.append("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|")
    failures = []
    for r in results:
        t = {k: median_ms(r, k) for k, _ in RENDERERS}
        res = r.get("mida", {}).get("resolution")
        if res is None:
            shown = "failed: " + r.get("mida", {}).get("failed", "?")
        elif res.get("error"):
            shown = "error: " + res["error"]
        elif res["reduction"] == 1:
            shown = "full" + (f" ({res['bricks']} bricks)" if (res.get("bricks") or 1) > 1 else "")
        else:
            shown = f"**1/{res['reduction']}** ({'x'.join(map(str, res['shape']))})"
        other = [m.get("other_cpu_frac", 0) for m in r.get("mida", {}).get("cpu_meters", [])]
        other.append(r.get("vtk_cpu_meter", {}).get("other_cpu_frac", 0))
        failures += [f"{r['n']}^3 VTK {k}: {v['failed']}" for k, v in r.get("vtk", {}).items() if "failed" in v]
        L.append(f"| {r['n']}^3 | {r['voxels']:.3g} | {shown} | {r['frames']} x {r['rounds']} | {with_rounds(r, 'mida')} "
                 f"| {with_rounds(r, 'dvr')} | {with_rounds(r, 'gpu')} | {with_rounds(r, 'fixed')} | {ratio(t['mida'], t['gpu'])} "
                 f"| {ratio(t['dvr'], t['gpu'])} | {ratio(t['mida'], t['fixed'])} | {ratio(t['dvr'], t['fixed'])} "
                 f"| {' / '.join(fmt_ms(median_ms(r, k, 'min_s')) for k, _ in RENDERERS)} "
                 f"| {100 * max(other):.0f}% |")
    L.append("")
    if failures:
        L.append("Failed: " + "; ".join(failures) + ".")
        L.append("")
    split = [f"{r['n']}^3 as {'x'.join(map(str, r['vtk']['gpu']['partitions']))} blocks" for r in results
             if (r.get("vtk", {}).get("gpu", {}).get("partitions") or [1])[0] > 1]
    L.append("Frame times: median of the pooled frames, the rounds' medians in brackets. "
             + (f"VTK's GPU mapper gets the volume {', '.join(split)} (`SetPartitions`; llvmpipe refuses one "
                "2 GiB 3D texture), all other sizes as one texture. " if split else "")
             + "*MIDA resolution*: how the engine held the volume for the timed frames (the cached entry's "
             "grid.reduction, 1/k = block means of k^3 voxels, and its brick plan, engine/volume_bricks.py; "
             "the engine's note in the render report is quoted below). "
             "*Other CPU use*: the largest share of the 2 CPUs that other processes took during a size's MIDA "
             "or VTK rounds (the machine is shared).")
    mem = [r for r in results if "ttff_s" in r.get("first_frame", {})]
    if mem:
        L.append("")
        L.append("| n^3 | .vdb MiB | dense float32 MiB | openvdb read s | MIDA scene to first frame s "
                 "| of which `render.render()` s | **first frame / openvdb read** | MIDA first frame resolution "
                 "| peak over baseline MiB | **peak / dense** | openvdb read peak MiB |")
        L.append("|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|")
        for r in mem:
            ff = r["first_frame"]
            peak = ff["peak_since_baseline"] - ff["baseline_rss"]
            dense = r["voxels"] * 4
            read_peak = min(x["peak_over_baseline"] for x in r["openvdb_reads"] if "read_s" in x)
            res = ("full" + (f" ({ff['bricks']} bricks)" if (ff.get("bricks") or 1) > 1 else ""))                    if ff.get("reduction") == 1 and not ff.get("error") else (
                f"error: {ff['error']}" if ff.get("error") else f"**1/{ff.get('reduction')}**")
            L.append(f"| {r['n']}^3 | {r['volume']['vdb_bytes'] / MiB:.0f} | {dense / MiB:.0f} "
                     f"| {r['openvdb_read_s']:.3f} | {ff['ttff_s']:.2f} | {ff['first_frame_s']:.2f} "
                     f"| **{ff['ttff_s'] / r['openvdb_read_s']:.2f}** | {res} | {peak / MiB:.0f} "
                     f"| **{peak / dense:.2f}** | {read_peak / MiB:.0f} |")
        L.append("")
        failed = [f"{r['n']}^3 ({r['first_frame']['failed']})" for r in results
                  if "failed" in r.get("first_frame", {})]
        if failed:
            L.append(f"First frame failed: {'; '.join(failed)}.")
            L.append("")
        L.append(f"First frame: a fresh process per size runs `bench/memory_load.py`'s `render_once` (scenario "
                 f"*engine*: the scene for the .vdb, the camera from the file's header, the range set, then one "
                 f"{args.size}x{args.size} `bpy.ops.render.render()` at one sample a pixel, in the scene's default "
                 "texture format), timed from `cli.new_volume_scene` to the end of that render (bpy already "
                 "imported). Peak: VmHWM over the resident size after the scene was made, reset there through "
                 "`/proc/self/clear_refs` (as memory_load.py). openvdb read: `openvdb.read` of the same file in "
                 "a fresh process, before and after the MIDA process, the faster kept (the file in the page "
                 "cache both times).")
    for r in results:
        note = r.get("mida", {}).get("resolution", {}).get("note")
        if note:
            L.append("")
            L.append(f"Engine note at {r['n']}^3: \"{note}\"")
    L += bullets_findings(results)
    return "\n".join(L) + "\n"


def bullets_findings(results: list) -> list:
    from bench_render import bullets
    out = []
    for key, label in RENDERERS:
        s = slopes(results, key)
        if s:
            fastest = slopes(results, key, "min_s")
            out.append(f"{label}: time ~ voxels^a with a = " + ", ".join(
                f"{a:.2f} ({round(v0 ** (1 / 3))}^3 -> {round(v1 ** (1 / 3))}^3)" for v0, v1, a in s)
                + " on the medians (on the fastest frames: " + ", ".join(f"{a:.2f}" for _, _, a in fastest) + ")"
                + f"; {median_ms(results[0], key) and fmt_ms(median_ms(results[0], key))} ms at "
                f"{results[0]['n']}^3 to {fmt_ms(median_ms([r for r in results if median_ms(r, key)][-1], key))} ms "
                f"at {[r for r in results if median_ms(r, key)][-1]['n']}^3.")
    out.append("a = 1/3 is a ray caster's ideal at a fixed image size (the samples a ray takes grow with the "
               "edge, the rays do not); a = 1 would be a cost proportional to the voxels (uploads, "
               "per-voxel passes, or texture caches that no longer hold the working set).")
    for r in results:
        t = {k: median_ms(r, k) for k, _ in RENDERERS}
        if t["mida"] and t["gpu"] and t["fixed"]:
            out.append(f"{r['n']}^3: MIDA mida {ratio(t['mida'], t['gpu'])}x / dvr {ratio(t['dvr'], t['gpu'])}x "
                       f"VTK GPU's frame time, mida {ratio(t['mida'], t['fixed'])}x / dvr "
                       f"{ratio(t['dvr'], t['fixed'])}x VTK fixed point's"
                       + ("" if full_resolution(r) else " (MIDA at reduced resolution: not the same work)") + ".")
    both = [r for r in results if median_ms(r, "mida") and median_ms(r, "gpu") and median_ms(r, "fixed")]
    if len(both) > 1:
        lo, hi = both[0], both[-1]
        out.append(f"From {lo['n']}^3 to {hi['n']}^3 MIDA's mida frame goes from "
                   f"{ratio(median_ms(lo, 'mida'), median_ms(lo, 'gpu'))}x to "
                   f"{ratio(median_ms(hi, 'mida'), median_ms(hi, 'gpu'))}x VTK GPU's and from "
                   f"{ratio(median_ms(lo, 'mida'), median_ms(lo, 'fixed'))}x to "
                   f"{ratio(median_ms(hi, 'mida'), median_ms(hi, 'fixed'))}x VTK fixed point's: VTK's GPU "
                   "mapper samples every step through the box, MIDA skips the macro cells its range cannot "
                   "see, and VTK's fixed-point mapper skips empty space too (its min/max volume).")
    for r in results:
        res = r.get("mida", {}).get("resolution") or {}
        if (res.get("bricks") or 1) > 1:
            out.append(f"At {r['n']}^3 MIDA draws the volume at full resolution from {res['bricks']} bricks "
                       "(engine/volume_bricks.py): each sample picks its brick, a cost the one-texture sizes "
                       "do not pay (measured alone by bench/bench_bricks.py, docs/architecture.md), so that "
                       "step of the curve mixes the size and the bricking.")
    small = results[0]
    if median_ms(small, "mida") and small["n"] <= 128:
        out.append(f"At {small['n']}^3 the frame is nearly all fixed cost ({fmt_ms(median_ms(small, 'mida'))} ms "
                   f"for MIDA, {fmt_ms(median_ms(small, 'fixed'))} ms for VTK fixed point): the {small.get('mida', {}).get('styles', {}).get('mida', {}).get('format', '')} "
                   "frame's passes over the 400x400 image and its read-back, which do not grow with the volume.")
    mem = [r for r in results if "ttff_s" in r.get("first_frame", {})]
    for r in mem:
        if r["n"] not in (512, 1024):
            continue
        ff = r["first_frame"]
        peak = (ff["peak_since_baseline"] - ff["baseline_rss"]) / (r["voxels"] * 4)
        out.append(f"{r['n']}^3 first frame: {ff['ttff_s']:.2f} s from the scene's creation, "
                   f"{ff['ttff_s'] / r['openvdb_read_s']:.2f}x openvdb's read of the file "
                   f"({r['openvdb_read_s']:.2f} s; issue 12 asks at most 1.5x, there from opening a .blend); "
                   f"VDB read {ff.get('vdb_read_s') or 0:.2f} s and texture upload {ff.get('upload_s') or 0:.2f} s "
                   f"inside the first render.render() of {ff['first_frame_s']:.2f} s; memory peak {peak:.2f}x the "
                   "dense float32 size (issue 12 asks at most 2.5x at 512^3).")
    if len(mem) > 1:
        fixed = (mem[0]["first_frame"]["peak_since_baseline"] - mem[0]["first_frame"]["baseline_rss"]) / MiB
        out.append(f"The small sizes' memory peaks are the render set-up (GPU context, render result: about "
                   f"{fixed:.0f} MiB at {mem[0]['n']}^3), not the volume; their first frames are shader "
                   "compilation and set-up.")
    views = [(r["n"], r["images"]) for r in results if r.get("images")]
    if views:
        diffs = [v.get("mean_abs_diff") for _, im in views for v in im.values() if v.get("mean_abs_diff") is not None]
        out.append("Same view (the first camera, MIDA dvr against VTK GPU / VTK fixed point, "
                   f"`{os.path.relpath(OUT, ROOT)}/<n>/*.png`): silhouette IoU "
                   + ", ".join(f"{n}^3 " + " / ".join(str(im[m].get("iou")) if m in im else "-" for m in VTK_MAPPERS)
                               for n, im in views)
                   + (f"; mean |difference| {min(diffs):.2f} to {max(diffs):.2f} of 255." if diffs else "."))
    out.append("Both VTK mappers and the MIDA engine run on the CPU here (Mesa llvmpipe for the 'GPU' ones), "
               "one run on a shared 2-CPU machine: ratios within a size are from the same minutes, absolute "
               "times move by up to 2x between runs.")
    return bullets("Findings", out)


# ---------------------------------------------------------------------------

def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="64,128,256,512,1024", help="volume edges, comma separated; an empty "
                    "list rewrites the plot and the section from results.json")
    ap.add_argument("--size", type=int, default=400, help="square image size in pixels")
    ap.add_argument("--frames", type=int, default=12, help="timed frames a round (one azimuth each)")
    ap.add_argument("--large-frames", type=int, default=6, help=f"timed frames a round from {LARGE}^3 on")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="alternating MIDA / VTK rounds, frames pooled")
    ap.add_argument("--elevation", type=float, default=20.0)
    ap.add_argument("--styles", default="mida,dvr")
    ap.add_argument("--range", nargs=2, type=float, default=(1150.0, 3100.0), metavar=("LO", "HI"))
    ap.add_argument("--out", default=OUT)
    ap.add_argument("--rebuild", action="store_true", help="rebuild the phantom files even if present")
    ap.add_argument("--fresh", action="store_true", help="forget the results of sizes not run this time")
    ap.add_argument("--no-memory", action="store_true", help="skip the first-frame / memory processes")
    ap.add_argument("--no-doc", action="store_true", help="do not touch docs/ (results.json only)")
    ap.add_argument("--doc", default=DOC)
    ap.add_argument("--plot", default=PLOT)
    for flag in ("--child-build", "--child-frames", "--child-first", "--child-openvdb"):
        ap.add_argument(flag, type=int, metavar="N", help=argparse.SUPPRESS)
    ap.add_argument("--round", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.styles = [s.strip() for s in args.styles.split(",") if s.strip()]
    args.range = tuple(args.range)
    return args


def main(argv=None) -> int:
    args = parse(argv)
    for flag, fn in (("child_build", child_build), ("child_first", child_first_frame),
                     ("child_openvdb", child_openvdb)):
        if getattr(args, flag) is not None:
            print(json.dumps(fn(args, getattr(args, flag)), default=str), flush=True)
            return 0
    if args.child_frames is not None:
        print(json.dumps(child_frames(args, args.child_frames, args.round), default=str), flush=True)
        return 0

    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    started = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "results.json")
    kept = {}
    if not args.fresh and os.path.exists(path):
        with open(path) as f:
            kept = {r["n"]: r for r in json.load(f)["sizes"]}
    for n in [int(s) for s in args.sizes.split(",") if s.strip()]:
        rec = bench_size(args, n)
        rec.update(command=command, run_started=started)
        kept[n] = rec
        with open(path, "w") as f:        # after each size: a late failure keeps the earlier ones
            json.dump({"cpu": cpu_model(), "sizes": [kept[k] for k in sorted(kept)]}, f, indent=1, default=str)
    results = [kept[k] for k in sorted(kept)]
    print(f"\n{'n':>5} {'mida':>8} {'dvr':>8} {'gpu':>8} {'fixed':>8}  (median ms)  full res")
    for r in results:
        print(f"{r['n']:>5} " + " ".join(f"{fmt_ms(median_ms(r, k)):>8}" for k, _ in RENDERERS)
              + f"  {full_resolution(r)}")
    if not args.no_doc:
        plot(results, args.plot, args.size)
        print(f"wrote {args.plot}")
        update_doc_section(args.doc, MARK, report(args, results, command))
        print(f"updated {args.doc}")
    return 0


if __name__ == "__main__":
    exit_process(main())
