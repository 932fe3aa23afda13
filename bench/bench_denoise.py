"""Blender's Denoise node (OpenImageDenoise) on a path-traced (Cinematic) render: the RMSE against a
converged reference, raw and denoised, at a few sample counts.

    .venv/bin/python bench/bench_denoise.py [--size 96] [--n 64] [--reference 2048] [--samples 16,64]
        [--out out/bench]     (defaults: 96, 64, 2048, 16,64)

The scene: the bench phantom (bench/phantom.py, n^3, 2 units across) as a cinematic medium (a ramp
that leaves the air out, hazes the soft tissue and makes bone dense and pale), a warm sun and a
blue-grey World, an opaque film, seen at an angle. The reference is rendered at other frame numbers
than the others (independent random streams), --reference samples in two halves at frames 2 and 3
(timed; the halves' difference estimates the reference's own noise, whose variance the *_net figures
take off the squared error); each sample count is rendered raw (Combined) and through
mida.setup_composite(denoise=True, meshes=False), i.e. the Render Layers node's Image, Denoising
Albedo and Denoising Normal into the Denoise node (its defaults: HDR, Accurate prefilter). RMSE over the linear RGB of every pixel. Writes the images (PNG, Standard view)
to --out and prints one JSON line.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

from bench_render import cpu_model, load_addon  # noqa: E402
from bench_samples import render, save_png  # noqa: E402
from phantom import make_phantom  # noqa: E402

RAMP = ((0.0, 0.9, 0.55, 0.45, 0.0), (0.08, 0.9, 0.55, 0.45, 0.0), (0.15, 0.95, 0.6, 0.5, 0.15),
        (0.45, 0.95, 0.85, 0.75, 0.6), (1.0, 1.0, 0.97, 0.92, 1.0))


def build_scene(folder, n, size):
    import bpy
    from mathutils import Vector
    from mida_paint.engine import volume_cache
    from mida_paint.volume import vdb
    bpy.ops.wm.read_homefile(use_empty=True)      # no default cube, light or camera
    path = os.path.join(folder, f"phantom{n}.vdb")
    values = make_phantom(n).astype(np.float32)
    voxel = 2.0 / n
    vdb.write_dense(volume_cache.bundled_openvdb(), path, values, (voxel,) * 3, background=float(values.min()) - 1.0)
    volume = bpy.data.volumes.new("Phantom")
    volume.filepath = path
    obj = bpy.data.objects.new("Phantom", volume)
    scene = bpy.context.scene
    scene.collection.objects.link(obj)
    obj.location = (-1.0, -1.0, -1.0)
    settings = volume.mida
    for region in (settings.outside, settings.inside):
        region.mode = "cinematic"
        region.range_low, region.range_high = 900.0, 2600.0
        region.density, region.anisotropy, region.max_bounces = 60.0, 0.2, 4
        region.set_ramp(RAMP)
    settings.ranges_initialized = True
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    camera.location = (2.0, -1.9, 1.1)
    camera.rotation_euler = (-Vector(camera.location)).to_track_quat('-Z', 'Y').to_euler()
    scene.camera = camera
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy, sun.data.color = 4.0, (1.0, 0.92, 0.8)
    sun.rotation_euler = Vector((-0.4, 0.5, -1.0)).to_track_quat('-Z', 'Y').to_euler()
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("World")
    world.color = (0.25, 0.3, 0.38)
    scene.world = world
    scene.render.engine = 'MIDA'
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = 'Standard'
    return scene


def render_raw(scene, frame, samples):
    """Combined, not composited: (colour, seconds)."""
    scene.render.use_compositing = False
    return render(scene, frame, samples)


def render_denoised(scene, frame, samples, path):
    import bpy
    scene.frame_current = frame
    scene.mida.render_samples = samples
    scene.render.use_compositing = True
    scene.render.image_settings.file_format = 'OPEN_EXR'
    scene.render.filepath = path
    started = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - started
    image = bpy.data.images.load(path)
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    w, h = image.size
    bpy.data.images.remove(image)
    return pixels.reshape(h, w, 4), seconds


def rmse(a, b):
    return float(np.sqrt(np.mean((a[..., :3] - b[..., :3]) ** 2)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--n", type=int, default=64)
    parser.add_argument("--reference", type=int, default=2048)
    parser.add_argument("--samples", default="16,64")
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "bench"))
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None)
    load_addon()
    from mida_paint.operators import composite_ops
    os.makedirs(args.out, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        scene = build_scene(folder, args.n, args.size)
        composite_ops.setup_composite(scene, denoise=True, meshes=False)     # the passes, the node
        render_raw(scene, 1, 1)        # warm-up: shaders, the volume's upload
        # two halves at frames 2 and 3: their difference measures the reference's own noise
        halves = [render_raw(scene, frame, args.reference // 2) for frame in (2, 3)]
        reference = 0.5 * (halves[0][0] + halves[1][0])
        reference_var = float(np.mean((halves[0][0][..., :3] - halves[1][0][..., :3]) ** 2) / 4.0)
        save_png(os.path.join(args.out, "denoise_reference.png"), reference)
        result = {"size": args.size, "n": args.n, "reference_samples": args.reference,
                  "reference_s": round(halves[0][1] + halves[1][1], 2),
                  "reference_noise_rms": round(reference_var ** 0.5, 5), "cpu": cpu_model(),
                  "load": os.getloadavg()[0]}
        for samples in (int(s) for s in args.samples.split(",")):
            raw, raw_s = render_raw(scene, 1, samples)
            denoised, denoised_s = render_denoised(scene, 1, samples, os.path.join(folder, f"d{samples}.exr"))
            save_png(os.path.join(args.out, f"denoise_raw_{samples}.png"), raw)
            save_png(os.path.join(args.out, f"denoise_denoised_{samples}.png"), denoised)
            raw_rmse, denoised_rmse = rmse(raw, reference), rmse(denoised, reference)
            result[str(samples)] = {"raw_rmse": round(raw_rmse, 5), "denoised_rmse": round(denoised_rmse, 5),
                                    # less the reference's own noise (its variance adds to the squared error)
                                    "raw_rmse_net": round(max(raw_rmse ** 2 - reference_var, 0.0) ** 0.5, 5),
                                    "denoised_rmse_net": round(max(denoised_rmse ** 2 - reference_var, 0.0) ** 0.5, 5),
                                    "raw_s": round(raw_s, 2), "denoised_s": round(denoised_s, 2)}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
