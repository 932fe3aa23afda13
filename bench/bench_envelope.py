"""Cost of a 3D envelope: frame time with and without one, and GPU field bake times.

    .venv/bin/python bench/bench_envelope.py [--frames 24] [--warmup 3] [--rounds 3] [--size 400]
        [--elements 200] [--coverage 0.5] [--bake-elements 500] [--bake-reps 9] [--no-doc]

One run, on the 256^3 phantom of bench/phantom.py (same .vdb, cameras, orbit and
'mida' style as bench/bench_render.py; range [1150, 3100]):

 1. creates the volume's envelope with operators.envelope_ops.ensure_envelope and
    ELEMENTS seeded random BALL elements with centres inside the volume box; one
    radius scale (radii = scale x U(0.75, 1.25)) is found by bisection so that the
    envelope holds COVERAGE of the box, measured with envelope.field (numpy bake on
    the engine's field grid, fraction of texels above the threshold). The inside
    style differs from the outside one (range [1800, 3100], red base colour), so
    each sample's classification matters;
 2. times frames (the engine's own work, FrameRenderer.draw + read_texture of every
    band, as bench_render.py) in three configurations, interleaved per camera with a
    rotating order (--blocks: one block of frames per configuration and round): no
    envelope (volume.mida.envelope unset; the MetaBall object stays in the scene),
    the envelope with its surface at 50% opacity, and the envelope with the surface
    off (opacity 0); unless --no-blind, also no envelope and the 50% surface with
    both styles' ranges empty (nothing is drawn but the surface: what is left is the
    per-pixel set-up and the search for surface crossings). The envelope_field call
    of each band (element rows + the cache's diff, CPU) is timed on its own as well;
 3. times the GPU field bake inside the engine's render(): envelope_gpu.baked_field
    is wrapped in this process; the wrapper reads back the field's macro-cell
    texture (GPUTexture.read(), one 32 x 32 RG32F layer, written by the bake's last
    dispatch) before starting and before stopping the clock, so queued GPU work is
    finished on both sides. Cases: a full rebake of BAKE_ELEMENTS elements (element 0
    moved, which invalidates the cache), the incremental update when one element is
    appended to BAKE_ELEMENTS, and its removal; the per-band check when nothing
    changed; for each radius factor of --bake-radius-factors (1 = the distribution
    above). A breakdown (element rows, the add dispatches, the cell min/max passes)
    comes from timing those functions inside the bake;
 4. saves out/bench/envelope_*.png (first camera) and envelope_results.json, and
    replaces the <!-- bench_envelope --> section of docs/benchmarks.md.
"""

from __future__ import annotations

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

import bench_render as br  # noqa: E402  (bpy-free at import)

MARK = "bench_envelope"
CONFIGS = ("none", "surface50", "surface0")
BLIND_CONFIGS = ("none_blind", "surface50_blind")
LABEL = {"none": "no envelope", "surface50": "envelope, surface 50%", "surface0": "envelope, surface off",
         "none_blind": "no envelope, both styles empty", "surface50_blind": "envelope, surface 50%, both styles empty"}
INSIDE_COLOR = (1.0, 0.3, 0.2)


# ---------------------------------------------------------------------------
# envelope elements (numpy, before Blender data)

def ball_elements(centres, radii):
    """envelope.field.Elements of BALL elements in world space (Blender's defaults: stiffness 2)."""
    from mida_paint.envelope import field
    n = len(radii)
    return field.make_elements(np.eye(4), centres, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), radii,
                               np.full(n, 2.0), np.full(n, field.BALL), np.ones((n, 3)), np.zeros(n, bool))


def covered_fraction(grid, centres, radii, threshold):
    return float((grid.bake(ball_elements(centres, radii)) > threshold).mean())


def calibrate_scale(shape, index_to_world, centres, unit_radii, threshold, target, resolution=64, iterations=12):
    """Radius scale whose envelope covers `target` of the box, by bisection on a coarse field grid."""
    from mida_paint.envelope import field
    grid = field.FieldGrid(shape, index_to_world, resolution)
    lo, hi = 0.0, float(max(shape))
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if covered_fraction(grid, centres, unit_radii * mid, threshold) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------------------
# timing hooks (inside the bpy process)

class FieldTimer:
    """Wraps frame.envelope_field (per band, always) and, when armed, envelope_gpu.baked_field
    (synchronised, with a breakdown)."""

    def __init__(self):
        from mida_paint.engine import envelope_gpu, frame
        from mida_paint.envelope import field
        self.frame, self.gpu_mod, self.field = frame, envelope_gpu, field
        self.orig_envelope_field = frame.envelope_field
        self.orig = {name: getattr(envelope_gpu, name) for name in ("baked_field", "_add_rows", "_update_cells")}
        self.orig_rows = field.FieldGrid.element_rows
        self.band_s = 0.0           # envelope_field time of the current frame
        self.calls = []             # armed: one dict per baked_field call
        self.parts = None
        self.rows_acc = 0.0         # armed: element_rows time not yet given to a baked_field call
        timer = self

        def envelope_field(vol):
            t0 = time.perf_counter()
            out = timer.orig_envelope_field(vol)
            timer.band_s += time.perf_counter() - t0
            return out

        frame.envelope_field = envelope_field

    @staticmethod
    def _sync(texture):
        t0 = time.perf_counter()
        texture.read()
        return time.perf_counter() - t0

    def arm(self):
        gpu_mod, timer = self.gpu_mod, self

        import gpu
        dispatch = self.orig_dispatch = gpu.compute.dispatch

        def counted_dispatch(*a, **kw):
            if timer.in_add:
                timer.parts["add_dispatches"] = timer.parts.get("add_dispatches", 0) + 1
            return dispatch(*a, **kw)

        def part(name, fn):
            def wrapped(baked, *a, **kw):
                t0 = time.perf_counter()
                timer.in_add = name == "_add_rows"
                try:
                    out = fn(baked, *a, **kw)
                finally:
                    timer.in_add = False
                if name == "_update_cells":      # its last dispatch writes the cell texture
                    timer._sync(baked.cells)
                timer.parts[name] = timer.parts.get(name, 0.0) + time.perf_counter() - t0
                return out
            return wrapped

        def element_rows(grid, elements):
            # the engine builds the rows inside baked_field or (since 028f1a8) once per frame before it
            t0 = time.perf_counter()
            out = timer.orig_rows(grid, elements)
            timer.rows_acc += time.perf_counter() - t0
            return out

        def baked_field(key, *a, **kw):
            rows_outside = timer.rows_acc          # rows of this frame built before the call
            timer.rows_acc = 0.0
            before = gpu_mod.cached().get(key)
            sync_before = self._sync(before.cells) if before is not None else 0.0
            counts = (before.full_bakes, before.element_adds, len(before.rows)) if before is not None else None
            timer.parts = {}
            t0 = time.perf_counter()
            baked = timer.orig["baked_field"](key, *a, **kw)
            t1 = time.perf_counter()
            sync_after = timer._sync(baked.cells)
            t2 = time.perf_counter()
            if counts is None:
                kind = "first"
            elif baked.full_bakes > counts[0]:
                kind = "full"
            elif baked.element_adds > counts[1]:
                kind = "incremental"
            else:
                kind = "unchanged"
            timer.parts["element_rows"] = rows_outside + timer.rows_acc
            timer.rows_acc = 0.0
            # seconds: the rows (wherever the engine builds them) + the synchronised baked_field call
            timer.calls.append({"kind": kind, "rows": int(len(baked.rows)), "rows_before": counts and counts[2],
                                "added": int(baked.element_adds - counts[1]) if counts else None,
                                "seconds": t2 - t0 + rows_outside, "baked_field_s": t2 - t0,
                                "call_s": t1 - t0, "sync_after_s": sync_after,
                                "sync_before_s": sync_before, "parts": dict(timer.parts)})
            return baked

        self.in_add = False
        gpu.compute.dispatch = counted_dispatch
        gpu_mod.baked_field = baked_field
        gpu_mod._add_rows = part("_add_rows", self.orig["_add_rows"])
        gpu_mod._update_cells = part("_update_cells", self.orig["_update_cells"])
        self.field.FieldGrid.element_rows = element_rows

    def disarm(self):
        import gpu
        for name, fn in self.orig.items():
            setattr(self.gpu_mod, name, fn)
        gpu.compute.dispatch = getattr(self, "orig_dispatch", gpu.compute.dispatch)
        self.field.FieldGrid.element_rows = self.orig_rows

    def restore(self):
        self.disarm()
        self.frame.envelope_field = self.orig_envelope_field


# ---------------------------------------------------------------------------
# the benchmark

class EnvelopeBench:
    def __init__(self, args, vdb_path):
        import bpy
        self.bpy, self.args = bpy, args
        self.mb = br.MidaBench(args, vdb_path, args.out)      # scene, orbit cameras, EngineTimer
        self.obj, self.scene = self.mb.obj, self.mb.scene
        br.set_style(self.obj.data, "mida", *args.range)
        inside = self.obj.data.mida.inside
        inside.range_low, inside.range_high = args.inside_range
        inside.base_color = INSIDE_COLOR
        self.scene.mida.texture_format = args.format
        self.scene.mida.render_samples = 1  # one jittered sample a pixel, as the figures in docs/benchmarks.md were measured
        self.field_timer = FieldTimer()
        self.configs = CONFIGS + (() if args.no_blind else BLIND_CONFIGS)
        self.runs = {c: {"engine": [], "call": [], "envelope_field": [], "warmup": [], "keys": []}
                     for c in self.configs}
        self.images = {}

        from mida_paint.engine import volume_cache
        from mida_paint.envelope import field
        from mida_paint.operators import cli
        entry = cli.loaded_volume(self.obj)
        self.shape = entry.grid.shape
        self.index_to_world = np.array(self.obj.matrix_world) @ entry.grid.index_to_object
        self.cell_size = entry.cell_size
        self.cell_counts = entry.cells.shape[:3]
        self.volume_cache = volume_cache

        # elements: centres uniform in the box, radii = scale x U(0.75, 1.25); one stream for all
        # (separate streams: element i is the same whatever the counts asked for)
        centre_rng, radius_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(args.seed).spawn(2))
        total = max(args.elements, args.bake_elements) + 1
        lo, hi = -0.5, np.array(self.shape, np.float64) - 0.5
        self.centres = centre_rng.uniform(lo, hi, (total, 3))   # index space = world space here
        self.unit_radii = radius_rng.uniform(0.75, 1.25, total)
        self.centres = self.centres @ self.index_to_world[:3, :3].T + self.index_to_world[:3, 3]
        self.threshold = 0.6                                    # ensure_envelope's threshold
        n = args.elements
        t0 = time.perf_counter()
        self.scale = args.radius_scale or calibrate_scale(self.shape, self.index_to_world, self.centres[:n],
                                                          self.unit_radii[:n], self.threshold, args.coverage)
        self.calibrate_s = time.perf_counter() - t0
        self.radii = self.unit_radii * self.scale

        from mida_paint.operators import envelope_ops
        self.env = envelope_ops.ensure_envelope(self.obj)
        self.env_name = self.env.name
        # The engine never uses Blender's tessellation of the envelope, which Blender redoes at the
        # MetaBall's render resolution in every render.render() call: coarsest, so that the
        # render.render() column times the engine's frame (the per-frame cost phase times both).
        self.ensure_render_resolution = self.env.data.render_resolution
        self.env.data.render_resolution = self.env.data.bl_rna.properties["render_resolution"].hard_max
        self.set_elements(n)
        # the envelope's coverage, measured on the engine's field grid from the Blender data
        grid = field.FieldGrid(self.shape, self.index_to_world, self.obj.data.mida.envelope_resolution)
        t0 = time.perf_counter()
        values = grid.bake(self.envelope_elements())
        self.coverage = {"fraction": float((values > self.threshold).mean()), "field_shape": list(grid.shape),
                         "numpy_bake_s": time.perf_counter() - t0, "field_max": float(values.max()),
                         "radius_scale": self.scale, "radius_min": float(self.radii[:n].min()),
                         "radius_max": float(self.radii[:n].max()), "calibration_s": self.calibrate_s}
        print(f"envelope: {n} balls, radius scale {self.scale:.2f} voxels "
              f"[{self.radii[:n].min():.1f}, {self.radii[:n].max():.1f}], covers "
              f"{100 * self.coverage['fraction']:.1f}% of the box (field {grid.shape})", flush=True)

    # -- Blender data ---------------------------------------------------------
    def set_elements(self, count):
        """The envelope's elements: the first `count` of the seeded stream."""
        mb = self.env.data
        self.bpy.context.view_layer.update()
        to_local = np.linalg.inv(np.array(self.env.matrix_world))
        scale = float(np.linalg.norm(np.array(self.env.matrix_world)[:3, 0]))
        while len(mb.elements) > count:
            mb.elements.remove(mb.elements[-1])
        for i in range(len(mb.elements), count):
            e = mb.elements.new(type='BALL')
            e.co = tuple(to_local[:3, :3] @ self.centres[i] + to_local[:3, 3])
            e.radius = float(self.radii[i] / scale)
        mb.update_tag()

    def envelope_elements(self):
        from mida_paint.engine import snapshot
        depsgraph = self.bpy.context.evaluated_depsgraph_get()
        settings = self.obj.evaluated_get(depsgraph).data.mida
        return snapshot.envelope_of(settings, self.obj.name, depsgraph).elements

    def configure(self, config):
        """Envelope on/off, surface opacity, and the styles (both empty for the *_blind configurations)."""
        m, args = self.obj.data.mida, self.args
        if config.startswith("none"):
            m.envelope = None
        else:
            m.envelope = self.env
            m.envelope_opacity = 0.5 if config.startswith("surface50") else 0.0
        blind = config.endswith("_blind")
        for region, rng in ((m.outside, args.range), (m.inside, args.inside_range)):
            lo, hi = (rng[0], rng[0]) if blind else rng      # an empty range hides the region
            if (region.range_low, region.range_high) != (lo, hi):
                region.range_low, region.range_high = lo, hi

    # -- frames -----------------------------------------------------------------
    def render(self):
        self.field_timer.band_s = 0.0
        call, engine = self.mb.render()
        return call, engine, self.field_timer.band_s

    def _record(self, config, key):
        run = self.runs[config]
        call, engine, env_s = self.render()
        run["call"].append(call)
        run["engine"].append(engine)
        run["envelope_field"].append(env_s)
        run["keys"].append(key)
        run["bands"] = self.mb.timer.bands

    def _save_image(self, config):
        if config in self.images or config.endswith("_blind"):
            return
        self.configure(config)
        self.mb.use_camera(0)
        self.render()
        color = self.mb.timer.last_color
        png = os.path.join(self.args.out, f"envelope_{config}.png")
        br.save_png(png, color)
        self.images[config] = {"png": png, "color": color.copy()}

    def warm_up(self, configs):
        for config in configs:
            self.configure(config)
            for i in range(self.args.warmup):
                self.mb.use_camera(i)
                self.runs[config]["warmup"].append(self.render())

    def block(self, config, rnd):
        """--blocks: warm-up, then every camera, for one configuration."""
        args = self.args
        self.warm_up([config])
        for i in range(args.frames):
            self.mb.use_camera(i)
            self._record(config, (rnd, i))
        self._save_image(config)
        e = self.runs[config]["engine"][-args.frames:]
        print(f"  {config:16s}: engine median {statistics.median(e) * 1e3:.1f} ms", flush=True)

    def interleaved(self, configs, rnd):
        """Default: per camera, one frame of each configuration (order rotating), so that slow spells
        of a shared machine hit every configuration alike; the cameras pair the frames."""
        args = self.args
        for i in range(args.frames):
            self.mb.use_camera(i)
            shift = (i + rnd) % len(configs)
            for config in configs[shift:] + configs[:shift]:
                self.configure(config)
                self._record(config, (rnd, i))
        for config in configs:
            e = self.runs[config]["engine"][-args.frames:]
            print(f"  {config:16s}: engine median {statistics.median(e) * 1e3:.1f} ms", flush=True)

    def frame_results(self):
        out = {}
        for config, run in self.runs.items():
            # blind configurations against the blind no-envelope run, the others against no envelope
            ref_run = self.runs["none_blind" if config.endswith("_blind") else "none"]
            ref = ref_run["engine"]
            base, base_min = statistics.median(ref), min(ref)
            e, c = run["engine"], run["call"]
            med = statistics.median(e)
            by_key = dict(zip(ref_run["keys"], ref))
            paired = [t / by_key[k] for k, t in zip(run["keys"], e) if k in by_key]
            out[config] = {
                "frames": len(e), "bands_per_frame": run.get("bands"),
                "engine_median_s": med, "engine_min_s": min(e), "engine_max_s": max(e),
                "round_medians_s": br.round_medians(e, self.args.frames),
                "call_median_s": statistics.median(c),
                "envelope_field_median_s": statistics.median(run["envelope_field"]),
                "ratio_median": med / base, "ratio_min": min(e) / base_min,
                "ratio_paired": statistics.median(paired) if paired else None,
                "engine_frame_times_s": [round(t, 6) for t in e],
                "call_frame_times_s": [round(t, 6) for t in c],
                "first_warmup": run["warmup"][0] if run["warmup"] else None,
            }
        return out

    def image_check(self):
        """What the envelope changes in the first camera's image."""
        out = {}
        none = self.images["none"]["color"]
        for config, im in self.images.items():
            c = im["color"]
            rgb = np.clip(c[..., :3], 0, 1)
            d = {"png": os.path.relpath(im["png"], ROOT), "mean_255": round(float(rgb.mean() * 255), 2),
                 "lit_fraction": round(float((c[..., 3] > 0.02).mean()), 4),
                 # "red" pixels: the inside style's colour (red >> blue)
                 "red_fraction": round(float(((rgb[..., 0] - rgb[..., 2]) > 0.1).mean()), 4),
                 # "blue" pixels: the envelope surface's default colour (0.35, 0.7, 1.0)
                 "blue_fraction": round(float(((rgb[..., 2] - rgb[..., 0]) > 0.1).mean()), 4)}
            if config != "none":
                diff = np.abs(np.clip(c, 0, 1) - np.clip(none, 0, 1)).max(-1)
                d["changed_fraction_vs_none"] = round(float((diff > 2 / 255).mean()), 4)
                d["mean_abs_diff_vs_none_255"] = round(float(diff.mean() * 255), 2)
            out[config] = d
        return out

    # -- bakes -------------------------------------------------------------------
    def set_radius_factor(self, factor):
        """Scale every element's radius (and the stream's, for elements added later)."""
        self.radii = self.unit_radii * self.scale * factor
        scale = float(np.linalg.norm(np.array(self.env.matrix_world)[:3, 0]))
        for i, e in enumerate(self.env.data.elements):
            e.radius = float(self.radii[i] / scale)
        self.env.data.update_tag()

    def bake_phase(self):
        """Bake timings at a small image size (the bake does not depend on it; one band per frame)."""
        args, ft = self.args, self.field_timer
        render = self.scene.render
        render.resolution_x = render.resolution_y = args.bake_size
        self.configure("surface0")
        self.obj.data.mida.envelope_resolution = args.bake_resolution
        ft.calls = []
        workload = {}
        ft.arm()
        try:
            def frame(tag):
                start = len(ft.calls)
                ft.rows_acc = 0.0
                self.bpy.ops.render.render()
                for c in ft.calls[start:]:
                    c["case"] = tag
                return ft.calls[start:]

            mb = self.env.data
            for factor in args.bake_radius_factors:
                self.set_elements(args.elements)
                self.set_radius_factor(factor)
                frame("setup")
                # grow to BAKE_ELEMENTS (one incremental add of the difference), then check the cache
                self.set_elements(args.bake_elements)
                frame(f"grow@{factor:g}")
                frame(f"unchanged@{factor:g}")
                for rep in range(args.bake_reps):
                    # full rebake: element 0 moved (not an append), alternately there and back
                    mb.elements[0].co.x += 0.5 if rep % 2 == 0 else -0.5
                    mb.update_tag()
                    frame(f"full@{factor:g}")
                    # incremental: one element appended, then removed again
                    self.set_elements(args.bake_elements + 1)
                    frame(f"append@{factor:g}")
                    self.set_elements(args.bake_elements)
                    frame(f"remove@{factor:g}")
                frame(f"unchanged@{factor:g}")
                baked = next(iter(self.field_timer.gpu_mod.cached().values()))
                r = baked.rows
                box = np.prod(r[:, 25:28] - r[:, 22:25] + 1, axis=1)
                workload[f"{factor:g}"] = {
                    "elements": int(len(r)), "box_texels": int(box.sum()),
                    "radius_min": float(self.radii[:args.bake_elements].min()),
                    "radius_max": float(self.radii[:args.bake_elements].max()),
                    "field_shape": list(baked.grid.shape)}
            self.set_radius_factor(1.0)
            # sync cost alone: reads of the finished cell texture
            baked = next(iter(self.field_timer.gpu_mod.cached().values()))
            sync_probe = {}

            def probe(engine, depsgraph):
                times = [FieldTimer._sync(baked.cells) for _ in range(7)]
                sync_probe["cells_read_s"] = statistics.median(times)
                engine.end_result(engine.begin_result(0, 0, 1, 1))

            from mida_paint.engine import render_engine
            saved = render_engine.MIDA_RenderEngine.render
            render_engine.MIDA_RenderEngine.render = lambda engine, dg: probe(engine, dg)
            try:
                self.bpy.ops.render.render()
            except Exception as exc:      # a probe only
                print(f"sync probe failed: {exc}", file=sys.stderr)
            finally:
                render_engine.MIDA_RenderEngine.render = saved
        finally:
            ft.disarm()
            render.resolution_x = render.resolution_y = args.size
        out = self.bake_results(ft.calls, sync_probe)
        out["workload"] = workload
        return out

    def bake_results(self, calls, sync_probe):
        by = {}
        for c in calls:
            by.setdefault(c["case"], []).append(c)
        out = {"calls": calls, "sync_probe": sync_probe, "cases": {}}
        expect = {"full": "full", "append": "incremental", "remove": "incremental", "grow": "incremental"}
        for case, cs in by.items():
            if case == "setup":
                continue
            kind = case.split("@")[0]
            first = cs if kind == "unchanged" else [c for c in cs if c["kind"] != "unchanged"] or cs[:1]
            secs = [c["seconds"] for c in first]
            parts = {name: statistics.median(c["parts"].get(name, 0.0) for c in first)
                     for name in ("element_rows", "_add_rows", "_update_cells", "add_dispatches")}
            out["cases"][case] = {
                "n": len(secs), "median_s": statistics.median(secs), "min_s": min(secs), "max_s": max(secs),
                "kinds": sorted({c["kind"] for c in first}), "rows": first[-1]["rows"],
                "expected_kind": expect.get(kind, "unchanged"),
                "as_expected": all(c["kind"] == expect.get(kind, "unchanged") for c in first),
                "parts_median_s": parts,
                "sync_after_median_s": statistics.median(c["sync_after_s"] for c in first),
                "times_s": [round(t, 6) for t in secs],
            }
        return out


# ---------------------------------------------------------------------------
# report

def ms(s, digits=0):
    return "-" if s is None else f"{s * 1e3:.{digits}f}"


BAKE_TARGETS = {"full": 0.100, "append": 0.010}


def report(args, bench, frames, bakes, images, cpu, gl, command):
    cov = bench.coverage
    L = ["## Envelope cost: frame time and field bakes (`bench/bench_envelope.py`)", ""]
    L.append(f"- Date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}")
    L.append(f"- Machine: {br.machine_line()}")
    L.append(f"- Engine source: {br.source_state()}")
    L.append(f"- Blender (bpy) {bench.bpy.app.version_string}; OpenGL renderer `{gl.get('renderer')}`, "
             f"`{gl.get('version')}` ({gl.get('vendor')}, backend {gl.get('backend')})")
    L.append(f"- Command: `{command}`")
    L.append(f"- Workload: the {args.n}^3 phantom of bench_render.py, {args.size}x{args.size} px, {args.format}, "
             f"the same orbit cameras (elevation {args.elevation:g} deg, {args.frames} azimuths), outside style = "
             f"the add-on's default ('mida', gamma 0) on [{args.range[0]:g}, {args.range[1]:g}], inside style the "
             f"same with range [{args.inside_range[0]:g}, {args.inside_range[1]:g}] and base colour "
             f"{INSIDE_COLOR}. Envelope: {args.elements} BALL elements (stiffness 2, threshold 0.6), centres "
             f"uniform in the box (seed {args.seed}), radii {cov['radius_min']:.1f}-{cov['radius_max']:.1f} voxels "
             f"(scale {cov['radius_scale']:.2f} x U(0.75, 1.25), bisected for {100 * args.coverage:.0f}% cover); "
             f"it holds **{100 * cov['fraction']:.1f}%** of the box (envelope.field on the engine's "
             f"{'x'.join(map(str, cov['field_shape']))} field grid: fraction of texels above the threshold). "
             f"{args.rounds} rounds x {args.frames} timed frames per configuration, after {args.warmup} warm-up "
             "frames each; " + ("configurations in blocks, the block order rotating per round" if args.blocks else
                                "configurations interleaved: per camera one frame of each, the order rotating")
             + "; frames pooled. Baked fields are kept while the envelope is off (the engine would drop and "
             "rebake them), so switching configurations costs no bake.")
    L.append(f"- Other processes used {100 * cpu.get('other_cpu_frac', 0):.0f}% of the CPUs during the frame rounds "
             f"(steal {100 * cpu.get('steal_frac', 0):.0f}%).")
    L.append("")
    L.append("| configuration | frame median ms | min | max | per-round medians ms | of which envelope_field ms "
             "| `render.render()` median ms | **median / no envelope** | paired | min / no envelope |")
    L.append("|---|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    for config, r in frames.items():
        L.append(f"| {LABEL[config]} | {ms(r['engine_median_s'])} | {ms(r['engine_min_s'])} "
                 f"| {ms(r['engine_max_s'])} | {'/'.join(ms(t) for t in r['round_medians_s'])} "
                 f"| {ms(r['envelope_field_median_s'], 1)} | {ms(r['call_median_s'])} "
                 f"| **{r['ratio_median']:.2f}** | {r['ratio_paired']:.2f} | {r['ratio_min']:.2f} |")
    L.append("")
    L.append(f"*Frame*: FrameRenderer.draw + read_texture of the {frames['none']['bands_per_frame']} bands of a "
             "frame (as bench_render.py; the read waits for the GPU). *envelope_field*: the engine's per-band "
             "call that gets the elements' texel-space rows and compares them with the cached bake "
             "(CPU; no GPU work when nothing changed), summed over the bands. *Both styles empty*: the same "
             "frames with empty inside and outside ranges, so that no sample is drawn: what is left is the "
             "per-pixel set-up and, with the surface on, the search for envelope crossings. Ratios are against "
             "the no-envelope row with the same styles: of the medians, *paired* = median over the cameras "
             "and rounds of the ratio of the two frames of the same camera, *min* = of the fastest frames. Target: envelope / no envelope <= 1.15.")
    L.append("")
    L.append(f"Field bakes, {args.bake_elements} elements (the first {args.elements} above plus more from the "
             f"same stream), field resolution {args.bake_resolution}, timed inside render(): "
             f"`envelope_gpu.baked_field` is wrapped, and the clock starts and stops after a read-back "
             f"(`GPUTexture.read()`) of the field's macro-cell texture, which the bake's last dispatch writes "
             f"({ms(bakes['sync_probe'].get('cells_read_s'), 2)} ms alone). Radii factor 1 = the distribution "
             "above; smaller factors scale every radius.")
    L.append("")
    L.append("| case | radii voxels | calls | median ms | min | max | element rows ms | add dispatches ms "
             "| cell min/max ms | target |")
    L.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---|")
    names = {"full": f"full rebake ({args.bake_elements} elements)",
             "append": f"incremental: 1 element appended to {args.bake_elements}",
             "remove": "incremental: that element removed",
             "grow": f"incremental: {args.bake_elements - args.elements} appended to {args.elements} (once)",
             "unchanged": f"unchanged ({args.bake_elements} elements, each frame)"}
    for factor in args.bake_radius_factors:
        w = bakes["workload"].get(f"{factor:g}", {})
        radii = f"{w.get('radius_min', 0):.0f}-{w.get('radius_max', 0):.0f}"
        for kind in ("full", "append", "remove", "grow", "unchanged"):
            r = bakes["cases"].get(f"{kind}@{factor:g}")
            if not r:
                continue
            p = r["parts_median_s"]
            t = BAKE_TARGETS.get(kind)
            verdict = "-" if t is None else (f"< {t * 1e3:.0f} ms: " + ("met" if r["median_s"] < t else "**missed**"))
            if not r["as_expected"]:
                verdict += f" (bake kinds {r['kinds']}!)"
            L.append(f"| {names[kind]} | {radii} | {r['n']} | {ms(r['median_s'], 1)} | {ms(r['min_s'], 1)} "
                     f"| {ms(r['max_s'], 1)} | {ms(p['element_rows'], 1)} | {ms(p['_add_rows'], 1)} "
                     f"| {ms(p['_update_cells'], 1)} | {verdict} |")
    L.append("")
    L.append("*median*: element rows + the synchronised baked_field call, i.e. what one frame pays for the "
             "update. Breakdown columns: envelope.field.FieldGrid.element_rows (CPU, every frame: the rows are the "
             "cache's diff key), envelope_gpu._add_rows (the per-tile element lists packed into textures and "
             "gpu_shaders/field_add.comp dispatched once per batch of elements; llvmpipe returns "
             "from a dispatch when it is done, so no read-back there) and envelope_gpu._update_cells (the two "
             "cell min/max passes, then a read-back). Texel work of a full rebake (sum of the elements' texel "
             "boxes): " + ", ".join(f"radii x{f}: {w['box_texels'] / 1e6:.1f} M texels for {w['elements']} elements"
                                    for f, w in bakes["workload"].items()) + ".")
    L.append("")
    L.append("Image check (first camera, `out/bench/envelope_*.png`):")
    L.append("")
    for config, d in images.items():
        extra = (f", {100 * d['changed_fraction_vs_none']:.0f}% of the pixels differ from no envelope "
                 f"(mean |diff| {d['mean_abs_diff_vs_none_255']}/255)" if "changed_fraction_vs_none" in d else "")
        L.append(f"- {LABEL[config]}: mean {d['mean_255']}/255, red (inside style) {100 * d['red_fraction']:.1f}% "
                 f"of the pixels, blue (surface colour) {100 * d['blue_fraction']:.1f}%{extra}")
    L += br.bullets("Interpretation", interpretation(args, frames, bakes))
    return "\n".join(L) + "\n"


def interpretation(args, frames, bakes):
    out = []
    none = frames["none"]
    for config in ("surface0", "surface50"):
        r = frames[config]
        extra = r["engine_median_s"] - none["engine_median_s"]
        share = r["envelope_field_median_s"] / extra if extra > 0 else 0.0
        out.append(f"{LABEL[config]}: **{r['ratio_median']:.2f}x** the frame time without envelope "
                   f"({ms(r['engine_median_s'])} vs {ms(none['engine_median_s'])} ms median; paired "
                   f"{r['ratio_paired']:.2f}x, fastest frames {r['ratio_min']:.2f}x), target 1.15x "
                   f"**{'met' if r['ratio_median'] <= 1.15 else 'missed'}**. "
                   f"{ms(r['envelope_field_median_s'], 1)} ms of it ({100 * share:.0f}% of the extra time) is "
                   f"CPU work in envelope_field (the texel-space rows of all {args.elements} elements and "
                   f"their comparison with the cached bake, which finds that nothing changed; "
                   f"{r['bands_per_frame']} bands per frame).")
    if "surface50_blind" in frames and "none_blind" in frames:
        sb, nb = frames["surface50_blind"], frames["none_blind"]
        out.append(f"With both styles empty a frame costs {ms(nb['engine_median_s'])} ms without envelope and "
                   f"{ms(sb['engine_median_s'])} ms with the surface on: the search for surface crossings alone "
                   f"(the field tested at points one field texel apart along the whole ray wherever its macro cell "
                   f"straddles the threshold, since the surface may lie where no style sees anything; then 4 "
                   f"bisection steps and a 3-lookup normal per crossing) adds "
                   f"{ms(sb['engine_median_s'] - nb['engine_median_s'])} ms, against "
                   f"{ms(frames['surface50']['engine_median_s'] - none['engine_median_s'])} ms that the surface-on "
                   "frame adds with the styles drawn (between crossings the volume is marched with no field "
                   "lookup). With the surface off, samples in straddling cells look the field up one by one "
                   "instead: only the samples that are drawn pay.")
    for factor in args.bake_radius_factors:
        full, app = bakes["cases"].get(f"full@{factor:g}"), bakes["cases"].get(f"append@{factor:g}")
        w = bakes["workload"].get(f"{factor:g}", {})
        if full:
            p = full["parts_median_s"]
            out.append(f"Full rebake, radii x{factor:g}: {ms(full['median_s'])} ms, target < 100 ms "
                       f"**{'met' if full['median_s'] < 0.1 else 'missed'}**; {ms(p['_add_rows'])} ms of it add "
                       f"the {w.get('elements')} elements in {p['add_dispatches']:.0f} dispatch(es) "
                       f"({p['_add_rows'] / max(w.get('box_texels', 1), 1) * 1e9:.2f} ns per box texel, "
                       "packing the tile lists included), element "
                       f"rows {ms(p['element_rows'], 1)} ms, cell ranges {ms(p['_update_cells'], 1)} ms.")
        if app:
            p = app["parts_median_s"]
            out.append(f"One element appended, radii x{factor:g}: {ms(app['median_s'], 1)} ms, target < 10 ms "
                       f"**{'met' if app['median_s'] < 0.01 else 'missed'}**; element rows "
                       f"{ms(p['element_rows'], 1)} ms (all {args.bake_elements + 1} rows are rebuilt to diff them "
                       f"with the cache), its add {ms(p['_add_rows'], 1)} ms, cell ranges "
                       f"{ms(p['_update_cells'], 1)} ms.")
    out.append("llvmpipe runs the shaders on the CPU cores in 8-wide SIMD and executes both sides of a divergent "
               "branch, so code in the march loop costs at every step even where it is skipped, and every "
               "compute invocation has a fixed cost even when it returns at once; on a real GPU the shader parts "
               "shrink, the Python parts (element rows, packing the tile lists) do not.")
    return out


# ---------------------------------------------------------------------------
# per-frame cost: where the time around the engine's work goes

COST_MARK = "bench_envelope_frame_cost"
COST_CONFIGS = (
    ("no_metaball", "no envelope, MetaBall hidden from render"),
    ("none_kept", "no envelope, MetaBall kept in the scene (the frame rounds' 'no envelope')"),
    ("envelope_fine", "envelope, MetaBall render resolution as ensure_envelope sets it (box/96)"),
    ("envelope_coarse", "envelope, MetaBall render resolution = the box (one cell)"),
)


def frame_cost_phase(bench, frames):
    """render.render() against the engine's own work, per configuration: the engine's render()
    (snapshot + bands + result copy, render_engine.last_frame_times) and its FrameRenderer.draw +
    read_texture (EngineTimer). Then whole animations (render(animation=True), PNGs written) with
    element 0 keyframed moving: frame-to-frame time against the engine's render()."""
    from mida_paint.engine import render_engine
    bpy, mb, env = bench.bpy, bench.env.data, bench.env
    fine, coarse = bench.ensure_render_resolution, mb.render_resolution
    box = float(np.linalg.norm(bench.index_to_world[:3, :3] @ np.array(bench.shape, float)))
    out = {"fine_render_resolution": fine, "coarse_render_resolution": box, "configs": {}, "animation": {}}

    def configure(config):
        env.hide_render = config == "no_metaball"
        bench.configure("none" if config in ("no_metaball", "none_kept") else "surface50")
        mb.render_resolution = box if config == "envelope_coarse" else fine

    for config, _label in COST_CONFIGS:
        configure(config)
        calls, engine, draws = [], [], []
        for i in range(frames + 2):
            bench.mb.use_camera(i)
            call, draw = bench.mb.render()
            if i >= 2:          # warm-up: shader variants, first upload
                calls.append(call)
                draws.append(draw)
                engine.append(render_engine.last_frame_times["render_s"])
        med = {k: statistics.median(v) for k, v in (("call", calls), ("engine", engine), ("draw", draws))}
        out["configs"][config] = {**{f"{k}_median_s": v for k, v in med.items()},
                                  "call_over_draw": med["call"] / med["draw"],
                                  "call_over_engine": med["call"] / med["engine"], "n": len(calls)}
        print(f"  cost {config:16s}: render.render() {med['call'] * 1e3:.0f} ms, engine render() "
              f"{med['engine'] * 1e3:.0f} ms, draw {med['draw'] * 1e3:.0f} ms, ratio {med['call'] / med['draw']:.2f}",
              flush=True)
    scene = bench.scene
    element = mb.elements[0]
    x0 = element.co.x
    for config in ("envelope_fine", "envelope_coarse"):
        configure(config)
        bench.mb.use_camera(0)
        element.co.x = x0
        element.keyframe_insert("co", frame=1)
        element.co.x = x0 + 20.0
        element.keyframe_insert("co", frame=frames)
        scene.frame_start, scene.frame_end = 1, frames
        scene.render.filepath = os.path.join(bench.args.out, "cost_anim", f"{config}_")
        stamps, engine = [], []

        def post(*_):
            stamps.append(time.perf_counter())
            engine.append(render_engine.last_frame_times["render_s"])
        bpy.app.handlers.render_post.append(post)
        try:
            bpy.ops.render.render(animation=True)
        finally:
            bpy.app.handlers.render_post.remove(post)
            mb.animation_data_clear()
            element.co.x = x0
        gaps = np.diff(stamps)
        frame_s, engine_s = float(np.median(gaps)), float(np.median(engine[1:]))
        out["animation"][config] = {"frame_to_frame_median_s": frame_s, "engine_median_s": engine_s,
                                    "ratio": frame_s / engine_s, "frames": len(stamps)}
        print(f"  animation {config:16s}: frame to frame {frame_s * 1e3:.0f} ms, engine render() "
              f"{engine_s * 1e3:.0f} ms, ratio {frame_s / engine_s:.2f}", flush=True)
    env.hide_render = False
    mb.render_resolution = coarse
    return out


def cost_report(args, cost, command):
    rows = ["## Per-frame cost: render.render() against the engine's work", "",
            f"- Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
            f"- Machine: {br.machine_line()}", f"- Engine source: {br.source_state()}", f"- Command: `{command}`",
            f"- Workload: bench_envelope's (the {args.n}^3 phantom, {args.size}x{args.size}, the same cameras and "
            f"styles, {args.elements} BALL elements, surface 50%); {cost['configs']['no_metaball']['n']} frames a "
            "configuration after 2 warm-up frames, medians.", "",
            "| configuration | `render.render()` ms | engine `render()` ms | draw + read ms | "
            "**render.render() / draw** | render.render() / engine render() |", "|---|---:|---:|---:|---:|---:|"]
    for config, label in COST_CONFIGS:
        r = cost["configs"][config]
        rows.append(f"| {label} | {ms(r['call_median_s'])} | {ms(r['engine_median_s'])} | {ms(r['draw_median_s'])} | "
                    f"**{r['call_over_draw']:.2f}** | {r['call_over_engine']:.2f} |")
    rows += ["", "Animations (`render.render(animation=True)`, PNGs written, element 0 keyframed moving 20 voxels):", "",
             "| MetaBall render resolution | frame to frame ms | engine `render()` ms | **ratio** |", "|---|---:|---:|---:|"]
    for config, label in (("envelope_fine", "box/96 (ensure_envelope)"), ("envelope_coarse", "the box (one cell)")):
        r = cost["animation"][config]
        rows.append(f"| {label} | {ms(r['frame_to_frame_median_s'])} | {ms(r['engine_median_s'])} | **{r['ratio']:.2f}** |")
    rows += ["", "*draw + read*: FrameRenderer.draw + read_texture of every band (the frame time of the rounds above); "
             "*engine render()*: the engine's whole render() (snapshot, bands, render-result copy; "
             "`render_engine.last_frame_times`).", "",
             "Where the time went: Blender tessellates every visible MetaBall at its *render* resolution while it "
             "evaluates the render depsgraph: once per `render.render()` call (each call builds a new depsgraph) and, "
             "in an animation, on every frame where an element moves. ensure_envelope sets that resolution to box/96, "
             "finer than the viewport's box/48, although the MIDA engine never uses the mesh (it bakes the field "
             "itself). The 530 ms `render.render()` of the rounds above is that tessellation: its 'no envelope' "
             "configuration keeps the MetaBall object in the scene. The snapshot, the render-result copy "
             "(foreach_set) and PNG writing are a few ms. Fix: a MetaBall render resolution of the box "
             "(ensure_envelope, requested; `mida render` sets the coarsest for its own renders, and so does "
             "this benchmark's frame rounds from now on: the rounds above were measured before)."]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--size", type=int, default=400)
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--elevation", type=float, default=20.0)
    ap.add_argument("--range", nargs=2, type=float, default=(1150.0, 3100.0), metavar=("LO", "HI"))
    ap.add_argument("--inside-range", nargs=2, type=float, default=(1800.0, 3100.0), metavar=("LO", "HI"))
    ap.add_argument("--format", default="R32F")
    ap.add_argument("--elements", type=int, default=200)
    ap.add_argument("--coverage", type=float, default=0.5)
    ap.add_argument("--radius-scale", type=float, default=None, help="skip the coverage bisection")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-blind", action="store_true", help="skip the configurations with both styles empty")
    ap.add_argument("--blocks", action="store_true",
                    help="time each configuration in a block of frames per round instead of interleaving them per camera")
    ap.add_argument("--bake-elements", type=int, default=500)
    ap.add_argument("--bake-resolution", type=int, default=128)
    ap.add_argument("--bake-reps", type=int, default=9)
    ap.add_argument("--bake-radius-factors", default="1,0.5", help="comma list of radius scale factors")
    ap.add_argument("--bake-size", type=int, default=64, help="image size of the bake frames")
    ap.add_argument("--skip-frames", action="store_true", help="bake timings only (no doc update)")
    ap.add_argument("--cost-only", action="store_true",
                    help="only the per-frame cost phase (render.render() against the engine's work)")
    ap.add_argument("--cost-frames", type=int, default=8)
    ap.add_argument("--out", default=br.DEFAULT_OUT)
    ap.add_argument("--doc", default=br.DOC)
    ap.add_argument("--no-doc", action="store_true")
    args = ap.parse_args(argv)
    args.range, args.inside_range = tuple(args.range), tuple(args.inside_range)
    args.bake_radius_factors = [float(f) for f in args.bake_radius_factors.split(",") if f.strip()]
    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    os.makedirs(args.out, exist_ok=True)

    import phantom
    t0 = time.perf_counter()
    vol = phantom.make_phantom(args.n)
    print(f"phantom {vol.shape} in {time.perf_counter() - t0:.1f}s", flush=True)
    br.load_addon()
    vdb_path = os.path.join(args.out, f"phantom{args.n}.vdb")
    br.write_vdb(vdb_path, vol.astype(np.float32))
    del vol

    bench = EnvelopeBench(args, vdb_path)
    if args.cost_only:
        cost = frame_cost_phase(bench, args.cost_frames)
        br.write_results(os.path.join(args.out, "envelope_cost_results.json"), cost,
                         None if args.no_doc else args.doc, COST_MARK, lambda: cost_report(args, cost, command))
        return 0
    cpu = br.CpuMeter()
    frames = images = None
    if not args.skip_frames:
        configs = bench.configs
        # Keep every baked field while the envelope is switched off and on (the engine drops the
        # fields of envelopes a frame does not draw): a frame without envelope does no field work
        # either way, and switching back then does not rebake.
        from mida_paint.engine import envelope_gpu
        saved_retain, envelope_gpu.retain = envelope_gpu.retain, lambda keys: None
        try:
            if not args.blocks:
                bench.warm_up(configs)
            for rnd in range(args.rounds):
                print(f"round {rnd + 1}/{args.rounds}", flush=True)
                with cpu:
                    if args.blocks:
                        for config in configs[rnd % len(configs):] + configs[:rnd % len(configs)]:
                            bench.block(config, rnd)
                    else:
                        bench.interleaved(configs, rnd)
            for config in configs:
                bench._save_image(config)
        finally:
            envelope_gpu.retain = saved_retain
        frames = bench.frame_results()
        images = bench.image_check()
    bakes = bench.bake_phase()
    gl = bench.mb.timer.gl or {}
    bench.mb.timer.restore()
    bench.field_timer.restore()

    print()
    print(f"coverage {bench.coverage}")
    if frames:
        for config, r in frames.items():
            print(f"{config:16s}: median {ms(r['engine_median_s'], 1)} ms [{ms(r['engine_min_s'], 1)}, "
                  f"{ms(r['engine_max_s'], 1)}] rounds {[round(t * 1e3, 1) for t in r['round_medians_s']]} "
                  f"envelope_field {ms(r['envelope_field_median_s'], 2)} ms, render() {ms(r['call_median_s'])} ms, "
                  f"ratio median {r['ratio_median']:.3f} paired {r['ratio_paired']:.3f} min {r['ratio_min']:.3f}")
        for config, d in images.items():
            print(f"image {config}: {d}")
    print(f"sync probe: {bakes['sync_probe']}; workload {bakes['workload']}")
    for case, r in bakes["cases"].items():
        print(f"bake {case:14s}: median {ms(r['median_s'], 2)} ms [{ms(r['min_s'], 2)}, {ms(r['max_s'], 2)}] "
              f"n={r['n']} rows={r['rows']} kinds={r['kinds']} ok={r['as_expected']} "
              f"parts {{{', '.join(f'{k}: {v:g}' if k == 'add_dispatches' else f'{k}: {v * 1e3:.2f} ms' for k, v in r['parts_median_s'].items())}}}")
    print(f"CPU share of other processes during the frame rounds: {cpu.summary()}")

    results = {"args": vars(args), "coverage": bench.coverage, "frames": frames, "images": images,
               "bakes": bakes, "gl": gl, "cpu_meter": cpu.summary(), "machine": br.machine_line()}
    br.write_results(os.path.join(args.out, "envelope_results.json"), results,
                     None if args.no_doc or args.skip_frames else args.doc, MARK,
                     lambda: report(args, bench, frames, bakes, images, cpu.summary(), gl, command))
    return 0


if __name__ == "__main__":
    br.exit_process(main())
