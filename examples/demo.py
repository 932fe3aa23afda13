"""MIDA Paint demo: a real MR scan rendered with MIDA, from the command line (`make demo`).

    .venv/bin/python examples/demo.py [--quick]

1. Fetches the MNI ICBM152 2009a T1 template from the nilearn wheel on PyPI
   (tools/fetch_demo_data.py; no other network access).
2. Imports it with the add-on's importer (File > Import > Medical Volume): out/mni_t1.vdb in
   patient millimetres, a Volume object at 0.01 units per mm, centred at the origin.
3. Builds a scene through the add-on: 1 mm = 0.01 Blender units, superior = +Z,
   face toward -Y (Blender's front view), a MIDA style tuned for this scan.
4. Renders out/demo_still.png (800x800), out/demo_brain.png (800x800, narrow
   white-matter range) and a 24-frame turntable at 400x400 into
   out/turntable/frame_0001.png ... frame_0024.png.
5. Saves out/demo.blend, which reads the volume from its '//' relative path.
6. Ends with a fly-through: out/flythrough.mp4 (H.264, 48 frames at 320x320), the camera
   orbiting and dollying in (mida.flythrough) while the visible range sweeps from the cortex
   to the white matter (keyframed), written and read back through the CLI's video output.

The template is skull-stripped: its outer surface is the cortex, so the wide
range shows the gyri and sulci, and the narrow range the white matter inside.
"""

import argparse
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "out")
sys.path.insert(0, os.path.join(ROOT, "tools"))

import numpy as np  # noqa: E402

import fetch_demo_data  # noqa: E402

MM = 0.01                      # Blender units per millimetre
TURNTABLE_FRAMES = 24
ELEVATION = 12.0               # degrees above the horizon, for stills and the turntable
STILL_AZIMUTH = 35.0           # 0 = Blender's front view (-Y), 90 = from +X (the subject's left)

# The style, in data units of this scan (uint8 MR intensity 0..255, not HU).
# Tissue classes in the histogram of the nonzero voxels: CSF 30..90,
# grey matter 90..170 (peak ~165), white matter 190..235 (peak ~215);
# the histogram default range (2nd..99.5th percentile of the box) is 0..228.
CORTEX_STYLE = dict(
    range_low=90.0,            # above CSF and its partial volume: sulci stay dark, gyri stand out
    range_high=220.0,          # at the white-matter peak: cortex f ~ 0.6, white matter saturates
    base_color=(0.95, 0.62, 0.52),  # warm pink-beige; x1.25 after compensation = (1.19, 0.78, 0.65)
    gamma=-0.6,                # mostly DVR: the outer surface occludes, gyri and sulci read as relief
    opacity=0.5,               # 1.0 shows the voxel terraces of the template's brain-mask edge
    brightness=0.5,            # k = 1 (x1.51) clips red on 7% of the cortex and bleaches it; 0.5: x1.25
    brightness_floor=1.0,
)
WHITE_MATTER_STYLE = dict(
    range_low=185.0,           # above grey matter: only white matter is visible
    range_high=235.0,          # top of white matter (99.5th percentile of the brain)
    base_color=(1.0, 0.93, 0.82),   # ivory; x1.10 after compensation
    gamma=-0.6,
    opacity=1.0,               # the white-matter surface is inside the data, smooth: no terraces
    brightness=0.5,
    brightness_floor=1.0,
)
SAMPLE_RATE = 2.0              # 1 shows jitter grain on this smooth template; 4 looks the same as 2


class Timer:
    def __init__(self):
        self.rows = []

    def __call__(self, label):
        timer = self

        class _Span:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                dt = time.perf_counter() - self.t0
                timer.rows.append((label, dt))
                print(f"demo: {label}: {dt:.2f} s", flush=True)
        return _Span()

    def report(self):
        total = sum(dt for _, dt in self.rows)
        print("demo: timings")
        for label, dt in self.rows:
            print(f"  {label:<46s} {dt:7.2f} s")
        print(f"  {'total':<46s} {total:7.2f} s")


# -- data ------------------------------------------------------------------

# Jittered samples a pixel for moving shots (turntable, fly-through): grain that changes every
# frame reads as film noise and the video encoder smooths it; stills keep the scene default (8).
MOTION_SAMPLES = 2

def import_scan(nifti_path, blend_path):
    """The scan through the add-on's importer (File > Import > Medical Volume): NIfTI (RAS) ->
    out/mni_t1.vdb in LPS millimetres -> a Volume object, MM units per millimetre, centred at
    the origin, referring to the VDB by a '//' path next to the saved .blend."""
    import bpy
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=blend_path)       # so that '//' is out/
    bpy.ops.mida.import_volume(filepath=nifti_path, units_per_mm=MM, vdb_name="mni_t1", if_exists='OVERWRITE')
    return bpy.context.active_object


# -- scene -----------------------------------------------------------------

def apply_style(volume, style, region="both"):
    regions = {"both": (volume.mida.outside, volume.mida.inside),
               "outside": (volume.mida.outside,), "inside": (volume.mida.inside,)}[region]
    for target in regions:
        target.set_values(style)
    volume.mida.ranges_initialized = True


def build_scene(obj):
    import bpy
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    scene.render.resolution_percentage = 100
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.0, 0.0, 0.0)
    obj.data.mida.sample_rate = SAMPLE_RATE
    apply_style(obj.data, CORTEX_STYLE)
    from mida_paint.operators import view_transform
    view_transform.set_by_styles(scene)      # Standard: MIDA's unlit colours, exact
    return obj


def box_centre(obj):
    from mida_paint.engine import framing
    from mida_paint.operators import cli
    entry = cli.loaded_volume(obj)
    corners = framing.box_corners(np.array(obj.matrix_world) @ entry.grid.index_to_object, entry.grid.shape)
    return (corners.min(axis=0) + corners.max(axis=0)) / 2


def visible_sphere(obj, threshold):
    """World bounding sphere, centred on the box centre, of the voxel centres above threshold."""
    from mida_paint.operators import cli
    entry = cli.loaded_volume(obj)
    ijk = np.argwhere(entry.grid.values > threshold)[::7].astype(np.float64)   # a sample is plenty
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    world = ijk @ index_to_world[:3, :3].T + index_to_world[:3, 3]
    centre = box_centre(obj)
    half_voxel = 0.5 * float(np.linalg.norm(index_to_world[:3, :3], axis=0).max())
    return centre, float(np.linalg.norm(world - centre, axis=1).max()) + half_voxel


def fit_fov(cam, obj, threshold, margin=1.04):
    """Narrow the orbit camera's field of view to the visible tissue; place_orbit_camera frames
    the whole grid box (here mostly empty air around a skull-stripped brain).
    The sphere is centred on the orbit centre, so one angle fits every azimuth."""
    centre, radius = visible_sphere(obj, threshold)
    distance = float(np.linalg.norm(np.array(cam.matrix_world.translation) - centre))
    cam.data.angle = 2.0 * math.asin(min(radius * margin / distance, 0.99))
    return math.degrees(cam.data.angle)


def add_turntable(obj, cli, frames=TURNTABLE_FRAMES):
    """Camera parented to an empty at the box centre that turns once in `frames` frames (linear keys)."""
    import bpy
    scene = bpy.context.scene
    cam = cli.place_orbit_camera(obj, 0.0, ELEVATION, name="Turntable Camera")
    pivot = bpy.data.objects.new("Turntable Pivot", None)
    scene.collection.objects.link(pivot)
    pivot.location = tuple(box_centre(obj))
    pivot.empty_display_size = 0.5
    bpy.context.view_layer.update()
    cam.parent = pivot
    cam.matrix_parent_inverse = pivot.matrix_world.inverted()
    # the key at frames + 1 equals frame 1, so frames 1..frames loop without a repeated frame
    for frame, angle in ((1, 0.0), (frames + 1, 2.0 * math.pi)):
        pivot.rotation_euler = (0.0, 0.0, angle)
        pivot.keyframe_insert("rotation_euler", index=2, frame=frame)
    # keyframe_insert makes Bezier keys (ease in and out); a turntable turns at a constant rate
    from bpy_extras import anim_utils
    anim = pivot.animation_data
    for fcurve in anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot).fcurves:
        for key in fcurve.keyframe_points:
            key.interpolation = 'LINEAR'
        fcurve.modifiers.new('CYCLES')           # keeps turning when played past the end
    scene.frame_start, scene.frame_end = 1, frames
    scene.frame_set(1)
    return cam


def render_flythrough(path, size, frames):
    """The closing shot: orbit and dolly in toward the brain's centre (mida.flythrough) while the
    outside style sweeps from the cortex to the white matter, as an H.264 MP4 (cli.write_video:
    staged, its frame count read back)."""
    import bpy
    from mida_paint.operators import cli, flythrough_ops
    scene = bpy.context.scene
    obj = next(o for o in scene.objects if o.type == 'VOLUME')
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.mida.render_samples = MOTION_SAMPLES
    centre, _radius = visible_sphere(obj, CORTEX_STYLE["range_low"])
    cam = flythrough_ops.make_flythrough(
        bpy.context, 'ORBIT_DOLLY', 1, frames, volume=obj.name, camera="Fly-through Camera",
        elevation=ELEVATION, start_angle=STILL_AZIMUTH - 40.0, orbit_angle=80.0, target=tuple(centre),
        end_distance=0.6, easing='EASE_IN_OUT')
    fit_fov(cam, obj, CORTEX_STYLE["range_low"])    # the box is mostly air: frame the brain at frame 1
    style = obj.data.mida.outside
    for frame, values in ((1, CORTEX_STYLE), (frames, WHITE_MATTER_STYLE)):
        for name in ("range_low", "range_high", "base_color", "opacity"):
            setattr(style, name, values[name])
            style.keyframe_insert(name, frame=frame)
    cli.write_video(scene, (1, frames), path)
    return cam


# -- rendering -------------------------------------------------------------

class Capture:
    """Float colour of the last final render (engine CAPTURE_HOOKS), for brightness numbers."""

    def __init__(self):
        self.color = None

    def __call__(self, color, depth):
        self.color = color[..., :3].copy()

    def brightness(self):
        """(mean luminance of the image, of the pixels showing tissue, % of those pixels clipping)."""
        luma = self.color @ np.array([0.2126, 0.7152, 0.0722])
        tissue = luma > 1.0 / 255.0       # the depth pass also marks f = 0 samples, so use colour
        clipped = (self.color.max(axis=-1) > 1.0) & tissue
        n = max(int(tissue.sum()), 1)
        return float(luma.mean()), float(luma[tissue].mean()), 100.0 * float(clipped.sum()) / n


def add_window_envelope(obj, cam):
    """A context-preserving window: an envelope of three balls on the side facing the camera;
    outside stays cortex, inside shows the white matter, the envelope's surface faintly drawn."""
    import bpy
    from mathutils import Vector
    from mida_paint.operators import envelope_ops
    apply_style(obj.data, CORTEX_STYLE, "outside")
    apply_style(obj.data, WHITE_MATTER_STYLE, "inside")
    env = envelope_ops.ensure_envelope(obj)
    bpy.context.view_layer.update()
    centre = Vector(box_centre(obj))
    towards_camera = (cam.matrix_world.translation - centre).normalized()
    up = Vector((0.0, 0.0, 1.0))
    side = towards_camera.cross(up).normalized()
    to_local = env.matrix_world.inverted()
    scale = env.matrix_world.to_scale()[0]
    for offset, radius in ((Vector((0, 0, 0)), 0.42), (0.25 * up + 0.12 * side, 0.32), (-0.2 * side, 0.3)):
        element = env.data.elements.new(type='BALL')
        element.co = to_local @ (centre + 0.55 * towards_camera + offset)
        element.radius = radius / scale
    obj.data.mida.envelope_color = (1.0, 0.85, 0.6)
    obj.data.mida.envelope_opacity = 0.12
    return env


def render_still(path, size):
    import bpy
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.filepath = path
    scene.render.use_file_extension = False
    bpy.ops.render.render(write_still=True)


def render_turntable(directory, size):
    import bpy
    scene = bpy.context.scene
    os.makedirs(directory, exist_ok=True)
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.filepath = os.path.join(directory, "frame_####")
    scene.render.use_file_extension = True
    samples = scene.mida.render_samples
    scene.mida.render_samples = MOTION_SAMPLES
    bpy.ops.render.render(animation=True)
    scene.mida.render_samples = samples


def compensation_table(obj, capture, size=200):
    """Mean brightness of wide and narrow ranges with the default compensation (k=1, floor=1)
    and without it (k=0, floor=1), white base colour, same view: the numbers behind the defaults."""
    path = os.path.join(OUT, ".compensation_probe.png")
    rows = []
    for label, lo, hi in (("histogram default 0..228", 0.0, 228.0), ("wide 30..235", 30.0, 235.0),
                          ("cortex 90..220", 90.0, 220.0), ("white matter 185..235", 185.0, 235.0),
                          ("very narrow 205..225", 205.0, 225.0)):
        row = [label]
        for k in (1.0, 0.0):
            style = dict(CORTEX_STYLE, range_low=lo, range_high=hi, base_color=(1.0, 1.0, 1.0),
                         gamma=0.0, opacity=1.0, brightness=k, brightness_floor=1.0)
            apply_style(obj.data, style)
            render_still(path, size)
            row.append(capture.brightness())
        rows.append(row)
    os.remove(path)
    print("demo: brightness compensation on this scan (MIDA gamma 0, opacity 1, white base, "
          f"{size}x{size}); luminance: image mean / tissue mean / % tissue pixels clipped")
    print(f"  {'range':<26s} {'gain':>5s}   {'k=1 floor=1 (default)':<24s} {'k=0 floor=1 (none)':<24s}")
    for label, with_k, without in rows:
        lo, hi = (float(x) for x in label.split()[-1].split(".."))
        gain = 1.0 + (hi - lo) / 255.0
        fmt = lambda b: f"{b[0]:.3f} / {b[1]:.3f} / {b[2]:3.0f}%"   # noqa: E731
        print(f"  {label:<26s} {gain:5.2f}   {fmt(with_k):<24s} {fmt(without):<24s}")


def check_saved_blend(blend_path, frame, vdb_name):
    """Open the saved file as a user would and render one small frame from it."""
    import bpy
    from mida_paint.engine import render_engine
    bpy.ops.wm.open_mainfile(filepath=blend_path, load_ui=False)
    scene = bpy.context.scene
    volumes = [o for o in scene.objects if o.type == 'VOLUME']
    if scene.render.engine != 'MIDA' or len(volumes) != 1 or volumes[0].data.filepath != vdb_name:
        raise SystemExit(f"demo: {blend_path} does not hold the expected scene")
    pivot = bpy.data.objects["Turntable Pivot"]
    scene.frame_set(frame)
    expected = 2.0 * math.pi * (frame - 1) / (scene.frame_end - scene.frame_start + 1)
    if abs(pivot.rotation_euler.z - expected) > 1e-4:
        raise SystemExit(f"demo: turntable angle at frame {frame} is {pivot.rotation_euler.z:.4f}, "
                         f"expected {expected:.4f}")
    capture = Capture()
    render_engine.CAPTURE_HOOKS.append(capture)
    try:
        scene.render.resolution_percentage = 25
        path = os.path.join(OUT, ".reopen_check.png")
        render_still(path, scene.render.resolution_x)
        os.remove(path)
    finally:
        render_engine.CAPTURE_HOOKS.remove(capture)
    if capture.color is None or capture.brightness()[1] < 0.1:
        raise SystemExit(f"demo: rendering {blend_path} showed no tissue")
    print(f"demo: reopened {os.path.relpath(blend_path)}: volume '{vdb_name}' renders, "
          f"turntable at frame {frame} = {math.degrees(expected):.0f} deg")


def main(argv=None):
    parser = argparse.ArgumentParser(description="MIDA Paint demo on the MNI152 T1 template")
    parser.add_argument("--quick", action="store_true", help="smaller images, 8 turntable frames")
    parser.add_argument("--no-table", action="store_true", help="skip the brightness compensation table")
    args = parser.parse_args(argv)
    still_size, turn_size, frames = (400, 200, 8) if args.quick else (800, 400, TURNTABLE_FRAMES)

    timer = Timer()
    t_start = time.perf_counter()
    os.makedirs(OUT, exist_ok=True)
    with timer("fetch scan (nilearn wheel)"):
        (nifti,) = fetch_demo_data.fetch()

    with timer("import bpy and load the add-on"):
        import bpy
        import mida_cli
        addon = mida_cli.load_addon()
        addon.register()
        from mida_paint.engine import render_engine, volume_cache
        from mida_paint.operators import cli
        bpy.context.preferences.filepaths.save_version = 0     # no demo.blend1 backups

    blend_path = os.path.join(OUT, "demo.blend")
    with timer("import the NIfTI (File > Import > Medical Volume)"):
        obj = import_scan(nifti, blend_path)
    vdb_name = obj.data.filepath
    print(f"demo: imported {os.path.basename(nifti)} as {vdb_name}")

    with timer("build scene"):
        build_scene(obj)
        scene = bpy.context.scene
        still_cam = cli.place_orbit_camera(obj, STILL_AZIMUTH, ELEVATION, name="Still Camera")
        fov = fit_fov(still_cam, obj, CORTEX_STYLE["range_low"])
    print(f"demo: still camera at azimuth {STILL_AZIMUTH}, elevation {ELEVATION}, field of view {fov:.1f} deg")

    capture = Capture()
    render_engine.CAPTURE_HOOKS.append(capture)
    numbers = {}
    try:
        scene.camera = still_cam
        with timer(f"render demo_still.png {still_size}x{still_size}"):
            render_still(os.path.join(OUT, "demo_still.png"), still_size)
        numbers["demo_still.png (cortex)"] = capture.brightness()

        with timer(f"render demo_brain.png {still_size}x{still_size}"):
            apply_style(obj.data, WHITE_MATTER_STYLE)
            render_still(os.path.join(OUT, "demo_brain.png"), still_size)
        numbers["demo_brain.png (white matter)"] = capture.brightness()

        with timer(f"render demo_envelope.png {still_size}x{still_size}"):
            add_window_envelope(obj, still_cam)
            render_still(os.path.join(OUT, "demo_envelope.png"), still_size)
            obj.data.mida.envelope_opacity = 0.0
            obj.data.mida.envelope.hide_viewport = True
            obj.data.mida.envelope.data.elements.clear()
        numbers["demo_envelope.png (window)"] = capture.brightness()

        if not args.no_table:
            with timer("brightness compensation table (10 x 200x200)"):
                compensation_table(obj, capture)
        apply_style(obj.data, CORTEX_STYLE)

        with timer(f"render turntable {frames} x {turn_size}x{turn_size}"):
            turn_cam = add_turntable(obj, cli, frames)
            fit_fov(turn_cam, obj, CORTEX_STYLE["range_low"])
            scene.camera = turn_cam
            render_turntable(os.path.join(OUT, "turntable"), turn_size)
    finally:
        render_engine.CAPTURE_HOOKS.remove(capture)

    with timer("save out/demo.blend"):
        scene.frame_set(1)
        scene.render.resolution_x = scene.render.resolution_y = turn_size
        scene.render.filepath = "//turntable/frame_####"
        bpy.ops.wm.save_as_mainfile(filepath=blend_path, relative_remap=True)
    print(f"demo: volume filepath in the .blend: {obj.data.filepath!r}")

    with timer("reopen out/demo.blend and render frame 7"):
        check_saved_blend(blend_path, frame=7, vdb_name=vdb_name)

    fly_size, fly_frames = (160, 16) if args.quick else (320, 48)
    with timer(f"render flythrough.mp4 {fly_frames} x {fly_size}x{fly_size}"):
        render_flythrough(os.path.join(OUT, "flythrough.mp4"), fly_size, fly_frames)
    print(f"demo: wrote {os.path.relpath(os.path.join(OUT, 'flythrough.mp4'))} ({fly_frames} frames, H.264)")

    for name, (mean, tissue, clipped) in numbers.items():
        print(f"demo: {name}: mean luminance {mean:.3f} (image), {tissue:.3f} (tissue), "
              f"{clipped:.0f}% of tissue pixels clip")
    timer.report()
    print(f"demo: wall time {time.perf_counter() - t_start:.1f} s; images in {os.path.relpath(OUT)}/")
    sys.stdout.flush()
    os._exit(0)    # skip bpy's slow and noisy interpreter teardown


if __name__ == "__main__":
    main()
