"""Cinematic (path-traced) mode against Cycles: the time to reach an RMSE of 2/255 against each
renderer's own converged reference, on the demo scan (the MNI T1 template, tools/fetch_demo_data.py:
PyPI only), in the same run.

    .venv/bin/python bench/bench_cinematic.py [--size 400] [--reference 4096] [--cycles-reference 4096]
        [--max-samples 1024] [--doc]

The scene: the scan imported as the demo imports it (0.01 units per mm, centred), seen from the
demo's still camera; one cinematic style over the range 90-255 (its top is the data's maximum, so
that no voxel lies above the range, where MIDA draws nothing and Cycles' clamped Map Range would
draw the ramp's end), a three-point ramp (colour and opacity), density 200 per unit (a mean free path
of 0.5 mm where the ramp is opaque), isotropic phase, 4 bounces, no hybrid (Cycles has none); a sun
of strength 3 (angle 2 degrees) and a World of colour (0.05, 0.05, 0.06). Cycles renders the same
.vdb with BioxelNodes' approach: a Principled Volume whose Color is the same ramp (a ColorRamp node
after a Map Range of the grid over the range) and whose Density is the ramp's alpha times the same
density (Absorption Color black: extinction = density, albedo = colour, as MIDA's medium), the same
sun and World, volume bounces 4, no adaptive sampling, no denoising, CPU.

For each renderer: a reference render of --reference samples, then renders of 1, 2, 4, ... samples
(each timed: bpy.ops.render.render() wall time); the RMSE of each against the reference is taken
over the pixels the volume covers (the reference's opacity > 0.5, or for Cycles its alpha), in
display values (the Standard view's sRGB, clipped to [0, 1]). The time to 2/255 is the first
sample count at or below it (and a 1/N fit through the last two points); the reference's own
noise is left in (it adds sigma^2 / R to each RMSE^2). Prints one JSON line; --doc rewrites the
cinematic section of docs/benchmarks.md. Writes out/bench/cinematic_*.png.
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)
sys.path.insert(0, os.path.join(ROOT, "examples"))

from bench_render import CpuMeter, load_addon, machine_line, source_state, update_doc_section  # noqa: E402
from bench_samples import render, save_png  # noqa: E402

TARGET = 2.0 / 255.0
LOW, HIGH, DENSITY = 90.0, 255.0, 200.0
RAMP = ((0.0, 0.95, 0.62, 0.52, 0.0), (0.45, 0.95, 0.70, 0.60, 0.35), (1.0, 1.0, 0.93, 0.85, 1.0))
WORLD = (0.05, 0.05, 0.06)
SUN_ENERGY, SUN_ANGLE = 3.0, math.radians(2.0)
BOUNCES = 4
OUT = os.path.join(ROOT, "out", "bench")


def srgb(linear):
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


def build_scene(size):
    """The demo scan with the cinematic style, the sun, the World and the demo's still camera."""
    import bpy
    import demo
    import fetch_demo_data
    os.makedirs(OUT, exist_ok=True)
    nifti = fetch_demo_data.fetch()[0]
    obj = demo.import_scan(nifti, os.path.join(OUT, "cinematic_bench.blend"))
    scene = bpy.context.scene
    scene.world = bpy.data.worlds.new("World")
    scene.world.color = WORLD
    background = next(n for n in scene.world.node_tree.nodes if n.bl_idname == 'ShaderNodeBackground')
    background.inputs['Color'].default_value = (*WORLD, 1.0)
    background.inputs['Strength'].default_value = 1.0
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        style.mode = "cinematic"
        style.range_low, style.range_high = LOW, HIGH
        style.density, style.anisotropy, style.max_bounces, style.surface = DENSITY, 0.0, BOUNCES, 0.0
        style.set_ramp(RAMP)
    obj.data.mida.ranges_initialized = True
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy, sun.data.angle = SUN_ENERGY, SUN_ANGLE
    scene.collection.objects.link(sun)
    sun.rotation_euler = (math.radians(40.0), 0.0, math.radians(-30.0))
    from mida_paint.operators import cli
    cli.place_orbit_camera(obj, demo.STILL_AZIMUTH, demo.ELEVATION)
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.view_settings.view_transform = 'Standard'
    scene.view_settings.look = 'None'
    scene.view_settings.exposure = 0.0
    scene.mida.use_jitter = True
    return scene, obj


def cycles_material(obj):
    """BioxelNodes' approach: the grid's value through Map Range (the range) and a ColorRamp (the
    style's ramp): colour -> Principled Volume Color, alpha x density -> Density."""
    import bpy
    mat = bpy.data.materials.new("CinematicPeer")
    tree = mat.node_tree
    for node in list(tree.nodes):
        tree.nodes.remove(node)
    out = tree.nodes.new('ShaderNodeOutputMaterial')
    attr = tree.nodes.new('ShaderNodeAttribute')
    attr.attribute_name = obj.data.mida.grid_name or obj.data.grids.active.name
    remap = tree.nodes.new('ShaderNodeMapRange')
    remap.inputs['From Min'].default_value, remap.inputs['From Max'].default_value = LOW, HIGH
    remap.clamp = True
    ramp = tree.nodes.new('ShaderNodeValToRGB')
    elements = ramp.color_ramp.elements
    while len(elements) < len(RAMP):
        elements.new(0.5)
    for element, (position, r, g, b, a) in zip(elements, RAMP):
        element.position, element.color = position, (r, g, b, a)
    multiply = tree.nodes.new('ShaderNodeMath')
    multiply.operation = 'MULTIPLY'
    multiply.inputs[1].default_value = DENSITY
    volume = tree.nodes.new('ShaderNodeVolumePrincipled')
    volume.inputs['Absorption Color'].default_value = (0.0, 0.0, 0.0, 1.0)
    volume.inputs['Anisotropy'].default_value = 0.0
    for name in ("density_attribute", "color_attribute", "temperature_attribute"):   # not multiplied in
        if hasattr(volume, name):
            setattr(volume, name, "")
    for name in ("Density Attribute", "Color Attribute", "Temperature Attribute"):   # (inputs in Blender 5)
        if name in volume.inputs:
            volume.inputs[name].default_value = ""
    links = tree.links
    links.new(attr.outputs['Fac'], remap.inputs['Value'])
    links.new(remap.outputs['Result'], ramp.inputs['Fac'])
    links.new(ramp.outputs['Color'], volume.inputs['Color'])
    links.new(ramp.outputs['Alpha'], multiply.inputs[0])
    links.new(multiply.outputs['Value'], volume.inputs['Density'])
    links.new(volume.outputs['Volume'], out.inputs['Volume'])
    obj.data.materials.clear()
    obj.data.materials.append(mat)


def use_cycles(scene):
    scene.render.engine = 'CYCLES'
    c = scene.cycles
    c.device = 'CPU'
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.max_bounces = c.volume_bounces = BOUNCES
    c.diffuse_bounces = c.glossy_bounces = 0
    c.transparent_max_bounces = 8
    c.use_light_tree = False
    scene.render.use_persistent_data = True


def render_mida(scene, samples):
    return render(scene, scene.frame_current, samples)


def render_cycles(scene, samples):
    import bpy
    scene.cycles.samples = samples
    path = os.path.join(OUT, "cycles_tmp.exr")
    scene.render.filepath = path
    scene.render.image_settings.file_format = 'OPEN_EXR'
    scene.render.image_settings.color_depth = '32'
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - started
    image = bpy.data.images.load(path)
    w, h = image.size
    rgba = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(rgba)
    bpy.data.images.remove(image)
    return rgba.reshape(h, w, 4), seconds


def rmse(image, reference, mask):
    d = srgb(image[..., :3]) - srgb(reference[..., :3])
    return float(math.sqrt(np.mean(d[mask] ** 2)))


def converge(name, render, scene, reference_samples, max_samples):
    """The reference, then doubling sample counts until the RMSE is at or below TARGET."""
    with CpuMeter() as meter:
        reference, ref_seconds = render(scene, reference_samples)
        mask = reference[..., 3] > 0.5
        rows = []
        samples = 1
        while samples <= max_samples:
            image, seconds = render(scene, samples)
            rows.append({"samples": samples, "seconds": round(seconds, 3), "rmse_255": round(255 * rmse(
                image, reference, mask), 3)})
            print(name, rows[-1], flush=True)
            if rows[-1]["rmse_255"] <= 255 * TARGET:
                save_png(os.path.join(OUT, f"cinematic_{name}_{samples}.png"), image)
                break
            samples *= 2
    save_png(os.path.join(OUT, f"cinematic_{name}_reference.png"), reference)
    reached = next((r for r in rows if r["rmse_255"] <= 255 * TARGET), None)
    fit = None
    if len(rows) >= 2:       # RMSE^2 = a / N + b through the last two points; time linear in N
        (n1, e1, t1), (n2, e2, t2) = [(r["samples"], (r["rmse_255"] / 255) ** 2, r["seconds"]) for r in rows[-2:]]
        a = (e1 - e2) / (1.0 / n1 - 1.0 / n2)
        b = e2 - a / n2
        if a > 0 and TARGET ** 2 > b:
            n = a / (TARGET ** 2 - b)
            per_sample = (t2 - t1) / (n2 - n1)
            fit = {"samples": round(n, 1), "seconds": round(t1 + per_sample * (n - n1), 3)}
    return {"reference_samples": reference_samples, "reference_seconds": round(ref_seconds, 2),
            "covered_pixels": int(mask.sum()), "rows": rows, "reached": reached, "fit": fit,
            "load": meter.summary()}


def report(result):
    m, c = result["mida"], result["cycles"]
    lines = [f"Machine: {result['machine']}; renderer: {result['renderer']}; {result['source']}.",
             f"Demo scan (MNI T1, {result['grid']}), {result['size']}x{result['size']} pixels, cinematic style "
             f"range {LOW:.0f}-{HIGH:.0f}, density {DENSITY:.0f}/unit, {BOUNCES} bounces, a sun (strength "
             f"{SUN_ENERGY}, angle 2 degrees) and a World of {WORLD}; Cycles: the same .vdb, Principled Volume "
             "with the same ramp as colour and density (BioxelNodes' approach), CPU, no adaptive sampling, no "
             "denoising. RMSE in display values over the pixels the volume covers, against each renderer's own "
             f"reference (MIDA {m['reference_samples']} samples, Cycles {c['reference_samples']}).", "",
             "| renderer | samples | seconds | RMSE (1/255) |", "| --- | --- | --- | --- |"]
    for name, r in (("MIDA cinematic", m), ("Cycles", c)):
        for row in r["rows"]:
            lines.append(f"| {name} | {row['samples']} | {row['seconds']} | {row['rmse_255']} |")
    def reached(r):
        return r["reached"]["seconds"] if r["reached"] else float("nan")
    ratio = reached(m) / reached(c) if m["reached"] and c["reached"] else float("nan")
    lines += ["", f"Time to reach 2/255: MIDA {reached(m)} s, Cycles {reached(c)} s: **{ratio:.3f}x Cycles'** "
              f"(target at most 0.2x). Fitted (RMSE^2 = a / N + b through the last two counts): MIDA "
              f"{m['fit']}, Cycles {c['fit']}.",
              f"Machine load while each ran (CPU fractions of all cores): MIDA {m['load']}, Cycles {c['load']}."]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=400)
    parser.add_argument("--reference", type=int, default=4096)
    parser.add_argument("--cycles-reference", type=int, default=None)
    parser.add_argument("--max-samples", type=int, default=1024)
    parser.add_argument("--doc", action="store_true")
    args = parser.parse_args(argv)
    load_addon()
    import bpy
    import gpu
    scene, obj = build_scene(args.size)
    from mida_paint.operators import cli
    entry = cli.loaded_volume(obj)
    result = {"machine": machine_line(), "source": source_state(), "size": args.size,
              "grid": "x".join(map(str, entry.grid.shape))}
    scene.render.engine = 'MIDA'
    result["mida"] = converge("mida", render_mida, scene, args.reference, args.max_samples)
    result["renderer"] = gpu.platform.renderer_get() if hasattr(gpu, "platform") else "?"
    cycles_material(obj)
    use_cycles(scene)
    result["cycles"] = converge("cycles", render_cycles, scene, args.cycles_reference or args.reference,
                                args.max_samples)
    print(json.dumps(result))
    if args.doc:
        update_doc_section(os.path.join(ROOT, "docs", "benchmarks.md"), "bench_cinematic",
                           "## Cinematic mode against Cycles (bench/bench_cinematic.py)\n\n" + report(result))
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
