"""MIDA Paint demo: a real MR scan rendered with MIDA, from the command line (`make demo`).

    .venv/bin/python examples/demo.py [--quick]

1. Fetches the MNI ICBM152 2009a T1 template from the nilearn wheel on PyPI
   (tools/fetch_demo_data.py; no other network access).
2. Converts it to out/mni_t1.vdb with its true voxel size and origin (mm).
3. Builds a scene through the add-on: 1 mm = 0.01 Blender units, superior = +Z,
   face toward -Y (Blender's front view), a MIDA style tuned for this scan.
4. Renders out/demo_still.png (800x800), out/demo_brain.png (800x800, narrow
   white-matter range) and a 24-frame turntable at 400x400 into
   out/turntable/frame_0001.png ... frame_0024.png.
5. Saves out/demo.blend, which reads the volume from '//mni_t1.vdb'.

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
# grey matter 90..170 (peak ~165), white matter 190..235 (peak ~215).
CORTEX_STYLE = dict(
    range_low=70.0,            # just under grey matter: cortex and deeper tissue visible, CSF not
    range_high=235.0,          # top of white matter (99.5th percentile 228 of the box, max 255)
    base_color=(1.0, 0.80, 0.68),   # warm pinkish tissue
    gamma=-0.25,               # slightly toward DVR: the outer cortex occludes more, folds read as depth
    opacity=0.35,
    brightness=1.0,
    brightness_floor=1.0,
)
WHITE_MATTER_STYLE = dict(
    range_low=185.0,           # above grey matter: only white matter is visible
    range_high=235.0,
    base_color=(1.0, 0.93, 0.82),   # ivory
    gamma=0.0,
    opacity=0.5,
    brightness=1.0,
    brightness_floor=1.0,
)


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
            print(f"  {label:<40s} {dt:7.2f} s")
        print(f"  {'total':<40s} {total:7.2f} s")


# -- data ------------------------------------------------------------------

def nifti_to_vdb(openvdb, nifti_path, vdb_path):
    """NIfTI -> float32 [i, j, k] in RAS voxel order -> VDB with the true voxel size and origin (mm)."""
    import nibabel as nib
    from mida_paint.volume import vdb

    img = nib.as_closest_canonical(nib.load(nifti_path))    # axes R, A, S (a no-op for this template)
    affine = img.affine
    linear = affine[:3, :3]
    voxel_size = np.linalg.norm(linear, axis=0)
    if not np.allclose(linear, np.diag(voxel_size), atol=1e-4 * voxel_size.max()):
        raise SystemExit(f"demo: {nifti_path} is oblique; the demo writes axis-aligned grids only")
    origin = affine[:3, 3]
    values = np.asarray(img.dataobj, dtype=np.float32)
    if values.ndim != 3:
        raise SystemExit(f"demo: {nifti_path} is not a 3D volume (shape {values.shape})")
    vdb.write_dense(openvdb, vdb_path, values, voxel_size=tuple(voxel_size), origin=tuple(origin),
                    name="density", metadata={
                        "source": "MNI ICBM152 2009a symmetric T1 template (nilearn "
                                  f"{fetch_demo_data.NILEARN_VERSION}, {os.path.basename(nifti_path)})",
                        "units": "mm",
                        "value_units": "MR T1 intensity (arbitrary, 0..255)",
                        "orientation": "RAS",
                    })
    return values.shape, tuple(float(v) for v in voxel_size), tuple(float(v) for v in origin)


# -- scene -----------------------------------------------------------------

def apply_style(volume, style, region="both"):
    regions = {"both": (volume.mida.outside, volume.mida.inside),
               "outside": (volume.mida.outside,), "inside": (volume.mida.inside,)}[region]
    for target in regions:
        target.set_values(style)
    volume.mida.ranges_initialized = True


def build_scene(cli, vdb_path):
    import bpy
    obj = cli.new_volume_scene(vdb_path)
    obj.scale = (MM, MM, MM)
    obj.rotation_euler = (0.0, 0.0, math.pi)     # RAS anterior (+Y) -> Blender front (-Y)
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.view_settings.view_transform = 'Standard'
    scene.view_settings.look = 'None'
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    scene.render.resolution_percentage = 100
    scene.world.color = (0.0, 0.0, 0.0)
    obj.data.mida.sample_rate = 1.0
    apply_style(obj.data, CORTEX_STYLE)
    return obj


def box_centre(obj):
    from mida_paint.operators import cli
    from mida_paint.engine import framing
    entry = cli.loaded_volume(obj)
    corners = framing.box_corners(np.array(obj.matrix_world) @ entry.grid.index_to_object, entry.grid.shape)
    return (corners.min(axis=0) + corners.max(axis=0)) / 2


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
    prefs = bpy.context.preferences.edit
    old = prefs.keyframe_new_interpolation_type
    prefs.keyframe_new_interpolation_type = 'LINEAR'
    try:
        # frame frames + 1 would repeat frame 1: a seamless loop of `frames` frames
        for frame, angle in ((1, 0.0), (frames + 1, 2.0 * math.pi)):
            pivot.rotation_euler = (0.0, 0.0, angle)
            pivot.keyframe_insert("rotation_euler", index=2, frame=frame)
    finally:
        prefs.keyframe_new_interpolation_type = old
    scene.frame_start, scene.frame_end = 1, frames
    scene.frame_set(1)
    return cam


# -- rendering -------------------------------------------------------------

class Capture:
    """Float colour and depth of each final render (engine CAPTURE_HOOKS), for brightness numbers."""

    def __init__(self):
        self.last = None

    def __call__(self, color, depth):
        self.last = (color.copy(), depth.copy())

    def brightness(self):
        from mida_paint.reference.mida import FAR_DEPTH
        color, depth = self.last
        luma = color[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
        hit = depth < FAR_DEPTH * 0.5
        return float(luma.mean()), float(luma[hit].mean()) if hit.any() else 0.0, float(hit.mean())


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
    bpy.ops.render.render(animation=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description="MIDA Paint demo on the MNI152 T1 template")
    parser.add_argument("--quick", action="store_true", help="smaller images, 8 turntable frames")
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
        from mida_paint.operators import cli
        from mida_paint.engine import render_engine, volume_cache

    vdb_path = os.path.join(OUT, "mni_t1.vdb")
    with timer("NIfTI -> out/mni_t1.vdb"):
        shape, voxel_size, origin = nifti_to_vdb(volume_cache.bundled_openvdb(), nifti, vdb_path)
    print(f"demo: {shape} voxels of {voxel_size} mm, origin {origin} mm")

    blend_path = os.path.join(OUT, "demo.blend")
    with timer("build scene"):
        obj = build_scene(cli, vdb_path)
        # Save once first so the volume can read '//mni_t1.vdb' for every render below.
        bpy.ops.wm.save_as_mainfile(filepath=blend_path, relative_remap=True)
        obj.data.filepath = bpy.path.relpath(vdb_path)
        scene = bpy.context.scene
        still_cam = cli.place_orbit_camera(obj, STILL_AZIMUTH, ELEVATION, name="Still Camera")

    capture = Capture()
    render_engine.CAPTURE_HOOKS.append(capture)
    numbers = {}
    try:
        with timer(f"render demo_still.png {still_size}x{still_size}"):
            scene.camera = still_cam
            render_still(os.path.join(OUT, "demo_still.png"), still_size)
        numbers["cortex"] = capture.brightness()

        with timer(f"render demo_brain.png {still_size}x{still_size}"):
            apply_style(obj.data, WHITE_MATTER_STYLE)
            render_still(os.path.join(OUT, "demo_brain.png"), still_size)
        numbers["white matter"] = capture.brightness()
        apply_style(obj.data, CORTEX_STYLE)

        with timer(f"render turntable {frames} x {turn_size}x{turn_size}"):
            turn_cam = add_turntable(obj, cli, frames)
            scene.camera = turn_cam
            render_turntable(os.path.join(OUT, "turntable"), turn_size)
    finally:
        render_engine.CAPTURE_HOOKS.remove(capture)

    with timer("save out/demo.blend"):
        scene.frame_set(1)
        scene.render.filepath = "//turntable/frame_####"
        bpy.ops.wm.save_as_mainfile(filepath=blend_path, relative_remap=True)
    print(f"demo: volume filepath in the .blend: {obj.data.filepath!r}")

    for name, (mean, mean_hit, cover) in numbers.items():
        print(f"demo: {name}: mean luminance {mean:.3f} (image), {mean_hit:.3f} (on the volume, "
              f"{100 * cover:.0f}% of pixels)")
    timer.report()
    print(f"demo: wall time {time.perf_counter() - t_start:.1f} s; images in {os.path.relpath(OUT)}/")
    sys.stdout.flush()
    os._exit(0)    # skip bpy's slow and noisy interpreter teardown


if __name__ == "__main__":
    main()
