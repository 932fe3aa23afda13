"""Stills for the eye (issue 19.8): one scan, one camera, one sun and World, seven renderers side by side.

    .venv/bin/python bench/look_stills.py [--scan mr|ct|both] [--size 256] [--samples 64]
        [--cycles-samples 16] [--presets] [--out out/look]

Panels: (a) MIDA shaded DVR lit by the sun, (b) + shadows, (c) + ambient occlusion, (d) the cinematic
mode raw, (e) the same denoised (mida.setup_composite(denoise=True, meshes=False)), (f) VTK's GPU
mapper with volumetric shadows (SetVolumetricScatteringBlending 1, SetGlobalIlluminationReach 0.5,
the same sun as its only light), (g) Cycles' Principled Volume (BioxelNodes' approach, as
bench/bench_cinematic.py builds it). Every panel uses the same ramp over the same range and the same
extinction (DVR absorption = cinematic density = Cycles density per Blender unit); Blender's panels
are saved through the AgX view (what the tone rule, modes/tone.py, picks for scene lights), VTK's as
it draws them (no tone mapping).

Scans: 'mr' the demo scan (tools/fetch_demo_data.py, the MNI T1 template, imported as examples/demo.py
does), 'ct' bench/real_ct.py's chest CT (pyradiomics' lung2 from PyPI), halved in-plane to 256 x 256
x 61, in HU. --presets also renders each CT preset (presets/windows/CT *.py) on that CT under its
headlight, without and with ambient occlusion, and under the sun with shadows.
Writes docs/images/look_<scan>.png (and look_ct_presets.png) and the single panels to --out.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)
sys.path.insert(0, os.path.join(ROOT, "examples"))
sys.path.insert(0, os.path.join(ROOT, "tools"))

IMAGES = os.path.join(ROOT, "docs", "images")
# Blender units per millimetre: the MR as the demo imports it; the CT at the importer's default
# (volume/orientation.py DEFAULT_UNITS_PER_MM), the scale the CT presets' absorptions are set for
MM_CT = 0.001
WORLD = (0.05, 0.05, 0.06)
SUN_ENERGY, SUN_ANGLE = 3.0, math.radians(2.0)
BACKGROUND = (0.227, 0.231, 0.251)    # WORLD through the AgX view, measured on a MIDA panel's corner
SUN_ROTATION = (math.radians(40.0), 0.0, math.radians(-30.0))      # bench_cinematic's sun
SHADING = dict(ambient=0.25, diffuse=0.75, specular=0.25, shininess=24.0)
SHADOW_STRENGTH, AO_STRENGTH = 1.0, 1.0

# per scan: range, ramp (position, r, g, b, alpha), extinction per unit, AO radius (units), camera
SCANS = {
    "mr": dict(range=(90.0, 255.0), extinction=200.0, ao_radius=0.08, azimuth=35.0, elevation=12.0,
               ramp=((0.0, 0.95, 0.62, 0.52, 0.0), (0.45, 0.95, 0.70, 0.60, 0.35), (1.0, 1.0, 0.93, 0.85, 1.0))),
    # CT Bone's window and ramp (presets/windows/CT Bone.py), in HU
    "ct": dict(range=(250.0, 2000.0), extinction=3000.0, ao_radius=0.012, azimuth=20.0, elevation=25.0,
               ramp=((0.0, 0.9, 0.8, 0.65, 0.0), (0.06, 0.9, 0.8, 0.65, 0.0), (0.2, 0.95, 0.88, 0.75, 0.6),
                     (1.0, 1.0, 0.98, 0.94, 1.0))),
}
PANELS = (("shaded", "a  MIDA shaded (sun)"), ("shadows", "b  + shadows"), ("ao", "c  + ambient occlusion (and shadows)"),
          ("cinematic", "d  cinematic raw"), ("denoised", "e  cinematic denoised"),
          ("vtk", "f  VTK volumetric shadows"), ("cycles", "g  Cycles Principled Volume"))
PRESET_PANELS = (("plain", "headlight"), ("ao", "headlight + AO 1.0"), ("sun", "sun + shadows"),
                 ("sunao", "sun + shadows + AO"))
CT_PRESETS = ("CT Skin", "CT Bone", "CT Soft Tissue", "CT Vessels (Contrast)", "CT Lung")


# -- scenes ------------------------------------------------------------------------------------

def load_mr():
    import demo
    import fetch_demo_data
    nifti = fetch_demo_data.fetch()[0]
    return demo.import_scan(nifti, os.path.join(OUT, "look_mr.blend"))


def load_ct(folder):
    import bpy
    import real_ct
    from mida_paint.engine import volume_cache
    from mida_paint.volume import vdb
    values, spacing = real_ct.fetch()
    # halve in-plane (mean of 2 x 2): 256 x 256 x 61, enough for 256-pixel stills
    nx, ny, nz = values.shape
    hu = values.astype(np.float32).reshape(nx // 2, 2, ny // 2, 2, nz).mean(axis=(1, 3)) - 1024.0
    voxel = (spacing[0] * 2 * MM_CT, spacing[1] * 2 * MM_CT, spacing[2] * MM_CT)
    bpy.ops.wm.read_homefile(use_empty=True)
    path = os.path.join(folder, "look_ct.vdb")
    vdb.write_dense(volume_cache.bundled_openvdb(), path, np.ascontiguousarray(hu), voxel,
                    background=float(hu.min()) - 1.0)
    volume = bpy.data.volumes.new("CT")
    volume.filepath = path
    volume.mida.grid_name = vdb.grid_names(volume_cache.bundled_openvdb(), path)[0][0]    # Cycles' attribute
    obj = bpy.data.objects.new("CT", volume)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = tuple(-0.5 * s * v for s, v in zip(hu.shape, voxel))
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()            # matrix_world from the location
    return obj


def build_scene(obj, spec, size):
    import bpy
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.world = bpy.data.worlds.new("World")
    scene.world.color = WORLD
    background = next(n for n in scene.world.node_tree.nodes if n.bl_idname == 'ShaderNodeBackground')
    background.inputs['Color'].default_value = (*WORLD, 1.0)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy, sun.data.angle = SUN_ENERGY, SUN_ANGLE
    sun.rotation_euler = SUN_ROTATION
    scene.collection.objects.link(sun)
    obj.data.mida.sample_rate = 2.0
    obj.data.mida.ranges_initialized = True
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    place_camera(scene, obj, spec)
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    scene.render.use_file_extension = False
    scene.view_settings.view_transform = 'AgX'
    scene.view_settings.look = 'None'
    scene.mida.use_jitter = True
    bpy.context.view_layer.update()
    return scene, sun


def place_camera(scene, obj, spec, fov=math.radians(30.0), margin=1.05):
    """On an orbit (azimuth 0 = Blender's front view, -Y) around the voxels in the range, their
    bounding sphere filling the frame."""
    import bpy
    from mathutils import Matrix
    from mida_paint.operators import cli
    entry = cli.loaded_volume(obj)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    lo, hi = spec["range"]
    values = entry.grid.values
    ijk = np.argwhere((values >= lo) & (values <= hi))[::5].astype(np.float64)
    world = ijk @ index_to_world[:3, :3].T + index_to_world[:3, 3]
    centre = 0.5 * (world.min(axis=0) + world.max(axis=0))
    radius = float(np.linalg.norm(world - centre, axis=1).max())
    distance = radius * margin / math.sin(fov / 2)
    az, el = math.radians(spec["azimuth"]), math.radians(spec["elevation"])
    back = np.array((math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)))
    eye = centre + distance * back
    right = np.cross(-back, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, -back)
    cam = bpy.data.objects.new("Look Camera", bpy.data.cameras.new("Look Camera"))
    scene.collection.objects.link(cam)
    cam.data.lens_unit, cam.data.sensor_fit, cam.data.angle = 'FOV', 'AUTO', fov
    cam.data.clip_start, cam.data.clip_end = max(distance - 2 * radius, 0.01), distance + 2 * radius
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, up, back, eye
    cam.matrix_world = Matrix(matrix.tolist())
    scene.camera = cam


def each_style(obj):
    return (obj.data.mida.outside, obj.data.mida.inside)


def set_shaded(obj, spec, shadows=0.0, ao=0.0):
    for style in each_style(obj):
        style.mode = "dvr"
        style.range_low, style.range_high = spec["range"]
        style.absorption = spec["extinction"]
        style.set_ramp(spec["ramp"])
        style.shade, style.light_source = True, 'SCENE'
        style.ambient, style.diffuse = SHADING["ambient"], SHADING["diffuse"]
        style.specular, style.shininess = SHADING["specular"], SHADING["shininess"]
        style.gradient_opacity = 0.0
        style.shadow_strength, style.ao_strength, style.ao_radius = shadows, ao, spec["ao_radius"]


def set_cinematic(obj, spec):
    for style in each_style(obj):
        style.mode = "cinematic"
        style.range_low, style.range_high = spec["range"]
        style.density, style.anisotropy, style.max_bounces, style.surface = spec["extinction"], 0.0, 4, 0.5
        style.set_ramp(spec["ramp"])


def still(scene, path, compositing=False):
    import bpy
    scene.render.use_compositing = compositing
    scene.render.filepath = path
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return round(time.perf_counter() - started, 2)


def cycles_panel(scene, obj, spec, samples, path):
    import bench_cinematic
    bench_cinematic.LOW, bench_cinematic.HIGH = spec["range"]
    bench_cinematic.RAMP, bench_cinematic.DENSITY = spec["ramp"], spec["extinction"]
    bench_cinematic.cycles_material(obj)
    bench_cinematic.use_cycles(scene)
    scene.cycles.samples = samples
    seconds = still(scene, path)
    scene.render.engine = 'MIDA'
    return seconds


# -- VTK (its own process: VTK and bpy must not share one) -------------------------------------

def vtk_params(scene, obj, sun, spec, npy_path):
    from bench_render import camera_params
    from mida_paint.operators import cli
    entry = cli.loaded_volume(obj)
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    # VTK's image: index axes along world x, y, z with positive spacings and an origin; permute the
    # grid's axes (an importer's LPS -> world turn) and flip those that run backwards
    order = [int(np.argmax(np.abs(index_to_world[a, :3]))) for a in range(3)]
    if sorted(order) != [0, 1, 2]:
        raise SystemExit("look_stills: the VTK panel takes a volume whose axes lie along the world's")
    linear = index_to_world[:3, :3][:, order]
    values = np.transpose(entry.grid.values.astype(np.float32), order)
    origin = index_to_world[:3, 3].copy()
    for axis in range(3):
        if linear[axis, axis] < 0:
            values = np.flip(values, axis)
            origin[axis] += linear[axis, axis] * (values.shape[axis] - 1)
    np.save(npy_path, np.ascontiguousarray(values))
    centre = index_to_world[:3, :3] @ ((np.array(entry.grid.shape) - 1) / 2) + index_to_world[:3, 3]
    camera = camera_params(scene, scene.camera, centre)
    eye = np.array(camera["eye"])
    forward = -np.array(scene.camera.matrix_world)[:3, 2]
    distance = float(np.linalg.norm(eye - centre))
    camera["center"] = (eye + forward * distance).tolist()          # on the camera's axis
    return {"volume": npy_path, "origin": origin.tolist(), "spacing": np.abs(np.diag(linear)).tolist(),
            "camera": camera,
            "clip": [scene.camera.data.clip_start, scene.camera.data.clip_end], "size": scene.render.resolution_x,
            "towards": [float(v) for v in np.array(sun.matrix_world)[:3, 2]], "background": BACKGROUND,
            "step": 0.5 * float(np.linalg.norm(index_to_world[:3, :3], axis=0).min()), **spec,
            "shading": SHADING}


def vtk_render(params, png_path):
    """vtkGPUVolumeRayCastMapper with volumetric shadows, the same ramp (colour; opacity per
    sample distance from the same extinction), lit by the sun alone."""
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonCore import vtkOutputWindow
    from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
    from vtkmodules.vtkIOImage import vtkPNGWriter
    from vtkmodules.vtkRenderingCore import (vtkCamera, vtkColorTransferFunction, vtkLight, vtkRenderer,
                                             vtkRenderWindow, vtkVolume, vtkVolumeProperty, vtkWindowToImageFilter)
    from vtkmodules.vtkRenderingVolumeOpenGL2 import vtkOpenGLGPUVolumeRayCastMapper
    vtkOutputWindow.GetInstance().SetDisplayModeToNever()
    values = np.load(params["volume"])
    nx, ny, nz = values.shape
    image = vtkImageData()
    image.SetDimensions(nx, ny, nz)
    image.SetSpacing(*params["spacing"])
    image.SetOrigin(*params["origin"])
    array = numpy_support.numpy_to_vtk(np.ascontiguousarray(values.transpose(2, 1, 0)).ravel(), deep=True)
    image.GetPointData().SetScalars(array)
    lo, hi = params["range"]
    step = params["step"]
    colour, opacity = vtkColorTransferFunction(), vtkPiecewiseFunction()
    for position, r, g, b, a in params["ramp"]:
        value = lo + position * (hi - lo)
        colour.AddRGBPoint(value, r, g, b)
        opacity.AddPoint(value, 1.0 - math.exp(-params["extinction"] * a * step))
    opacity.AddPoint(hi + 1e-3 * (hi - lo), 0.0)             # nothing above the range, as MIDA
    prop = vtkVolumeProperty()
    prop.SetColor(colour)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(step)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOn()
    k = params["shading"]
    prop.SetAmbient(k["ambient"])
    prop.SetDiffuse(k["diffuse"])
    prop.SetSpecular(k["specular"])
    prop.SetSpecularPower(k["shininess"])
    mapper = vtkOpenGLGPUVolumeRayCastMapper()
    mapper.SetInputData(image)
    mapper.SetBlendModeToComposite()
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetSampleDistance(step)
    mapper.SetVolumetricScatteringBlending(1.0)
    mapper.SetGlobalIlluminationReach(0.5)
    volume = vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)
    window = vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.SetMultiSamples(0)
    window.SetSize(params["size"], params["size"])
    renderer = vtkRenderer()
    # no colour management in VTK: the World as AgX shows it (a dark grey)
    renderer.SetBackground(*params["background"])
    camera = vtkCamera()
    renderer.SetActiveCamera(camera)
    window.AddRenderer(renderer)
    renderer.AddVolume(volume)
    light = vtkLight()
    light.SetLightTypeToSceneLight()
    light.PositionalOff()
    light.SetFocalPoint(0.0, 0.0, 0.0)
    light.SetPosition(*params["towards"])
    light.SetIntensity(1.0)
    renderer.AddLight(light)
    c = params["camera"]
    camera.SetPosition(*c["eye"])
    camera.SetFocalPoint(*c["center"])
    camera.SetViewUp(*c["up"])
    camera.OrthogonalizeViewUp()
    camera.SetViewAngle(c["view_angle_deg"])
    camera.SetClippingRange(*params["clip"])
    started = time.perf_counter()
    window.Render()
    seconds = time.perf_counter() - started
    grab = vtkWindowToImageFilter()
    grab.SetInput(window)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    grab.Update()
    writer = vtkPNGWriter()
    writer.SetFileName(png_path)
    writer.SetInputConnection(grab.GetOutputPort())
    writer.Write()
    return round(seconds, 2)


# -- the sheet ---------------------------------------------------------------------------------

def compose(panels, path, columns=4, note=""):
    """A labelled grid of the panel PNGs (PIL, in the venv)."""
    from PIL import Image, ImageDraw
    images = [(Image.open(p).convert("RGB"), label) for p, label in panels if os.path.exists(p)]
    w, h = images[0][0].size
    rows = (len(images) + columns - 1) // columns
    bar = 18
    import textwrap
    lines = textwrap.wrap(note, max(columns * w // 6, 20)) if note else []
    sheet = Image.new("RGB", (columns * w, rows * (h + bar) + 14 * len(lines) + 4), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (image, label) in enumerate(images):
        x, y = (i % columns) * w, (i // columns) * (h + bar)
        sheet.paste(image.resize((w, h)), (x, y + bar))
        draw.text((x + 4, y + 3), label, fill=(0, 0, 0))
    for i, line in enumerate(lines):
        draw.text((4, rows * (h + bar) + 3 + 14 * i), line, fill=(80, 80, 80))
    sheet.save(path)


def scan_sheet(name, size, samples, cycles_samples, folder):
    import bpy
    from mida_paint.operators import composite_ops
    spec = SCANS[name]
    obj = load_mr() if name == "mr" else load_ct(folder)
    scene, sun = build_scene(obj, spec, size)
    out = lambda key: os.path.join(OUT, f"look_{name}_{key}.png")      # noqa: E731
    times = {}
    def shot(scene, path, compositing=False):
        if ARGS.reuse and os.path.exists(path):          # keep the panel a previous run left in --out
            return "reused"
        return still(scene, path, compositing)
    for key, shadows, ao in (("shaded", 0.0, 0.0), ("shadows", SHADOW_STRENGTH, 0.0),
                             ("ao", SHADOW_STRENGTH, AO_STRENGTH)):         # (c): shadows and AO
        set_shaded(obj, spec, shadows, ao)
        times[key] = shot(scene, out(key))
    set_cinematic(obj, spec)
    scene.mida.render_samples = samples
    composite_ops.setup_composite(scene, denoise=True, meshes=False)
    times["cinematic"] = shot(scene, out("cinematic"))
    times["denoised"] = shot(scene, out("denoised"), compositing=True)
    params = vtk_params(scene, obj, sun, spec, os.path.join(folder, f"{name}.npy"))
    with open(os.path.join(folder, f"{name}.json"), "w") as f:
        json.dump(params, f, default=float)
    run = subprocess.run([sys.executable, __file__, "--vtk", os.path.join(folder, f"{name}.json"), out("vtk")],
                         capture_output=True, text=True)
    times["vtk"] = run.stdout.strip().splitlines()[-1] if run.returncode == 0 else "failed: " + run.stderr[-300:]
    scene.render.use_compositing = False
    times["cycles"] = cycles_panel(scene, obj, spec, cycles_samples, out("cycles"))
    note = (f"{size}x{size}; cinematic {samples} samples, Cycles {cycles_samples}; seconds: "
            + ", ".join(f"{k} {v}" for k, v in times.items()))
    compose([(out(key), label) for key, label in PANELS], os.path.join(IMAGES, f"look_{name}.png"), note=note)
    print(json.dumps({"scan": name, "seconds": times}))
    if name == "ct" and ARGS.presets:
        preset_sheet(obj, scene, size)
    bpy.ops.wm.read_homefile(use_empty=True)


def preset_sheet(obj, scene, size):
    """Each CT preset as shipped (headlight), with AO, and lit by the sun with shadows."""
    from mida_paint.operators import window_presets
    scene.render.resolution_x = scene.render.resolution_y = size * 3 // 4
    scene.render.engine = 'MIDA'
    obj.data.materials.clear()
    panels = []
    for preset in CT_PRESETS:
        for key, label in PRESET_PANELS:
            for style in each_style(obj):
                # a preset that sets no shadows or AO leaves the previous panel's: start from none
                style.shadow_strength = style.ao_strength = 0.0
                window_presets.apply_window_preset(style, preset)
                style.ao_strength, style.ao_radius = (1.0 if key in ("ao", "sunao") else 0.0), SCANS["ct"]["ao_radius"]
                if key in ("sun", "sunao"):
                    style.light_source, style.shadow_strength = 'SCENE', 1.0
            path = os.path.join(OUT, f"look_preset_{preset.replace(' ', '_')}_{key}.png")
            still(scene, path)
            panels.append((path, f"{preset}: {label}"))
    compose(panels, os.path.join(IMAGES, "look_ct_presets.png"), columns=4,
            note="chest CT (pyradiomics lung2) at 0.001 units per mm, AgX view; AO 1.0 over 0.012 units (12 mm)")


def main():
    global OUT, ARGS
    if "--vtk" in sys.argv:
        i = sys.argv.index("--vtk")
        with open(sys.argv[i + 1]) as f:
            print(vtk_render(json.load(f), sys.argv[i + 2]))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scan", choices=("mr", "ct", "both"), default="both")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--cycles-samples", type=int, default=16)
    parser.add_argument("--presets", action="store_true")
    parser.add_argument("--reuse", action="store_true", help="keep the panels already in --out (not Cycles or VTK)")
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "look"))
    ARGS = parser.parse_args()
    OUT = os.path.abspath(ARGS.out)
    os.makedirs(OUT, exist_ok=True)
    from bench_render import load_addon
    load_addon()
    import tempfile
    with tempfile.TemporaryDirectory() as folder:
        for name in (("mr", "ct") if ARGS.scan == "both" else (ARGS.scan,)):
            scan_sheet(name, ARGS.size, ARGS.samples, ARGS.cycles_samples, folder)


OUT = ARGS = None

if __name__ == "__main__":
    main()
