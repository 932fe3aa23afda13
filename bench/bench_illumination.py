"""Shadows and ambient occlusion: what the illumination volume costs (issue 19.1, 19.6; docs/architecture.md
"Shadows and ambient occlusion").

    .venv/bin/python bench/bench_illumination.py [--sizes 256,512] [--frame 200] [--frames 3]

For each phantom size (bench/phantom.py, as bench_render.py writes it): shaded DVR of the bone range
under a sun, then
 - the rebuild of the illumination volume after a style change (a new absorption each time): the
   medium, the sun's sweep and the AO, timed to a read-back of one texel layer (the GPU is done);
 - the same medium's transmittance by a shadow ray per texel instead of the sweep (a compute shader
   written here for the comparison: one nearest-texel fetch a texel step towards the sun);
 - frame times at FRAME x FRAME: shaded without shadows, and with shadows and AO on a camera that moves
   every frame (the volume is reused), medians.
Prints a table; it writes nothing into the docs (the numbers there are copied by hand, with the load).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)

from bench_render import exit_process, load_addon, machine_line  # noqa: E402

RAY_SOURCE = """
void main()
{
  ivec3 texel = ivec3(gl_GlobalInvocationID);
  if (any(greaterThanEqual(texel, grid.zyx))) {
    return;
  }
  vec3 q = vec3(texel.zyx);
  float depth = 0.0;
  for (int n = 1; n < 4096; n++) {
    ivec3 t = ivec3(floor(q + float(n) * step_dir.xyz + 0.5));
    if (any(lessThan(t, ivec3(0))) || any(greaterThanEqual(t, grid.xyz))) {
      break;
    }
    depth += imageLoad(extinction_img, t.zyx).r;
  }
  imageStore(out_img, texel, vec4(exp(-depth * step_dir.w), 0.0, 0.0, 0.0));
}
"""


def shadow_ray_seconds(found, direction_texels, ds):
    """One dispatch of a shadow ray per texel over the grid, to a read-back."""
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    info.image(0, "RG32F", "FLOAT_3D", "extinction_img", qualifiers={"READ"})
    info.image(1, "R32F", "FLOAT_3D", "out_img", qualifiers={"WRITE"})
    info.push_constant("IVEC4", "grid")
    info.push_constant("VEC4", "step_dir")
    info.local_group_size(4, 4, 4)
    info.compute_source(RAY_SOURCE)
    shader = gpu.shader.create_from_info(info)
    m = found.grid
    out = gpu.types.GPUTexture(m[::-1], format='R32F')
    started = time.perf_counter()
    shader.bind()
    shader.image("extinction_img", found.extinction)
    shader.image("out_img", out)
    shader.uniform_int("grid", (*m, 0))
    shader.uniform_float("step_dir", (*direction_texels, ds))
    gpu.compute.dispatch(shader, *(-(-x // 4) for x in (m[2], m[1], m[0])))
    out.read()
    return time.perf_counter() - started


def save_looks(folder, style, frame, render_engine):
    """Shaded, shadowed, occluded and both, from one camera, as PNGs (film transparent over black)."""
    import bpy
    looks = {"shaded": (0.0, 0.0), "shadows": (1.0, 0.0), "ao": (0.0, 1.0), "shadows_ao": (1.0, 1.0)}
    for name, (shadow, ao) in looks.items():
        style.shadow_strength, style.ao_strength = shadow, ao
        grabbed = []
        render_engine.CAPTURE_HOOKS.append(lambda color, depth: grabbed.append(color.copy()))
        try:
            frame(0.8)
        finally:
            render_engine.CAPTURE_HOOKS.pop()
        rgba = grabbed[0]
        rgb = np.clip(rgba[..., :3], 0.0, 1.0)                    # premultiplied over black
        height, width = rgb.shape[:2]
        image = bpy.data.images.new(name, width, height, alpha=False)
        image.pixels.foreach_set(np.concatenate([rgb, np.ones((height, width, 1))], -1).astype(np.float32).ravel())
        image.filepath_raw = os.path.join(folder, f"illumination_{name}.png")
        image.file_format = 'PNG'
        image.save()
        bpy.data.images.remove(image)
    style.shadow_strength, style.ao_strength = 1.0, 1.0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="256,512")
    parser.add_argument("--frame", type=int, default=200)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--images", help="a folder: save shaded / shadows / AO PNGs of the first size there")
    args = parser.parse_args(argv)
    load_addon()
    import bpy
    from mida_paint.engine import illumination, render_engine
    from mida_paint.volume import vdb
    import phantom
    print(machine_line())
    print(f"load average {os.getloadavg()}")
    rows = []
    for n in map(int, args.sizes.split(",")):
        bpy.ops.wm.read_homefile(use_empty=True)
        folder = tempfile.mkdtemp()
        path = os.path.join(folder, f"phantom{n}.vdb")
        bpy.utils.expose_bundled_modules()
        import openvdb
        vdb.write_dense(openvdb, path, phantom.make_phantom(n).astype(np.float32), (1.0,) * 3, (0.0,) * 3)
        volume = bpy.data.volumes.new("Phantom")
        volume.filepath = path
        obj = bpy.data.objects.new("Phantom", volume)
        bpy.context.scene.collection.objects.link(obj)
        scale = 1.0 / n
        obj.scale = (scale,) * 3
        obj.location = (-0.5,) * 3
        style = volume.mida.outside
        style.mode, style.range_low, style.range_high = "dvr", 1150.0, 3100.0
        style.absorption, style.shade, style.light_source = 40.0, True, 'SCENE'
        volume.mida.ranges_initialized = True
        scene = bpy.context.scene
        scene.render.engine = 'MIDA'
        scene.render.resolution_x = scene.render.resolution_y = args.frame
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = True
        scene.mida.render_samples = 1
        sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
        sun.data.energy = 3.0
        sun.rotation_euler = (0.6, 0.2, 0.4)
        scene.collection.objects.link(sun)
        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        scene.collection.objects.link(cam)
        scene.camera = cam

        def frame(azimuth):
            from mathutils import Vector
            cam.location = (1.3 * np.cos(azimuth), 1.3 * np.sin(azimuth), 0.6)
            cam.rotation_euler = (-Vector(cam.location)).to_track_quat('-Z', 'Y').to_euler()
            started = time.perf_counter()
            bpy.ops.render.render()
            return time.perf_counter() - started

        coverage = []
        render_engine.CAPTURE_HOOKS.append(lambda color, depth: coverage.append(float((color[..., 3] > 0.5).mean())))
        frame(0.0)                                            # warm-up: upload, compile
        render_engine.CAPTURE_HOOKS.pop()
        print(f"{n}^3: {coverage[0]:.0%} of the frame's pixels opaque")
        plain = [frame(0.3 * k) for k in range(1, args.frames + 1)]
        style.shadow_strength, style.ao_strength, style.ao_radius = 1.0, 1.0, 0.08
        frame(0.0)                                            # the first build, compiles
        moved = [frame(0.3 * k) for k in range(1, args.frames + 1)]
        builds, rays = [], []
        if args.images and n == int(args.sizes.split(",")[0]):
            save_looks(args.images, style, frame, render_engine)

        def measure(color, depth):
            found = next(iter(illumination.cached().values()))
            started = time.perf_counter()
            found.texture.read()                             # waits for the build's dispatches
            builds.append(illumination.last_build["seconds"] + time.perf_counter() - started)
            towards = np.array([0.3, -0.5, 0.81])
            rays.append(shadow_ray_seconds(found, towards / np.abs(towards).max(), 1.0 / found.grid[0]))
        render_engine.CAPTURE_HOOKS.append(measure)
        try:
            for k in range(args.frames):
                style.absorption = 40.0 + k + 1                  # a style change: rebuilt
                frame(0.0)
        finally:
            render_engine.CAPTURE_HOOKS.remove(measure)
        rows.append((n, illumination.last_build["grid"], statistics.median(builds), statistics.median(rays),
                     statistics.median(plain), statistics.median(moved)))
    print(f"\n{'volume':>8} {'grid':>14} {'rebuild s':>10} {'rays s':>8} {'shaded s':>9} {'+shadows s':>11} ratio")
    for n, grid, build, ray, plain, moved in rows:
        print(f"{n:>6}^3 {'x'.join(map(str, grid)):>14} {build:>10.3f} {ray:>8.3f} {plain:>9.3f} {moved:>11.3f} "
              f"{moved / plain:.2f}x")
    print(f"load average {os.getloadavg()}")
    exit_process(0)


if __name__ == "__main__":
    main()
