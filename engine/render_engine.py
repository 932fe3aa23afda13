"""MIDA RenderEngine: render() for F12 and background renders, view_draw() for the Rendered viewport.

Both call FrameRenderer.draw with a FrameView; nothing here may raise into
Blender's render loop, so failures become reports and the frame still renders.
"""

import os
import time
import traceback

import bpy
import numpy as np

from .. import modes
from . import snapshot as snapshots
from . import envelope_gpu, passes as render_passes, progressive, status, volume_cache
from .ranges import set_ranges_from_histogram
from .frame import FrameRenderer, FrameView, read_texture, wait_for_gpu
from ..preferences import gpu_memory_budget_bytes, largest_texture_bytes, navigation_fps
from ..constants import FAR_DEPTH

# Final renders are drawn in bands of about this many pixels (256 rows of a 1920-pixel frame):
# progress, cancelling, and no draw long enough for a GPU's timeout. A smaller frame is one band:
# each band's draw ends with the renderer's threads waiting for the last one's tiles (one band
# instead of two took 0.94x the frame on the real CT here, bench/bench_render.py --real-ct).
BAND_PIXELS = 256 * 1920


def band_rows(width):
    """Rows per band of a final render width pixels wide."""
    return max(1, BAND_PIXELS // max(width, 1))


_final_renderer = []


def reading_note(frame, snap):
    """The stats line of a final render about to read a volume that is not in the cache yet, or
    None: a large file takes seconds to minutes (a 1024^3 one about a minute here), which the
    line would otherwise spend at band 1."""
    cached = volume_cache.cached_keys()
    for draw in snap.volumes:
        if volume_cache.cache_key(draw.path, draw.grid_name) not in cached:
            return f"MIDA | Frame {frame} | reading {draw.name} ({os.path.basename(draw.path)})"
    return None


def final_renderer():
    """The frame renderer of final renders: Blender makes a new engine for each render, and a
    renderer of its own would make its render targets anew every frame (1.9 ms a band at 400 x 256)."""
    if not _final_renderer:
        _final_renderer.append(FrameRenderer())
    return _final_renderer[0]

# Callables given (color, depth) float arrays of each finished final render;
# tests use them to read the exact pass values.
CAPTURE_HOOKS = []
# Callables given {pass name: float array (h, w, channels)} of the extra passes (engine/passes.py)
# each finished final render wrote; empty when none is enabled.
PASS_HOOKS = []

# Seconds of the last final render's parts (snapshot, draw with read-back, render-result copy,
# whole render()): what bench/bench_envelope.py and bench/soak_animation.py compare with the
# render.render() call around it.
last_frame_times = {}


def update_volume_limits():
    """The memory budget and largest texture preferences for the volume cache (read each frame: the
    user may change them).
    The 3D texture size stays volume_cache's guaranteed one: Blender 5.0's gpu.capabilities
    does not report the real limit."""
    volume_cache.set_limits(gpu_memory_budget_bytes(), texture_bytes=largest_texture_bytes())


def render_rect(render):
    """Full image size and the (x, y, w, h) rect to render: resolution %, border and crop."""
    scale = render.resolution_percentage / 100.0
    width = max(1, int(render.resolution_x * scale))
    height = max(1, int(render.resolution_y * scale))
    if not render.use_border:
        return (width, height), (0, 0, width, height)
    x0, x1 = int(render.border_min_x * width), int(render.border_max_x * width)
    y0, y1 = int(render.border_min_y * height), int(render.border_max_y * height)
    x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
    return (width, height), (x0, y0, x1 - x0, y1 - y0)


class MIDA_RenderEngine(bpy.types.RenderEngine):
    bl_idname = "MIDA"
    bl_label = "MIDA"
    bl_use_gpu_context = True
    bl_use_preview = False
    bl_use_postprocess = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.frame_renderer = FrameRenderer()
        self.accumulation = progressive.ViewportAccumulation()     # the viewport's refinement
        self._shown = None          # the viewport's last drawn texture (the finished mean)
        self.navigation = progressive.NavigationResolution()      # measured viewport frame times

    # -- final render -----------------------------------------------------
    def render(self, depsgraph):
        started = time.perf_counter()
        times = {"snapshot_s": 0.0, "draw_s": 0.0}
        scene = depsgraph.scene
        full_size, (x, y, w, h) = render_rect(scene.render)
        color = np.zeros((h, w, 4), np.float32)
        depth = np.full((h, w, 1), FAR_DEPTH, np.float32)
        wanted = render_passes.enabled(depsgraph.view_layer)
        variants = render_passes.variants_of(wanted)
        variant_colors = {which: np.zeros((h, w, 4), np.float32) for which in variants}
        denoising = {which: np.zeros((h, w, 4), np.float32) for which in ("albedo", "normal")} \
            if render_passes.wants_denoising_data(wanted) else {}
        try:
            camera = scene.camera
            if camera is None:
                self.report({'ERROR'}, "MIDA: the scene has no active camera")
            else:
                view, proj = snapshots.camera_matrices(depsgraph, camera, *full_size)
                snap = snapshots.take(depsgraph)
                if bpy.app.background and volume_cache.first_final_render(
                        [volume_cache.cache_key(d.path, d.grid_name) for d in snap.volumes]):
                    release_blender_volume_trees()      # once a volume, before its first final frame
                variant_snaps = {which: render_passes.variant(snap, which) for which in variants}
                times["snapshot_s"] = time.perf_counter() - started
                status.begin_frame()
                update_volume_limits()
                reading = reading_note(scene.frame_current, snap)
                if reading:
                    self.update_stats("", reading)
                band_h = band_rows(w)
                rows = list(range(0, h, band_h))
                # one sample where every sample would be the same frame (no jitter, no Monte Carlo mode)
                samples = scene.mida.render_samples if modes.takes_samples(
                    [s for d in snap.volumes for s in (d.outside, d.inside)], snap.use_jitter) else 1
                with envelope_gpu.final_bakes():     # frame N alone equals frame N of an animation
                    for done, row in enumerate(rows):
                        if self.test_break():
                            break
                        self.update_stats("", f"MIDA | Frame {scene.frame_current} | band {done + 1}/{len(rows)}"
                                              f" | {samples} samples")
                        rows_here = min(band_h, h - row)
                        band = (x, y + row, w, rows_here)
                        means = self._band_means({None: snap, **variant_snaps}, view, proj, full_size, band,
                                                 samples, **({"denoise_data": True} if denoising else {}))
                        color[row:row + rows_here], depth[row:row + rows_here] = means.pop(None)
                        for which, values in zip(("albedo", "normal"), means.pop("denoising", ())):
                            denoising[which][row:row + rows_here] = values
                        for which, (variant_color, _) in means.items():
                            variant_colors[which][row:row + rows_here] = variant_color
                        self.update_progress((done + 1) / len(rows))
                for name, note in status.new_notes():
                    self.report({'WARNING'}, f"MIDA: {name}: {note}")
        except Exception as exc:   # never raise into the render loop
            _debug_traceback()
            self.report({'ERROR'}, f"MIDA render failed: {exc}")
        copy_started = time.perf_counter()
        times["draw_s"] = copy_started - started - times["snapshot_s"]
        # With a border, Blender's result covers only the border rect, addressed from (0, 0)
        result = self.begin_result(0, 0, w, h, layer=depsgraph.view_layer.name)
        result_passes = result.layers[0].passes
        result_passes["Combined"].rect.foreach_set(color.ravel())     # 300x faster than assigning the array
        depth_pass = result_passes.get("Depth")
        if depth_pass is not None:
            depth_pass.rect.foreach_set(depth.ravel())
        extra = render_passes.pass_values(wanted, variant_colors, denoising)
        for name, values in extra.items():
            target = result_passes.get(name)
            if target is not None:
                target.rect.foreach_set(np.ascontiguousarray(values).ravel())
        self.end_result(result)
        finished = time.perf_counter()
        times.update(result_s=finished - copy_started, render_s=finished - started)
        last_frame_times.clear()
        last_frame_times.update(times)
        for hook in CAPTURE_HOOKS:
            hook(color, depth[..., 0])
        for hook in PASS_HOOKS:
            hook(extra)
        _return_freed_memory()

    def _band_means(self, snaps, view, proj, full_size, band, samples, denoise_data=False):
        """{slot: (colour, depth)} arrays of a band for each snapshot of snaps ({slot: snapshot}; slot
        None the frame's own, with the only depth read): the mean of its jittered samples,
        accumulated on the GPU in the slot's own targets (FrameRenderer.accumulate), read back once
        each after all of them are drawn; with denoise_data also "denoising": the frame's mean
        (albedo, normal) arrays (engine/passes.py)."""
        renderer = final_renderer()
        frame_view = FrameView(view, proj, full_size, band, proj @ view)
        if samples <= 1 and not denoise_data:
            # one sample is its own mean: each slot's draw is read before the next slot draws over the
            # renderer's targets (copying it into the accumulation targets cost llvmpipe ~2 ms a band)
            arrays = {}
            for slot, snap in snaps.items():
                color_tex, depth_tex = renderer.draw(snap, frame_view, self._report_volume)[:2]
                arrays[slot] = (read_texture(color_tex, 4), read_texture(depth_tex, 1) if slot is None else None)
            return arrays
        means = {slot: renderer.accumulate(snap, frame_view, self._report_volume, samples, self.test_break,
                                           slot=("frame", slot), denoise_data=denoise_data and slot is None)[:2]
                 for slot, snap in snaps.items()}
        arrays = {slot: (read_texture(color_tex, 4), read_texture(depth_tex, 1) if slot is None else None)
                  for slot, (color_tex, depth_tex) in means.items()}
        if denoise_data:
            arrays["denoising"] = tuple(read_texture(tex, 4) for tex in
                                        renderer.denoising_means(("frame", None), band[2], band[3]))
        return arrays

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", 'COLOR')
        if renderlayer.use_pass_z:
            self.register_pass(scene, renderlayer, "Depth", 1, "Z", 'VALUE')
        for render_pass in render_passes.enabled(renderlayer):
            self.register_pass(scene, renderlayer, render_pass.name, render_pass.channels,
                               render_pass.chan_id, render_pass.kind)

    def _report_volume(self, name, message):
        if status.set_error(name, message):
            self.report({'WARNING'}, f"MIDA: {name}: {message}")

    # -- viewport ---------------------------------------------------------
    def view_update(self, context, depsgraph):
        self.accumulation.invalidate()      # any data change starts the refinement again
        self.tag_redraw()

    def view_draw(self, context, depsgraph):
        import gpu
        from gpu_extras.presets import draw_texture_2d
        try:
            region, rv3d = context.region, context.region_data
            size = (region.width, region.height)
            camera_view_proj = None
            scene = depsgraph.scene
            if rv3d.view_perspective == 'CAMERA' and scene.camera is not None:
                # the 2D envelope lives in the camera frame: only the camera view shows it
                full, _ = render_rect(scene.render)
                cam_view, cam_proj = snapshots.camera_matrices(depsgraph, scene.camera, *full)
                camera_view_proj = cam_proj @ cam_view
            view = FrameView(np.array(rv3d.view_matrix, dtype=np.float64),
                             np.array(rv3d.window_matrix, dtype=np.float64), size, (0, 0, *size),
                             camera_view_proj)
            # refine while nothing changes: one more jittered sample per redraw, averaged; a
            # finished mean is shown again without drawing
            target = scene.mida.viewport_samples if modes.takes_samples(
                _volume_styles(depsgraph), scene.mida.use_jitter) else 1
            key = (view.view.tobytes(), view.proj.tobytes(), size,
                   None if camera_view_proj is None else camera_view_proj.tobytes())
            changed = self.accumulation.is_new(key)
            sample = self.accumulation.next_sample(key, target)
            divisor = self.navigation.divisor(navigation_fps()) if changed else 1
            if sample is not None or self._shown is None or divisor > 1:
                view.sample = sample or 0
                snap = snapshots.take(depsgraph, context.space_data)
                if any(not vol.ranges_initialized for vol in snap.volumes):
                    _schedule_histogram_ranges()
                status.begin_frame()
                update_volume_limits()
                if divisor > 1:
                    # navigating: a reduced frame, drawn upscaled (linear filtering) and not
                    # accumulated; the redraw tagged below draws full resolution once the view rests
                    small = progressive.reduced_size(size, divisor)
                    view = FrameView(view.view, view.proj, small, (0, 0, *small), camera_view_proj)
                viewport = gpu.state.viewport_get()
                started = time.perf_counter()
                color_tex, depth_tex = self.frame_renderer.draw(snap, view, status.set_error)
                if divisor == 1:
                    # into the running mean on the GPU, as a final render's samples (sample 0 starts it)
                    self.frame_renderer.add_sample("viewport", color_tex, depth_tex, view.sample)
                    self.accumulation.add()
                    color_tex, _ = self.frame_renderer.mean_of("viewport", *size)
                wait_for_gpu(color_tex)       # an honest time: the GPU's work, not its queueing
                self.navigation.record(time.perf_counter() - started, divisor)
                gpu.state.viewport_set(*viewport)
                self._shown = color_tex
            color_tex = self._shown
            gpu.state.blend_set('ALPHA_PREMULT')
            # scene-linear colour: Blender 5's display-space shader is its plain image shader, and the
            # viewport applies the scene's view transform, look and exposure to what is drawn here
            self.bind_display_space_shader(depsgraph.scene)
            draw_texture_2d(color_tex, (0, 0), size[0], size[1])
            self.unbind_display_space_shader()
            gpu.state.blend_set('NONE')
            if divisor > 1 or self.accumulation.wants_more(target):
                self.tag_redraw()
        except Exception:
            _debug_traceback()


def _volume_styles(depsgraph):
    """The region styles of the depsgraph's volumes (their Blender properties)."""
    return [style for obj in depsgraph.objects if obj.type == 'VOLUME' and hasattr(obj.data, "mida")
            for style in (obj.data.mida.outside, obj.data.mida.inside)]


def release_blender_volume_trees():
    """Free Blender's own copies of the volume grids, in background renders (farms, `blender -b`).

    Opening a file evaluates the viewport depsgraph, which reads every grid of a visible Volume
    object to compute its bounds and keeps the trees in Blender's global memory cache (Preferences >
    System > Memory Cache Limit): about 1.08x the dense float32 size, beside the engine's own copy.
    `VolumeGrid.unload()`, removing the datablock or reading another file do not free them (Blender
    5.0.1); lowering the cache limit evicts them, and restoring it keeps the user's setting. The
    object keeps its bounds. Interactive sessions keep the trees: every edit of a volume's
    properties re-evaluates its geometry, which would read the file again."""
    prefs = bpy.context.preferences
    limit, dirty = prefs.system.memory_cache_limit, prefs.is_dirty
    prefs.system.memory_cache_limit = 0
    prefs.system.memory_cache_limit = limit
    prefs.is_dirty = dirty


_libc = []


def _return_freed_memory():
    """Hand the heap's freed pages back to the system after each final frame (glibc malloc_trim;
    1.4 ms at 640x360). Without it a long background animation's resident memory grew by about
    6 MiB every 100 frames at 640x360 with nothing leaked (bench/soak_animation.py): the frame's
    large buffers, freed on the render thread, stayed in glibc's arenas."""
    if not _libc:
        try:
            import ctypes
            _libc.append(ctypes.CDLL("libc.so.6").malloc_trim)
        except (OSError, AttributeError):     # not glibc (macOS, Windows, musl)
            _libc.append(None)
    if _libc[0] is not None:
        _libc[0](0)


def _debug_traceback():
    """The traceback of a caught engine failure, for developers (blender --debug): users get the
    one-line report, not a traceback above it."""
    if bpy.app.debug:
        traceback.print_exc()


def _apply_histogram_ranges():
    for volume in bpy.data.volumes:
        if not snapshots.ranges_chosen(volume) and volume.users:
            set_ranges_from_histogram(volume)
    return None     # run once


def _schedule_histogram_ranges():
    """Store the histogram ranges in the volumes once the viewport showed them.

    Drawing code may not write to datablocks, so a timer does it on the main loop.
    """
    if not bpy.app.timers.is_registered(_apply_histogram_ranges):
        bpy.app.timers.register(_apply_histogram_ranges, first_interval=0.0)


classes = (MIDA_RenderEngine,)


def _compatible_panels():
    # Blender's own panels that make sense with this engine (output, format, colour management ...)
    wanted = {"RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output",
              "RENDER_PT_color_management", "RENDER_PT_color_management_display_settings",
              "DATA_PT_context_volume", "DATA_PT_volume_file", "DATA_PT_volume_grids",
              "DATA_PT_camera", "DATA_PT_lens", "DATA_PT_camera_display", "WORLD_PT_context_world",
              "VIEWLAYER_PT_layer", "VIEWLAYER_PT_layer_passes", "RENDER_PT_format_presets",
              "RENDER_PT_film", "OBJECT_PT_context_object"}
    return [p for p in bpy.types.Panel.__subclasses__()
            if getattr(p, "COMPAT_ENGINES", None) is not None and p.__name__ in wanted]


def register():
    render_passes.register()
    for cls in classes:
        bpy.utils.register_class(cls)
    for panel in _compatible_panels():
        panel.COMPAT_ENGINES.add(MIDA_RenderEngine.bl_idname)


def release_gpu_resources():
    """Drop every cached GPU object (textures, baked fields, compiled shaders): Blender reports
    what is still allocated when it exits ("Not freed memory blocks"), and a disabled add-on
    should hold nothing. The caches refill lazily on the next frame."""
    from .. import gpu_shaders
    from . import envelope_gpu, frame, illumination, volume_cache
    frame.release_textures()
    illumination.release()
    for renderer in _final_renderer:
        renderer.release()      # its targets, running means and mesh layers now, not when collected
    _final_renderer.clear()
    envelope_gpu.release()
    volume_cache.clear()
    gpu_shaders.release()


def unregister():
    release_gpu_resources()
    for panel in _compatible_panels():
        panel.COMPAT_ENGINES.discard(MIDA_RenderEngine.bl_idname)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
    render_passes.unregister()
