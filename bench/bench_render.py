"""MIDA vs VTK frame-time benchmark on the 256^3 CT-like phantom (or, --real-ct, on the real CT of
bench/real_ct.py, into its own section bench_render_real_ct and out/bench/real_ct/).

    .venv/bin/python bench/bench_render.py [--frames 24] [--warmup 3] [--size 400]
        [--range 1150 3100] [--formats R32F,R16F] [--styles dvr,mida] [--no-doc]

One run:
 1. builds the uint16 phantom (bench/phantom.py), saves it as .npy (for VTK)
    and as a float32 .vdb with voxel size 1 and voxel (0,0,0) centred on the
    world origin, i.e. the same world box as VTK image data (spacing 1, origin 0);
 2. renders it with the MIDA engine through bpy.ops.render.render() at
    SIZE x SIZE, sample_rate 1 (1 voxel step = VTK sample distance 1), default
    jitter, for each texture format and style, on an orbit of cameras placed by
    operators.cli.place_orbit_camera (one azimuth per frame, warm-up frames
    first). Each frame is timed twice: the whole render() operator call, and the
    engine's own work (FrameRenderer.accumulate + read_texture of every band,
    which includes the GPU wait: using the drawn texture and the read synchronise);
 3. converts the same Blender cameras to vtk_peer.py params (eye, focal point =
    box centre, view up, vertical view angle from the projection matrix, clip
    range) and runs bench/vtk_peer.py in a subprocess (VTK and bpy must not
    share a process);
 4. prints medians and ratios, writes out/bench/*.png (MIDA and VTK views of
    the first camera) and results.json, and replaces the <!-- bench_render -->
    section of docs/benchmarks.md.

Styles: "dvr" is the MIDA engine with gamma -1 (direct volume rendering),
white base colour, no brightness compensation and opacity 1, which is exactly
VTK's transfer function of the peer (opacity and grey ramp 0 -> 1 over
[lo, hi], nothing above hi), so both images should match; "dvr_shaded" is the
same with Blinn-Phong shading by the headlight, against VTK's mappers with
ShadeOn and the same ambient, diffuse, specular and shininess; "dvr_sun" the
same lit by a sun (SUN_TOWARDS) in both, "dvr_shadowed" that with the sun's
shadows (the illumination volume) against VTK's GPU mapper with volumetric
shadows (VTK_SHADOWS; its fixed-point mapper has none); "mida" is the
add-on's default style (gamma 0, MIDA accumulation) on the same range; the mode
styles (MODE_STYLES) are the modes with the settings a user would pick. Each
style is held against the VTK blend mode that does the same work (PEER_OF):
composite, composite shaded, MAXIMUM_INTENSITY, MINIMUM_INTENSITY.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
DOC = os.path.join(ROOT, "docs", "benchmarks.md")
DEFAULT_OUT = os.path.join(ROOT, "out", "bench")
MARK = "bench_render"

sys.path.insert(0, BENCH)


# ---------------------------------------------------------------------------
# helpers shared with memory_load.py (bpy-free)

def load_addon():
    """Import the source tree as the package `mida_paint` (tools/mida_cli.py) and register it."""
    import bpy  # noqa: F401
    if "mida_paint" in sys.modules:
        return sys.modules["mida_paint"]
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import mida_cli
    module = mida_cli.load_addon()
    module.register()
    return module


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def total_ram_gib() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return float("nan")


def machine_line() -> str:
    return (f"{cpu_model()}, {os.cpu_count()} logical CPUs, {total_ram_gib():.1f} GiB RAM, "
            f"{platform.system()} {platform.release()}, Python {platform.python_version()}")


def source_state() -> str:
    """Commit of the tree the engine was loaded from, and uncommitted engine files, if any."""
    try:
        head = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--", "engine", "gpu_shaders",
                                "volume", "reference", "props.py", "operators"],
                               capture_output=True, text=True, timeout=10).stdout.split("\n")
    except (OSError, subprocess.SubprocessError):
        return "unknown (no git)"
    if not head:
        return "unknown (not a git checkout)"
    files = [ln[3:] for ln in dirty if ln.strip()]
    return f"commit {head}" + (f" + uncommitted changes in {', '.join(files)}" if files else " (clean)")


def bullets(title: str, lines) -> list:
    """A titled bullet list for a report (lines appended to its list of lines)."""
    return ["", f"{title}:", ""] + [f"- {line}" for line in lines]


def write_results(path: str, data, doc: str = None, marker: str = None, report=None) -> None:
    """Save a bench's raw results as JSON and, when doc is given, rewrite its section there
    with report() (called only then)."""
    with open(path, "w") as f:
        json.dump(data, f, indent=1, default=str)
    if doc:
        update_doc_section(doc, marker, report())
        print(f"updated {os.path.relpath(doc, ROOT)}")


def exit_process(code: int) -> None:
    """End a bench process without bpy's slow interpreter teardown."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def update_doc_section(path: str, marker: str, body: str, title: str = "# Benchmarks") -> None:
    """Replace (or append) the text between <!-- marker --> and <!-- /marker -->; keep the rest."""
    start, end = f"<!-- {marker} -->", f"<!-- /{marker} -->"
    block = f"{start}\n{body.rstrip()}\n{end}\n"
    text = ""
    if os.path.exists(path):
        with open(path, encoding="utf-8") as f:
            text = f.read()
    if not text.strip():
        text = f"{title}\n\nSections between `<!-- name -->` markers are rewritten by the script that owns them.\n\n"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end) + r"\n?", re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _m: block, text, count=1)
    else:
        text = text.rstrip() + "\n\n" + block
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def write_vdb(path: str, values: np.ndarray, voxel_size=(1.0, 1.0, 1.0)) -> None:
    """Float32 grid, voxel size 1 (or voxel_size), voxel (0,0,0) centred at the origin; every voxel active.

    The background is below every value so that no voxel is pruned and the
    leaf bounding box (what the engine loads) is exactly the array.
    """
    from mida_paint.engine import volume_cache
    from mida_paint.volume import vdb
    background = float(values.min()) - 1.0
    vdb.write_dense(volume_cache.bundled_openvdb(), path, values, voxel_size, background=background)


# ---------------------------------------------------------------------------
# MIDA side (inside the bpy process)

class EngineTimer:
    """Times the engine's work inside MIDA_RenderEngine.render (this process only): each band's
    FrameRenderer.accumulate (its draws and their running mean, where llvmpipe waits for the draw:
    binding a drawn texture waits for it) + read_texture; a draw outside an accumulation (the
    viewport's) is timed on its own."""

    def __init__(self):
        from mida_paint.engine import frame, render_engine
        self.frame_mod, self.engine_mod = frame, render_engine
        self.orig_draw = frame.FrameRenderer.draw
        self.orig_accumulate = getattr(frame.FrameRenderer, "accumulate", None)
        self.orig_read = render_engine.read_texture
        self.seconds = 0.0
        self.cpu_seconds = 0.0       # the process's CPU time over the same spans, all its threads (llvmpipe's)
        self.bands = 0
        self.gl = None
        self.probe_readback = False
        self.readback_s = 0.0
        self.accumulating = False
        timer = self

        def draw(renderer, snap, view, report_error, *more, **options):
            if timer.gl is None:
                import gpu
                timer.gl = {
                    "renderer": gpu.platform.renderer_get(),
                    "vendor": gpu.platform.vendor_get(),
                    "version": gpu.platform.version_get(),
                    "backend": gpu.platform.backend_type_get(),
                }
            if timer.accumulating:
                return timer.orig_draw(renderer, snap, view, report_error, *more, **options)
            t0, c0 = time.perf_counter(), time.process_time()
            out = timer.orig_draw(renderer, snap, view, report_error, *more, **options)
            timer.seconds += time.perf_counter() - t0
            timer.cpu_seconds += time.process_time() - c0
            timer.bands += 1
            return out

        def accumulate(renderer, *args, **options):
            t0, c0 = time.perf_counter(), time.process_time()
            timer.accumulating = True
            try:
                out = timer.orig_accumulate(renderer, *args, **options)
            finally:
                timer.accumulating = False
            timer.seconds += time.perf_counter() - t0
            timer.cpu_seconds += time.process_time() - c0
            timer.bands += 1
            return out

        def read(texture, channels):
            t0, c0 = time.perf_counter(), time.process_time()
            out = timer.orig_read(texture, channels)
            timer.seconds += time.perf_counter() - t0
            timer.cpu_seconds += time.process_time() - c0
            if timer.probe_readback:
                # Second read of an already finished texture: the copy cost alone.
                t1 = time.perf_counter()
                timer.orig_read(texture, channels)
                timer.readback_s += time.perf_counter() - t1
            return out

        frame.FrameRenderer.draw = draw
        if self.orig_accumulate is not None:
            frame.FrameRenderer.accumulate = accumulate
        render_engine.read_texture = read
        self.last_color = None
        render_engine.CAPTURE_HOOKS.append(self._capture)

    def _capture(self, color, depth):
        self.last_color = color

    def reset(self):
        self.seconds, self.cpu_seconds, self.bands, self.readback_s = 0.0, 0.0, 0, 0.0

    def restore(self):
        self.frame_mod.FrameRenderer.draw = self.orig_draw
        if self.orig_accumulate is not None:
            self.frame_mod.FrameRenderer.accumulate = self.orig_accumulate
        self.engine_mod.read_texture = self.orig_read
        self.engine_mod.CAPTURE_HOOKS.remove(self._capture)


# The rendering modes' styles (modes/): each mode with the settings a user would pick on this phantom
MODE_STYLES = {
    "mida_shaded": dict(mode="mida", shade=True),
    "dvr1d": dict(mode="dvr", absorption=0.05),
    "dvr1d_shaded": dict(mode="dvr", absorption=0.05, shade=True),
    "mip": dict(mode="mip"),
    "minip": dict(mode="minip"),
    "iso": dict(mode="iso"),
}

# The VTK variant (vtk_peer.VARIANTS, after "gpu" / "fixed") doing the same work as a style: the same
# transfer function for dvr and dvr_shaded, the same blend for the others (dvr1d_shaded's ramp differs
# from VTK's grey ramp: a timing peer only). Styles without one (iso) are timed alone.
PEER_OF = {"dvr": "", "mida": "", "dvr1d": "", "dvr_shaded": "_shaded", "mida_shaded": "_shaded",
           "dvr1d_shaded": "_shaded", "mip": "_mip", "minip": "_minip", "dvr_sun": "_sun",
           "dvr_shadowed": "_shadowed"}
# The mappers a peer suffix exists for (VTK's fixed-point mapper has no volumetric shadows)
PEER_MAPPERS = {"_shadowed": ("gpu",)}
# The sun of the sun-lit styles (dvr_sun, dvr_shadowed: light_source SCENE) and of VTK's *_sun /
# gpu_shadowed: the world direction towards it, strength 1 (the headlight's)
SUN_TOWARDS = (0.45, -0.55, 0.70)
SUN_STRENGTH = 1.0
# Shadows of dvr_shadowed: full strength, no ambient occlusion (VTK's volumetric shadows have none);
# VTK's gpu_shadowed: SetVolumetricScatteringBlending 1.0, SetGlobalIlluminationReach 0.5 (issue 19.6)
SHADOWS = {"shadow_strength": 1.0, "ao_strength": 0.0}
VTK_SHADOWS = {"scattering_blending": 1.0, "illumination_reach": 0.5}
# Blinn-Phong coefficients of the shaded styles, handed to VTK (SetAmbient, SetDiffuse, SetSpecular,
# SetSpecularPower); the add-on's defaults
SHADING = {"ambient": 0.3, "diffuse": 0.7, "specular": 0.2, "shininess": 24.0}


def peer_variants(styles, mappers=("gpu", "fixed")) -> list:
    """The vtk_peer variants the styles are held against, in order, each once."""
    return list(dict.fromkeys(m + PEER_OF[s] for s in styles if s in PEER_OF for m in mappers
                              if m in PEER_MAPPERS.get(PEER_OF[s], mappers)))


def set_style(volume, style: str, lo: float, hi: float) -> None:
    m = volume.mida
    for region in (m.outside, m.inside):
        region.range_low, region.range_high = lo, hi
        for name in ("mode", "shade", "absorption", "iso_value"):
            if name in region.bl_rna.properties:      # (so that the script also times older trees)
                region.property_unset(name)
        if style in MODE_STYLES:
            for name in ("gamma", "base_color", "opacity", "brightness", "brightness_floor"):
                region.property_unset(name)
            region.iso_value = 0.5 * (lo + hi)
            for name, value in MODE_STYLES[style].items():
                setattr(region, name, value)
        elif style in ("dvr", "dvr_shaded", "dvr_sun", "dvr_shadowed"):   # VTK's transfer function: a = f, colour = f (grey)
            region.gamma = -1.0
            region.base_color = (1.0, 1.0, 1.0)
            region.opacity = 1.0
            region.brightness = 0.0
            region.brightness_floor = 1.0
            for name in SHADOWS:
                if name in region.bl_rna.properties:
                    region.property_unset(name)
            if style != "dvr":
                region.shade = True
                region.light_source = 'HEADLIGHT' if style == "dvr_shaded" else 'SCENE'
                for name, value in SHADING.items():
                    setattr(region, name, value)
            if style == "dvr_shadowed":
                for name, value in SHADOWS.items():
                    setattr(region, name, value)
        else:                # the add-on's defaults
            for name in ("gamma", "base_color", "opacity", "brightness", "brightness_floor"):
                region.property_unset(name)
    m.ranges_initialized = True
    m.sample_rate = 1.0


def camera_params(scene, cam, centre) -> dict:
    """vtk_peer.py camera entry for a Blender camera (view angle from the projection matrix)."""
    depsgraph = __import__("bpy").context.evaluated_depsgraph_get()
    from mida_paint.engine import snapshot
    w, h = scene.render.resolution_x, scene.render.resolution_y
    _, proj = snapshot.camera_matrices(depsgraph, cam, w, h)
    m = np.array(cam.matrix_world, dtype=np.float64)
    return {
        "eye": [round(float(v), 6) for v in m[:3, 3]],
        "center": [float(v) for v in centre],
        "up": [round(float(v), 9) for v in m[:3, 1]],
        "view_angle_deg": round(math.degrees(2.0 * math.atan(1.0 / proj[1, 1])), 6),
        "horizontal_angle_deg": round(math.degrees(2.0 * math.atan(1.0 / proj[0, 0])), 6),
    }


def timed_orbit_frame(renderer, obj, azimuth, size, elevation=20.0):
    """One engine frame (FrameRenderer.draw + read_texture, which waits for the GPU) of the scene
    camera orbiting obj at azimuth, size (width, height); call inside MIDA_RenderEngine.render,
    which has the GPU context. Returns (seconds, RGBA array)."""
    import bpy
    from mida_paint.engine import frame, snapshot, status
    from mida_paint.operators import cli
    status.begin_frame()                 # as render() does: the notes are this frame's
    cli.place_orbit_camera(obj, azimuth, elevation)
    graph = bpy.context.evaluated_depsgraph_get()
    view, proj = snapshot.camera_matrices(graph, bpy.context.scene.camera, *size)
    snap = snapshot.take(graph)
    started = time.perf_counter()
    color_tex, _ = renderer.draw(snap, frame.FrameView(view, proj, size, (0, 0, *size)),
                                 lambda name, message: print("error:", name, message))
    color = frame.read_texture(color_tex, 4)
    return time.perf_counter() - started, color


def save_png(path: str, color: np.ndarray) -> None:
    """Raw (no view transform) 8-bit RGB of a premultiplied colour array, row 0 at the bottom.

    Same encoding as VTK's framebuffer grab, so the two PNGs compare directly.
    """
    from PIL import Image
    rgb = np.clip(color[::-1, :, :3], 0.0, 1.0)
    Image.fromarray(np.rint(rgb * 255.0).astype(np.uint8), "RGB").save(path)


class MidaBench:
    """The MIDA side: one scene, the orbit cameras, and timed blocks of frames per configuration."""

    def __init__(self, args, vdb_path: str, out_dir: str):
        import bpy
        load_addon()
        from mida_paint.operators import cli
        from mida_paint.engine import framing
        from mida_paint.reference.style import MIP_GAIN     # MIP's grey at the range's top
        self.bpy, self.cli, self.args, self.out_dir = bpy, cli, args, out_dir

        self.obj = obj = cli.new_volume_scene(vdb_path)
        self.scene = scene = bpy.context.scene
        scene.render.resolution_x = scene.render.resolution_y = args.size
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = False
        scene.frame_current = 1
        # the sun of the sun-lit styles (the others take the headlight, whatever the scene's lights)
        from mathutils import Vector
        sun = bpy.data.objects.new("BenchSun", bpy.data.lights.new("BenchSun", 'SUN'))
        sun.data.energy = SUN_STRENGTH
        sun.rotation_euler = Vector(SUN_TOWARDS).to_track_quat('Z', 'Y').to_euler()   # shines along -Z
        scene.collection.objects.link(sun)
        if "render_samples" in scene.mida.bl_rna.properties:
            # one jittered pass per pixel, as the VTK peers cast one ray per pixel (the default
            # Render Samples would average 8 frames)
            scene.mida.render_samples = 1
        self.entry = cli.loaded_volume(obj)
        grid = self.entry.grid
        self.check_grid(grid)
        self.grid_range = [grid.value_min, grid.value_max]
        spacing = getattr(args, "spacing", (1.0, 1.0, 1.0))

        # One azimuth per timed frame; warm-up frames reuse the first cameras, as vtk_peer does.
        corners = framing.box_corners(np.array(obj.matrix_world) @ grid.index_to_object, grid.shape)
        centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
        self.azimuths = [i * 360.0 / args.frames for i in range(args.frames)]
        cams, clips = [], []
        for az in self.azimuths:
            cam = self.place_camera(az)
            p = camera_params(scene, cam, centre)
            p.update(azimuth_deg=round(az, 4), elevation_deg=args.elevation)
            cams.append(p)
            clips.append((cam.data.clip_start, cam.data.clip_end))
        # orbit_camera keeps the distance (hence the clip range) for every azimuth.
        assert all(np.allclose(c, clips[0]) for c in clips), clips
        self.params = {
            "width": args.size, "height": args.size,
            "spacing": list(spacing), "sample_distance": float(min(spacing)),
            "range": list(args.range),
            "shading": {"ambient": SHADING["ambient"], "diffuse": SHADING["diffuse"],
                        "specular": SHADING["specular"], "specular_power": SHADING["shininess"]},
            "mip_gain": MIP_GAIN,
            "sun": {"towards": list(SUN_TOWARDS), "intensity": SUN_STRENGTH},
            "shadows": dict(VTK_SHADOWS),
            "clipping_range": [float(c) for c in clips[0]],
            "camera": cams,
        }
        self.timer = EngineTimer()
        self.runs = {}

    def check_grid(self, grid):
        """The engine holds the volume as written: its dense box is the VDB's leaf box (the volume,
        padded with air to whole 8^3 leaves), at the volume's voxel size."""
        assert all(n <= g < n + 8 for n, g in zip(self.args.shape, grid.shape)), (grid.shape, self.args.shape)
        assert np.allclose(grid.index_to_object, np.diag([*self.args.spacing, 1.0])), grid.index_to_object

    def use_camera(self, i):
        self.place_camera(self.azimuths[i % len(self.azimuths)])

    def place_camera(self, azimuth):
        """The orbit camera at azimuth framing the volume's whole box: the same cameras for every style
        (framing what a style shows would move them with its range) and for VTK."""
        grid = self.entry.grid
        return self.cli.place_orbit_camera(self.obj, azimuth, self.args.elevation,
                                           box=(grid.index_to_object, grid.shape))

    def render(self):
        self.timer.reset()
        t0 = time.perf_counter()
        self.bpy.ops.render.render()
        return time.perf_counter() - t0, self.timer.seconds

    def block(self, style: str, fmt: str) -> None:
        """Warm-up, then one timed frame per camera, for one configuration; results are pooled per key."""
        args, timer = self.args, self.timer
        set_style(self.obj.data, style, *args.range)
        self.scene.mida.texture_format = fmt
        key = f"{style}/{fmt}"
        run = self.runs.get(key)
        fresh = run is None
        if fresh:
            run = self.runs[key] = {"style": style, "format": fmt, "engine_frame_times_s": [],
                                    "call_frame_times_s": [], "engine_cpu_times_s": [], "warmup": []}
        for i in range(args.warmup):
            self.use_camera(i)
            run["warmup"].append(self.render())
        for i in range(args.frames):
            self.use_camera(i)
            call, engine = self.render()
            run["call_frame_times_s"].append(call)
            run["engine_frame_times_s"].append(engine)
            run["engine_cpu_times_s"].append(timer.cpu_seconds)
        run["bands_per_frame"] = timer.bands
        if fresh:
            # Outside the timed frames: the copy cost of the readback alone, and the check image.
            self.use_camera(0)
            readback = []
            for _ in range(3):
                timer.probe_readback = True
                self.render()
                timer.probe_readback = False
                readback.append(timer.readback_s)
            run["readback_s"] = statistics.median(readback)
            png = os.path.join(self.out_dir, f"mida_{fmt}_{style}.png")
            try:
                save_png(png, timer.last_color)
            except ImportError:         # Pillow comes with the VTK peer's requirements
                png = None
            run["image"] = {"png": png,
                            "mean": round(float(np.clip(timer.last_color[..., :3], 0, 1).mean() * 255), 3)}
        e, c = run["engine_frame_times_s"][-args.frames:], run["call_frame_times_s"][-args.frames:]
        print(f"  MIDA {key}: engine median {statistics.median(e) * 1e3:.1f} ms, "
              f"render() median {statistics.median(c) * 1e3:.1f} ms", flush=True)

    def probe_result_copy(self, repeats: int = 5) -> dict:
        """Time the render-result copy the engine does (rect = array) against rect.foreach_set."""
        from mida_paint.engine import render_engine
        size = self.args.size
        color = np.random.default_rng(0).random((size, size, 4), dtype=np.float32)
        times = {"assign": [], "foreach_set": []}
        same = []
        saved = render_engine.MIDA_RenderEngine.render
        mode = {}

        def render(engine, depsgraph):
            result = engine.begin_result(0, 0, size, size)
            rect_pass = result.layers[0].passes["Combined"]
            t0 = time.perf_counter()
            if mode["m"] == "assign":
                rect_pass.rect = color.reshape(-1, 4)
            else:
                rect_pass.rect.foreach_set(color.ravel())
            times[mode["m"]].append(time.perf_counter() - t0)
            back = np.empty(color.size, np.float32)
            rect_pass.rect.foreach_get(back)
            same.append(bool(np.array_equal(back, color.ravel())))
            engine.end_result(result)

        render_engine.MIDA_RenderEngine.render = render
        try:
            for _ in range(repeats):
                for m in times:
                    mode["m"] = m
                    self.bpy.ops.render.render()
        finally:
            render_engine.MIDA_RenderEngine.render = saved
        return {"size": size, "assign_s": statistics.median(times["assign"]),
                "foreach_set_s": statistics.median(times["foreach_set"]), "identical": all(same)}

    def results(self) -> dict:
        runs = {}
        for key, run in self.runs.items():
            e, c = run["engine_frame_times_s"], run["call_frame_times_s"]
            warm = run["warmup"]
            runs[key] = {
                "style": run["style"], "format": run["format"], "frames": len(e),
                "engine_median_s": statistics.median(e), "engine_min_s": min(e), "engine_max_s": max(e),
                "call_median_s": statistics.median(c), "call_min_s": min(c), "call_max_s": max(c),
                "engine_cpu_median_s": statistics.median(run["engine_cpu_times_s"]),
                "first_call_s": warm[0][0] if warm else None,
                "first_engine_s": warm[0][1] if warm else None,
                "bands_per_frame": run["bands_per_frame"],
                "readback_s": run.get("readback_s"),
                "image": run.get("image"),
                "engine_frame_times_s": [round(t, 6) for t in e],
                "call_frame_times_s": [round(t, 6) for t in c],
            }
        from mida_paint.engine import volume_cache
        return {"gl": self.timer.gl, "runs": runs, "params": self.params,
                "blender": self.bpy.app.version_string, "grid_range": self.grid_range,
                "empty_space_skipping": hasattr(volume_cache, "cells_texture"),
                "cell_edges": [int(e) for e in self.cli.loaded_volume(self.obj).cell_size]}


class CpuMeter:
    """CPU time used by other processes while a phase runs (this machine may be shared)."""

    def __init__(self):
        self.wall = self.busy = self.own = self.steal = 0.0
        self.tick = os.sysconf("SC_CLK_TCK")

    @staticmethod
    def _stat():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        idle = v[3] + (v[4] if len(v) > 4 else 0)
        steal = v[7] if len(v) > 7 else 0
        return sum(v[:8]) - idle - steal, steal

    def __enter__(self):
        self._t0, (self._b0, self._s0), self._o0 = time.perf_counter(), self._stat(), os.times()
        return self

    def __exit__(self, *exc):
        b1, s1 = self._stat()
        o1 = os.times()
        self.wall += time.perf_counter() - self._t0
        self.busy += (b1 - self._b0) / self.tick
        self.steal += (s1 - self._s0) / self.tick
        self.own += sum(o1[:4]) - sum(self._o0[:4])

    def summary(self) -> dict:
        cap = max(self.wall * (os.cpu_count() or 1), 1e-9)
        return {"wall_s": round(self.wall, 2), "own_cpu_frac": round(self.own / cap, 3),
                "other_cpu_frac": round(max(self.busy - self.own, 0.0) / cap, 3),
                "steal_frac": round(self.steal / cap, 3)}


# ---------------------------------------------------------------------------
# comparison and report

def compare_images(mida_png: str, vtk_png: str, threshold: int = 8) -> dict:
    """Silhouette overlap, centroid and bounding box of the non-black pixels of two PNGs."""
    from PIL import Image
    a = np.asarray(Image.open(mida_png).convert("RGB"), dtype=np.float32)
    b = np.asarray(Image.open(vtk_png).convert("RGB"), dtype=np.float32)
    if a.shape != b.shape:
        return {"error": f"size differs: {a.shape} vs {b.shape}"}
    ma, mb = a.max(-1) > threshold, b.max(-1) > threshold

    def geom(m):
        ys, xs = np.nonzero(m)
        if xs.size == 0:
            return None, None
        return [float(xs.mean()), float(ys.mean())], [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]

    ca, ba = geom(ma)
    cb, bb = geom(mb)
    union = (ma | mb).sum()
    return {
        "iou": round(float((ma & mb).sum() / union), 4) if union else None,
        "centroid_mida": ca and [round(v, 2) for v in ca], "centroid_vtk": cb and [round(v, 2) for v in cb],
        "bbox_mida": ba, "bbox_vtk": bb,
        "mean_abs_diff": round(float(np.abs(a - b).mean()), 3),
        "mean_mida": round(float(a.mean()), 3), "mean_vtk": round(float(b.mean()), 3),
    }


def run_vtk(args, npy_path: str, params_path: str, png_dir: str | None) -> dict:
    cmd = [sys.executable, os.path.join(BENCH, "vtk_peer.py"), "--volume", npy_path, "--json", params_path,
           "--frames", str(args.frames), "--warmup", str(args.warmup), "--mappers", args.vtk_mappers]
    if png_dir:
        cmd += ["--save-png", png_dir]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        raise SystemExit(f"vtk_peer.py failed with exit code {proc.returncode}: {' '.join(cmd)}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    out = json.loads(lines[-1])
    out["command"] = " ".join(os.path.relpath(c, ROOT) if c.startswith(ROOT) else c for c in cmd)
    for name, r in out["results"].items():
        print(f"  VTK {name}: median {r['median_s'] * 1e3:.1f} ms", flush=True)
    return out


def merge_vtk(rounds: list) -> dict:
    """Pool the frame times of several vtk_peer runs; first-frame time and image from the first run."""
    out = json.loads(json.dumps(rounds[0]))
    for name, r in out["results"].items():
        times = [t for rnd in rounds for t in rnd["results"][name]["frame_times_s"]]
        r.update(frames=len(times), frame_times_s=times, median_s=statistics.median(times),
                 min_s=min(times), max_s=max(times),
                 round_medians_s=[rnd["results"][name]["median_s"] for rnd in rounds])
        cpu = [t for rnd in rounds for t in rnd["results"][name].get("cpu_times_s", [])]
        if cpu:
            r.update(cpu_times_s=cpu, cpu_median_s=statistics.median(cpu))
    return out


def ms(s):
    return f"{s * 1e3:.0f}" if s is not None else "-"


def round_medians(times: list, frames: int) -> list:
    return [statistics.median(times[i:i + frames]) for i in range(0, len(times), frames)]


def ratio(a, b):
    return f"{a / b:.2f}" if a is not None and b else "-"


def step_words(spacing) -> str:
    """The sample distance both peers use: the smallest voxel edge (MIDA's step at sample_rate 1)."""
    step = min(spacing)
    if all(s == step for s in spacing):
        return f"step 1 voxel (sample_rate 1 / sample distance {step:g})"
    return (f"voxel size {' x '.join(f'{s:g}' for s in spacing)}, step {step:g} = the smallest voxel edge "
            f"(MIDA sample_rate 1 / VTK sample distance {step:g})")


def report(args, mida: dict, vtk: dict, images: dict, command: str) -> str:
    gpu_r = vtk["results"].get("gpu")
    fix_r = vtk["results"].get("fixed")
    gl = mida["gl"] or {}
    runs = mida["runs"]
    first = next(iter(runs.values()))
    L = []
    L.append("## Frame time on a real CT: MIDA engine vs VTK (`bench/bench_render.py --real-ct`)" if args.real_ct
             else "## Frame time: MIDA engine vs VTK (`bench/bench_render.py`)")
    L.append("")
    L.append(f"- Date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}")
    L.append(f"- Machine: {machine_line()}")
    L.append(f"- Engine source: {source_state()}")
    L.append(f"- Blender (bpy) {mida['blender']}; OpenGL renderer `{gl.get('renderer')}`, "
             f"`{gl.get('version')}` ({gl.get('vendor')}, backend {gl.get('backend')})")
    L.append(f"- VTK {vtk['vtk_version']}; OpenGL renderer `{vtk.get('renderer')}`, `{vtk.get('gl_version')}`"
             + (f"; fixed-point mapper threads: {fix_r.get('threads')}" if fix_r else ""))
    L.append(f"- Command: `{command}` (VTK peer, per round: `{vtk.get('command')}`)")
    L.append(f"- Workload: {args.volume_label} (float32 .vdb for MIDA, uint16 image data for VTK; same world "
             f"box), {args.size}x{args.size} px, range [{args.range[0]:g}, {args.range[1]:g}], "
             f"{step_words(args.spacing)}; MIDA's macro cells {' x '.join(map(str, mida.get('cell_edges', ['?'] * 3)))} "
             f"voxels (volume/macro.py cell_edges). Orbit at elevation {args.elevation:g} deg, one azimuth per "
             f"frame ({360 / args.frames:g} deg apart), vertical FOV "
             f"{mida['params']['camera'][0]['view_angle_deg']:.1f} deg, the same cameras for both peers. "
             f"{args.rounds} rounds x {args.frames} timed frames (each after {args.warmup} warm-up frames) per "
             "configuration, MIDA and VTK rounds alternating, frames pooled. MIDA jitter on (default), VTK "
             "jitter off.")
    mc, vc = mida.get("cpu_meter", {}), vtk.get("cpu_meter", {})
    L.append(f"- Other processes on the machine used {100 * mc.get('other_cpu_frac', 0):.0f}% of the CPUs "
             f"during the MIDA rounds and {100 * vc.get('other_cpu_frac', 0):.0f}% during the VTK rounds "
             f"(steal {100 * mc.get('steal_frac', 0):.0f}% / {100 * vc.get('steal_frac', 0):.0f}%).")
    L.append("")
    L.append("| renderer | texture | style | frame median ms | min | max | per-round medians ms "
             "| `render.render()` median ms | VTK peer (same blend) | frame / VTK GPU | frame / VTK fixed "
             "| CPU ms a frame | CPU / VTK fixed |")
    L.append("|---|---|---|---:|---:|---:|---|---:|---|---:|---:|---:|---:|")
    for key, r in runs.items():
        rm = "/".join(ms(t) for t in round_medians(r["engine_frame_times_s"], args.frames))
        gpu_p, fix_p = peer_results(vtk, r["style"])
        L.append(f"| MIDA | {r['format']} | {r['style']} | {ms(r['engine_median_s'])} | {ms(r['engine_min_s'])} "
                 f"| {ms(r['engine_max_s'])} | {rm} | {ms(r['call_median_s'])} "
                 f"| {BLEND_LABEL.get(PEER_OF.get(r['style']), '-')} "
                 f"| {ratio(r['engine_median_s'], gpu_p and gpu_p['median_s'])} "
                 f"| {ratio(r['engine_median_s'], fix_p and fix_p['median_s'])} "
                 f"| {ms(r.get('engine_cpu_median_s'))} "
                 f"| {ratio(r.get('engine_cpu_median_s'), fix_p and fix_p.get('cpu_median_s'))} |")
    for variant, r in vtk["results"].items():
        kind, _, suffix = variant.partition("_")
        name = {"gpu": "VTK GPU ray cast", "fixed": "VTK fixed point (CPU)"}.get(kind, kind)
        suffix = f"_{suffix}" if suffix else ""
        gpu_p, fix_p = vtk["results"].get("gpu" + suffix), vtk["results"].get("fixed" + suffix)
        rm = "/".join(ms(t) for t in r.get("round_medians_s", []))
        L.append(f"| {name} | uint16 | {variant} | {ms(r['median_s'])} | {ms(r['min_s'])} | {ms(r['max_s'])} "
                 f"| {rm} | - | {BLEND_LABEL.get(suffix, '-')} | {ratio(r['median_s'], gpu_p and gpu_p['median_s'])} "
                 f"| {ratio(r['median_s'], fix_p and fix_p['median_s'])} | {ms(r.get('cpu_median_s'))} "
                 f"| {ratio(r.get('cpu_median_s'), fix_p and fix_p.get('cpu_median_s'))} |")
    L.append("")
    L.append(f"*Frame*: for MIDA the engine's own work, FrameRenderer.accumulate (the draw and the GPU mean of "
             f"its one sample; llvmpipe finishes the draw there) + read_texture of each of the "
             f"{first['bands_per_frame']} bands of a frame (the read waits for the GPU; the readback copy alone "
             f"is {statistics.median(r['readback_s'] for r in runs.values()) * 1e3:.1f} ms), for VTK "
             "Render() + WaitForCompletion(); *CPU ms a frame*: the process's CPU time over the same span, all its "
             "threads (llvmpipe's, the fixed-point mapper's), which other work on a shared machine moves far less "
             "than the wall time. `render.render()` is the whole Blender operator call (depsgraph, "
             "snapshot, render result, colour management). Style *dvr* = MIDA engine with gamma -1, white, no "
             "brightness compensation: VTK's transfer function exactly; *dvr_shaded* = the same, shaded by the "
             f"headlight (ambient {SHADING['ambient']:g}, diffuse {SHADING['diffuse']:g}, specular "
             f"{SHADING['specular']:g}, shininess {SHADING['shininess']:g}), against VTK's ShadeOn with the same "
             "coefficients and its headlight; *dvr_sun* = the same shaded by a sun (world direction towards it "
             f"{', '.join(f'{v:g}' for v in SUN_TOWARDS)}, strength {SUN_STRENGTH:g}; VTK: a directional scene "
             "light), *dvr_shadowed* = that with the sun's shadows (shadow strength 1, no ambient occlusion: the "
             "illumination volume, built once, every frame a new camera) against VTK's GPU mapper with "
             f"SetVolumetricScatteringBlending({VTK_SHADOWS['scattering_blending']:g}) and "
             f"SetGlobalIlluminationReach({VTK_SHADOWS['illumination_reach']:g}); *mida* = the add-on's default style (gamma 0) on the same range; "
             "*dvr1d*, *mida_shaded*, *dvr1d_shaded*, *mip*, *minip*, *iso* = the modes (`MODE_STYLES` in the "
             "script: the default ramp, absorption 0.05 a voxel); *mip* / *minip* against VTK's "
             "MAXIMUM_INTENSITY / MINIMUM_INTENSITY blend with a grey ramp over the range, opaque inside it. "
             "The ratio columns divide by the VTK peer doing the same work (column *VTK peer*); "
             "*dvr1d* / *dvr1d_shaded* / *mida_shaded* have a different transfer function from VTK's, so "
             "theirs are timing ratios only.")
    if gpu_r:
        L.append("")
        L.append(f"First frame (texture upload + shader compile; MIDA read the VDB before, for the camera framing, "
                 f"VTK gets its image data before the first frame): MIDA `render.render()` "
                 f"{first['first_call_s']:.2f} s (engine {first['first_engine_s']:.2f} s); VTK GPU "
                 f"{gpu_r['first_frame_s']:.2f} s, VTK fixed {fix_r['first_frame_s']:.2f} s." if fix_r else "")
    if images:
        L.append("")
        out_dir = os.path.relpath(args.out, ROOT)
        L.append(f"Same-view check (first camera; `{out_dir}/mida_<format>_<style>.png` vs "
                 f"`{out_dir}/vtk_<peer>.png`, non-black silhouettes):")
        L.append("")
        for k, v in images.items():
            L.append(f"- {k}: IoU {v.get('iou')}, bbox {v.get('bbox_mida')} vs {v.get('bbox_vtk')}, "
                     f"mean |diff| {v.get('mean_abs_diff')}/255")
    L += bullets("Interpretation", interpretation(mida, vtk))
    return "\n".join(L) + "\n"


BLEND_LABEL = {"": "composite", "_shaded": "composite, shaded", "_mip": "MAXIMUM_INTENSITY",
               "_minip": "MINIMUM_INTENSITY", "_sun": "composite, shaded by the sun",
               "_shadowed": "composite, shaded by the sun, volumetric shadows"}


def peer_results(vtk: dict, style: str):
    """(VTK GPU result, VTK fixed-point result) of the variant doing a style's work, None where not run."""
    suffix = PEER_OF.get(style)
    if suffix is None:
        return None, None
    return vtk["results"].get("gpu" + suffix), vtk["results"].get("fixed" + suffix)


def peer_lines(mida: dict, vtk: dict) -> list:
    """The shaded, MIP and MinIP comparisons, with the issue's target for shaded DVR."""
    out = []
    by = {(r["style"], r["format"]): r["engine_median_s"] for r in mida["runs"].values()}
    cpu = {(r["style"], r["format"]): r.get("engine_cpu_median_s") for r in mida["runs"].values()}
    for (style, fmt), t in by.items():
        if PEER_OF.get(style) in (None, ""):
            continue
        gpu_p, fix_p = peer_results(vtk, style)
        parts = [f"{t / p['median_s']:.2f}x VTK {name}'s frame time ({ms(p['median_s'])} ms)"
                 for name, p in (("GPU", gpu_p), ("fixed-point", fix_p)) if p]
        if not parts:
            continue
        line = f"{style}/{fmt} ({ms(t)} ms) against {BLEND_LABEL[PEER_OF[style]]}: " + ", ".join(parts)
        if style == "dvr_shaded" and gpu_p:
            q = t / gpu_p["median_s"]
            line += (f"; target at most 0.5x VTK GPU shaded: {'met' if q <= 0.5 else 'NOT met'}")
        if style == "dvr_shaded" and fix_p:
            q = t / fix_p["median_s"]
            line += (f"; issue 19.6, at most 1.0x VTK fixed point shaded: **{'met' if q <= 1.0 else 'NOT met'}**")
            if cpu.get((style, fmt)) and fix_p.get("cpu_median_s"):
                line += f" (by CPU time a frame {cpu[(style, fmt)] / fix_p['cpu_median_s']:.2f}x)"
        if style == "dvr_shadowed" and gpu_p:
            q = t / gpu_p["median_s"]
            line += (f"; issue 19.6, at most 0.5x VTK GPU with volumetric shadows: "
                     f"**{'met' if q <= 0.5 else 'NOT met'}**")
        if style == "dvr_shadowed" and ("dvr_sun", fmt) in by:
            q = t / by[("dvr_sun", fmt)]
            line += (f"; with the camera moving every frame it takes {q:.2f}x the unshadowed sun-lit frame (dvr_sun) "
                     f"(issue 19.6, at most 1.5x: **{'met' if q <= 1.5 else 'NOT met'}**)")
        out.append(line + ".")
    for fmt in dict.fromkeys(f for _, f in by):
        if ("dvr_shaded", fmt) in by and ("dvr", fmt) in by:
            g, gs = vtk["results"].get("gpu"), vtk["results"].get("gpu_shaded")
            f, fs = vtk["results"].get("fixed"), vtk["results"].get("fixed_shaded")
            line = f"Shading costs MIDA {by[('dvr_shaded', fmt)] / by[('dvr', fmt)]:.2f}x ({fmt}, dvr_shaded / dvr)"
            if g and gs:
                line += f", VTK GPU {gs['median_s'] / g['median_s']:.2f}x"
            if f and fs:
                line += f", VTK fixed point {fs['median_s'] / f['median_s']:.2f}x"
            out.append(line + " (medians of this run).")
    if any(s == "minip" for s, _ in by):
        out.append("MinIP's images differ by definition: VTK's MINIMUM_INTENSITY takes the minimum of every sample "
                   "along the ray, which is the air around the volume (below the range, transparent: a black "
                   "image), MIDA's MinIP the minimum within the range; the timing compares the same loop.")
    if any(s == "mip" for s, _ in by):
        out.append("MIP's images match in shape; MIDA's is tinted by the add-on's default base colour (the mode "
                   "style keeps it), VTK's grey.")
    out.append("All ratios are from this one run: the machine is shared with other engineers, and absolute "
               "times move by up to 2x between runs.")
    return out


def interpretation(mida: dict, vtk: dict) -> list:
    out = []
    gpu_r = vtk["results"].get("gpu")
    fix_r = vtk["results"].get("fixed")
    runs = mida["runs"]
    by = {(r["style"], r["format"]): r["engine_median_s"] for r in runs.values()}
    if gpu_r and ("dvr", "R32F") in by:
        q = by[("dvr", "R32F")] / gpu_r["median_s"]
        word = "faster than" if q < 0.9 else "slower than" if q > 1.1 else "on par with"
        how = ("MIDA skips the macro cells the range cannot see, VTK's GPU mapper samples every step through "
               "the box" if mida.get("empty_space_skipping") else
               "both march every ray through the whole box at 1 sample per voxel")
        out.append(f"With the same transfer function (dvr, R32F) the MIDA engine is {word} VTK's GPU ray caster "
                   f"on this renderer ({q:.2f}x its frame time); {how}.")
    composite = [t for (s, _), t in by.items() if PEER_OF.get(s) == ""]
    if fix_r and composite:
        q = min(composite) / fix_r["median_s"]
        if q > 1.0:
            out.append(f"VTK's CPU fixed-point mapper is the fastest here (best unshaded composite MIDA configuration "
                       f"{q:.2f}x its time): it skips empty space with its min/max volume and uses both cores "
                       "directly, while the GPU peers pay for llvmpipe's emulated texture sampling at every step.")
        else:
            out.append(f"The fastest unshaded composite MIDA configuration takes {q:.2f}x the frame time of VTK's CPU "
                       "fixed-point mapper, which skips empty space with its min/max volume and uses both cores "
                       "directly; the GPU peers pay for llvmpipe's emulated texture sampling at every step.")
    for style in ("mida", "dvr"):
        t = by.get((style, "R32F"))
        if t is None:
            continue
        parts = []
        if fix_r:
            q = t / fix_r["median_s"]
            parts.append(f"{q:.2f}x VTK fixed point (target <= 1.0: **{'met' if q <= 1.0 else 'missed'}**)")
        if gpu_r:
            q = t / gpu_r["median_s"]
            parts.append(f"{q:.2f}x VTK GPU (target <= 0.5: **{'met' if q <= 0.5 else 'missed'}**)")
        if parts:
            out.append(f"Issue 12 item 5, {style}/R32F frame median {ms(t)} ms: " + ", ".join(parts)
                       + "; medians of this run, the peers measured in it.")
    mins = {(r["style"], r["format"]): r["engine_min_s"] for r in runs.values()}
    composite_mins = {k: t for k, t in mins.items() if PEER_OF.get(k[0]) == ""}
    if gpu_r and fix_r and composite_mins:
        out.append("On the fastest frames (least disturbed by other work; llvmpipe splits a frame over both cores, "
                   "so a busy core can double a frame's time): "
                   + ", ".join(f"{s}/{f} {ms(t)} ms = {t / gpu_r['min_s']:.2f}x VTK GPU, {t / fix_r['min_s']:.2f}x "
                               "VTK fixed" for (s, f), t in composite_mins.items())
                   + f" (VTK minima {ms(gpu_r['min_s'])} / {ms(fix_r['min_s'])} ms).")
    # Format and style comparisons on the minima: the medians move by tens of percent between runs here.
    per_round = len(mida["params"]["camera"])
    spread = [max(m) / min(m) for r in runs.values()
              for m in [round_medians(r["engine_frame_times_s"], per_round)] if len(m) > 1 and min(m) > 0]
    for style in dict.fromkeys(s for s, _ in mins):
        if (style, "R16F") in mins and (style, "R32F") in mins:
            q = mins[(style, "R16F")] / mins[(style, "R32F")]
            out.append(f"{style}: R16F / R32F fastest-frame time {q:.2f}"
                       + (" (no real difference; R16F halves the texture memory)." if 0.85 <= q <= 1.15 else "."))
    if ("mida", "R32F") in mins and ("dvr", "R32F") in mins:
        out.append(f"The MIDA style costs {mins[('mida', 'R32F')] / mins[('dvr', 'R32F')]:.2f}x the dvr style "
                   "(R32F, fastest frames)"
                   + (f"; per-round medians of one configuration differ by up to {max(spread):.2f}x, so compare "
                      "medians across configurations with care." if spread else "."))
    over = [r["call_median_s"] - r["engine_median_s"] for r in runs.values()]
    line = (f"`render.render()` adds about {ms(statistics.median(over))} ms per frame around the engine's work; "
            "VTK's timing has no such layer.")
    probe = mida.get("result_copy")
    if probe:
        line += (f" The copy into the render result is not most of it: the engine writes with "
                 f"`rect.foreach_set(array.ravel())`, {probe['foreach_set_s'] * 1e3:.1f} ms for "
                 f"{probe['size']}x{probe['size']} RGBA (assigning `passes['Combined'].rect = array` would take "
                 f"{probe['assign_s'] * 1e3:.0f} ms, same values); the rest lies outside the engine's draws and read-backs (the scene "
                 "snapshot, the render result, Blender's render job; not broken down here).")
    out.append(line)
    out += peer_lines(mida, vtk)
    out.append("Both peers run on the same Mesa llvmpipe software rasteriser (no GPU on this machine), so the "
               "'GPU' numbers are CPU numbers; the ratios carry over to real GPUs only roughly.")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=256, help="phantom edge in voxels")
    ap.add_argument("--real-ct", action="store_true", help="the real CT of bench/real_ct.py instead of the phantom "
                    "(its bone window unless --range is given; section bench_render_real_ct)")
    ap.add_argument("--size", type=int, default=400, help="square image size in pixels")
    ap.add_argument("--frames", type=int, default=24, help="timed frames (one azimuth each)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--elevation", type=float, default=20.0)
    ap.add_argument("--range", nargs=2, type=float, default=None, metavar=("LO", "HI"),
                    help="default: 1150 3100 on the phantom, the bone window on the real CT")
    ap.add_argument("--formats", default="R32F,R16F")
    ap.add_argument("--styles", default="dvr,mida,dvr_shaded,dvr1d_shaded,mip,minip", help="comma list of: dvr (VTK's transfer function), dvr_shaded, dvr_sun, dvr_shadowed, mida, "
                    "or a mode style: " + ", ".join(MODE_STYLES))
    ap.add_argument("--mida-only", action="store_true", help="no VTK peer: MIDA's frame times alone (a short "
                    "table printed, docs untouched)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating MIDA / VTK rounds, frames pooled")
    ap.add_argument("--vtk-mappers", default=None, help="vtk_peer variants (default: the peers of the styles, "
                    "PEER_OF)")
    ap.add_argument("--out", default=DEFAULT_OUT)
    ap.add_argument("--doc", default=DOC)
    ap.add_argument("--no-doc", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args(argv)
    args.formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    args.styles = [s.strip() for s in args.styles.split(",") if s.strip()]
    import real_ct
    if args.real_ct and args.out == DEFAULT_OUT:
        args.out = os.path.join(DEFAULT_OUT, "real_ct")
    if args.range is None:
        args.range = real_ct.BONE_RANGE if args.real_ct else (1150.0, 3100.0)
    args.range = tuple(args.range)
    if args.vtk_mappers is None:
        args.vtk_mappers = ",".join(peer_variants(args.styles))
    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    os.makedirs(args.out, exist_ok=True)

    t0 = time.perf_counter()
    if args.real_ct:
        vol, args.spacing = real_ct.fetch()
        name, args.volume_label = "real_ct", real_ct.DESCRIPTION
    else:
        import phantom
        vol = phantom.make_phantom(args.n)
        name, args.volume_label = f"phantom{args.n}", f"{args.n}^3 uint16 phantom"
        args.spacing = (1.0, 1.0, 1.0)
    args.shape = vol.shape
    print(f"volume {vol.shape} {vol.dtype} [{vol.min()}, {vol.max()}] in {time.perf_counter() - t0:.2f}s", flush=True)
    npy_path = os.path.join(args.out, f"{name}.npy")
    vdb_path = os.path.join(args.out, f"{name}.vdb")
    np.save(npy_path, vol)
    load_addon()
    write_vdb(vdb_path, vol.astype(np.float32), args.spacing)
    del vol

    bench = MidaBench(args, vdb_path, args.out)
    params_path = os.path.join(args.out, "vtk_params.json")
    with open(params_path, "w") as f:
        json.dump(bench.params, f, indent=1)
    configs = [(style, fmt) for style in args.styles for fmt in args.formats]
    mida_cpu, vtk_cpu, vtk_rounds = CpuMeter(), CpuMeter(), []
    for rnd in range(args.rounds):
        # Alternate MIDA and VTK and rotate the configuration order, so that a slow
        # spell on a shared machine does not land on one configuration only.
        print(f"round {rnd + 1}/{args.rounds}", flush=True)
        order = configs[rnd % len(configs):] + configs[:rnd % len(configs)]
        with mida_cpu:
            for style, fmt in order:
                bench.block(style, fmt)
        if args.mida_only:
            continue
        with vtk_cpu:
            vtk_rounds.append(run_vtk(args, npy_path, params_path, args.out if rnd == 0 else None))
    mida = bench.results()
    if args.mida_only:
        bench.timer.restore()
        print(f"\nCPU: {cpu_model()}; {args.volume_label}, {args.size}x{args.size}, range {args.range}")
        plain = {r["format"]: r["engine_median_s"] for r in mida["runs"].values() if r["style"] == "mida"}
        for key, r in mida["runs"].items():
            base = plain.get(r["format"])
            print(f"MIDA {key:20s}: engine median {r['engine_median_s'] * 1e3:7.1f} ms, render() median "
                  f"{r['call_median_s'] * 1e3:7.1f} ms, x{r['engine_median_s'] / base if base else float('nan'):.2f} "
                  f"of mida")
        write_results(os.path.join(args.out, "results_modes.json"), {"mida": mida, "cpu": cpu_model()})
        return 0
    try:
        mida["result_copy"] = bench.probe_result_copy()
    except Exception as exc:      # a probe only; the benchmark stands without it
        print(f"result copy probe failed: {exc}", file=sys.stderr)
    vtk = merge_vtk(vtk_rounds)
    mida["cpu_meter"], vtk["cpu_meter"] = mida_cpu.summary(), vtk_cpu.summary()
    bench.timer.restore()

    images = {}
    for key, r in mida["runs"].items():
        if PEER_OF.get(r["style"]) is None or not (r.get("image") or {}).get("png"):
            continue
        for mapper, p in zip(("gpu", "fixed"), peer_results(vtk, r["style"])):
            png = (p or {}).get("image", {}).get("png")
            if png and os.path.exists(png):
                images[f"{key} vs VTK {mapper}{PEER_OF[r['style']]}"] = compare_images(r["image"]["png"], png)

    gl = mida["gl"] or {}
    print()
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical CPUs)")
    print(f"Blender OpenGL renderer: {gl.get('renderer')} | {gl.get('version')} | {gl.get('vendor')}")
    print(f"VTK OpenGL renderer:     {vtk.get('renderer')} | {vtk.get('gl_version')}")
    for name, r in vtk["results"].items():
        print(f"VTK {name:5s} ({r['mapper']}): median {r['median_s'] * 1e3:.1f} ms "
              f"[{r['min_s'] * 1e3:.1f}, {r['max_s'] * 1e3:.1f}] first {r['first_frame_s']:.2f} s image {r['image']}")
    for key, r in mida["runs"].items():
        gpu_p, fix_p = peer_results(vtk, r["style"])
        gpu_m, fix_m = gpu_p and gpu_p["median_s"], fix_p and fix_p["median_s"]
        print(f"MIDA {key:10s}: engine median {r['engine_median_s'] * 1e3:.1f} ms "
              f"[{r['engine_min_s'] * 1e3:.1f}, {r['engine_max_s'] * 1e3:.1f}], render() median "
              f"{r['call_median_s'] * 1e3:.1f} ms, readback {r['readback_s'] * 1e3:.1f} ms | "
              f"MIDA/VTK-GPU {r['engine_median_s'] / gpu_m if gpu_m else float('nan'):.2f} "
              f"(render(): {r['call_median_s'] / gpu_m if gpu_m else float('nan'):.2f}), "
              f"MIDA/VTK-fixed {r['engine_median_s'] / fix_m if fix_m else float('nan'):.2f} "
              f"(render(): {r['call_median_s'] / fix_m if fix_m else float('nan'):.2f})")
    for k, v in images.items():
        print(f"image check {k}: {v}")
    print(f"CPU share of other processes: MIDA rounds {mida['cpu_meter']}, VTK rounds {vtk['cpu_meter']}")
    if mida.get("result_copy"):
        print(f"render result copy: {mida['result_copy']}")

    write_results(os.path.join(args.out, "results.json"),
                  {"mida": mida, "vtk": vtk, "images": images, "cpu": cpu_model()},
                  None if args.no_doc else args.doc, MARK + ("_real_ct" if args.real_ct else ""),
                  lambda: report(args, mida, vtk, images, command))
    return 0


if __name__ == "__main__":
    exit_process(main())
