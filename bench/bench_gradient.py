"""Where a shaded sample's time goes, and which gradient is fastest: shader variants of the march
compiled side by side in one process and interleaved camera by camera (issue 19.6, docs/benchmarks.md
"bench_gradient").

    .venv/bin/python bench/bench_gradient.py [--n 256] [--size 400] [--frames 12] [--rounds 2]
        [--variants base,const_normal,...] [--style dvr_shaded]
    .venv/bin/python bench/bench_gradient.py --build-sizes 256,512

On bench_render.py's phantom and cameras (its MidaBench, style dvr_shaded: the headlight), every
camera renders one frame of each variant in turn (the order rotated per camera), so that a slow
spell of this shared machine lands on every variant alike; medians per variant, and the median
per-camera ratio to the first variant. A variant swaps a function of march_common.glsl for the
compile (the variant's name is a define, so each is its own shader) and, for the gradient texture,
switches engine/volume_cache.py's use of it. Prints a table; writes nothing into the docs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import types

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)

from bench_render import MidaBench, exit_process, load_addon, machine_line, set_style, write_vdb  # noqa: E402

COMPUTED_GRADIENT = """vec3 index_gradient(vec3 p)
{
  return vec3(sample_volume(p + vec3(1.0, 0.0, 0.0)) - sample_volume(p - vec3(1.0, 0.0, 0.0)),
              sample_volume(p + vec3(0.0, 1.0, 0.0)) - sample_volume(p - vec3(0.0, 1.0, 0.0)),
              sample_volume(p + vec3(0.0, 0.0, 1.0)) - sample_volume(p - vec3(0.0, 0.0, 1.0)));
}"""

# name -> (the index_gradient it compiles in (None: the tree's own), the shade_sample lighting call's
# replacement or a list of (old, new) text replacements (None: the tree's), whether the engine's
# gradient texture is on[, defines added to the march's])
VARIANTS = {
    # the march before this work: the six fetches, the scene lights' loop compiled in for the headlight too
    "before": (COMPUTED_GRADIENT, None, False, {"WITH_SCENE_LIGHTS": ""}),
    # the tree as it is, gradient texture off
    "base": (COMPUTED_GRADIENT, None, False),
    # no volume fetch for the gradient: a constant normal (what the 6 fetches cost)
    "const_normal": ("vec3 index_gradient(vec3 p)\n{\n  return vec3(0.3, 0.5, 0.8) * 400.0;\n}", None, False),
    # the gradient, but no Blinn-Phong: the colour unlit (what the lighting costs)
    "no_light": (COMPUTED_GRADIENT, "c = c * (0.5 + 0.5 * world_normal(g).x);", False),
    # 6 fetches at fixed texel offsets from one coordinate (no clamps, one uvw)
    "offsets": ("""vec3 index_gradient(vec3 p)
{
  vec3 uvw = ((p + 0.5) / frame.dims.xyz).zyx;
  return vec3(textureLodOffset(volume_tex, uvw, 0.0, ivec3(0, 0, 1)).r - textureLodOffset(volume_tex, uvw, 0.0, ivec3(0, 0, -1)).r,
              textureLodOffset(volume_tex, uvw, 0.0, ivec3(0, 1, 0)).r - textureLodOffset(volume_tex, uvw, 0.0, ivec3(0, -1, 0)).r,
              textureLodOffset(volume_tex, uvw, 0.0, ivec3(1, 0, 0)).r - textureLodOffset(volume_tex, uvw, 0.0, ivec3(-1, 0, 0)).r);
}""", None, False),
    # forward differences from 3 fetches and the sample's own value fetched again (4 in all)
    "forward": ("""vec3 index_gradient(vec3 p)
{
  float v = sample_volume(p);
  return 2.0 * vec3(sample_volume(p + vec3(1.0, 0.0, 0.0)) - v, sample_volume(p + vec3(0.0, 1.0, 0.0)) - v,
                    sample_volume(p + vec3(0.0, 0.0, 1.0)) - v);
}""", None, False),
    # the engine's gradient texture (the tree's own index_gradient with it)
    "texture": (None, None, True),
    # the gradient texture's fetch alone (no exponent, no face factor: what their arithmetic costs)
    "texture_fetch_only": (None, [("return ldexp(t.xyz, ivec3(-int(round(t.w)))) * clamp(min(p + 1.0, n - p), 0.0, 1.0);",
                                   "return t.xyz;")], True),
    # the headlight's specular without pow (what llvmpipe's pow costs)
    "no_pow": (COMPUTED_GRADIENT, [("k.z * pow(nl, k.w)", "k.z * nl * nl")], False),
    # the scene lights' loop compiled out (the headlight alone)
    "no_loop": (COMPUTED_GRADIENT, [("int count = scene_lights ? int(frame.lights.x) : 0;", "int count = 0;")], False),
    # no specular at all
    "no_specular": (COMPUTED_GRADIENT, [("(nl > 0.0 ? k.z * pow(nl, k.w) : 0.0)", "0.0")], False),
}

SHADE_CALL = "      c = light_sample(s, c, world_normal(g), x.origin + x.t * x.dir, x.dir);"


def _replace_function(text, name, replacement):
    """text with the GLSL function `vec3 name(` ... its closing brace at column 0 replaced."""
    start = text.index(f"vec3 {name}(")
    end = text.index("\n}", start) + 2
    return text[:start] + replacement + text[end:]


def install(variant_of):
    """Patch the shader sources and the march's defines so that the variant variant_of() names is
    compiled (a define per variant keys the compile cache) and the gradient texture follows it."""
    from mida_paint import gpu_shaders
    from mida_paint.engine import frame, volume_cache
    original_source = gpu_shaders.source
    original_defines = frame.march_defines

    def source(*names):
        text = original_source(*names)
        if "march_common.glsl" not in names:
            return text
        gradient, shade = VARIANTS[variant_of()][:2]
        if gradient is not None:
            block = "#ifdef WITH_GRADIENT_TEXTURE\nvec3 index_gradient("
            if block in text:       # the tree's two gradients: both give way to the variant's
                start = text.index(block)
                end = text.index("#endif\n", text.index("#else\nvec3 index_gradient(", start)) + len("#endif\n")
                text = text[:start] + gradient + "\n" + text[end:]
            else:
                text = _replace_function(text, "index_gradient", gradient)
        if isinstance(shade, list):
            for old, new in shade:
                assert old in text, f"not in march_common.glsl: {old}"
                text = text.replace(old, new)
        elif shade is not None:
            assert SHADE_CALL in text, "shade_sample's lighting call moved"
            text = text.replace(SHADE_CALL, "      " + shade)
        return text

    def march_defines(vol, baked):
        extra = VARIANTS[variant_of()][3] if len(VARIANTS[variant_of()]) > 3 else {}
        return {**original_defines(vol, baked), **extra, "AB_VARIANT_" + variant_of(): ""}

    gpu_shaders.source = source
    frame.march_defines = march_defines
    original_gradient = getattr(volume_cache, "gradient_texture", None)
    if original_gradient is not None:       # the texture only where the variant wants it
        volume_cache.gradient_texture = lambda entry, fmt: (original_gradient(entry, fmt)
                                                            if VARIANTS[variant_of()][2] else None)


def wait_for(texture):
    """Return once the GPU has written the 3D texture: one texel copied by a compute shader queued after
    it, read back (GPUTexture.read() would copy the whole texture, 2 GiB of floats at 512^3)."""
    import gpu
    info = gpu.types.GPUShaderCreateInfo()
    info.image(0, "RGBA16F", "FLOAT_3D", "src", qualifiers={"READ"})
    info.image(1, "RGBA32F", "FLOAT_2D", "dst", qualifiers={"WRITE"})
    info.local_group_size(1, 1, 1)
    info.compute_source("void main() { imageStore(dst, ivec2(0), imageLoad(src, ivec3(0))); }")
    shader = gpu.shader.create_from_info(info)
    one = gpu.types.GPUTexture((1, 1), format='RGBA32F')
    shader.bind()
    shader.image("src", texture)
    shader.image("dst", one)
    gpu.compute.dispatch(shader, 1, 1, 1)
    one.read()


def build_seconds(sizes, repeats=3):
    """{n: (median seconds, bytes)} of the gradient texture's build (its allocation and gradient.comp, until
    the GPU is done: wait_for) on the n^3 phantom, inside a render (the GPU context)."""
    import bpy
    import phantom
    from mida_paint.engine import render_engine, volume_cache
    out = {}
    for n in sizes:
        folder = tempfile.mkdtemp()
        path = os.path.join(folder, f"phantom{n}.vdb")
        write_vdb(path, phantom.make_phantom(n).astype(np.float32))
        bench_args = types.SimpleNamespace(size=64, frames=1, elevation=20.0, range=(1150.0, 3100.0),
                                           shape=(n, n, n), spacing=(1.0, 1.0, 1.0), warmup=0)
        bench = MidaBench(bench_args, path, folder)
        bench.timer.restore()
        set_style(bench.obj.data, "dvr_shaded", 1150.0, 3100.0)
        bench.scene.mida.texture_format = "R32F"
        times = []

        def measure(color, depth):
            entry = volume_cache.get(path)
            entry.textures.pop(("gradient", "R32F"), None)
            started = time.perf_counter()
            tex = volume_cache.gradient_texture(entry, "R32F")
            wait_for(tex)
            times.append(time.perf_counter() - started)
        bench.use_camera(0)
        bpy.ops.render.render()             # the voxels uploaded, the shaders compiled
        render_engine.CAPTURE_HOOKS.append(measure)
        try:
            for _ in range(repeats):
                bpy.ops.render.render()
        finally:
            render_engine.CAPTURE_HOOKS.remove(measure)
        out[n] = (statistics.median(times), n ** 3 * volume_cache.GRADIENT_TEXEL_BYTES)
        bpy.ops.wm.read_homefile(use_empty=True)
        volume_cache.clear()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--size", type=int, default=400)
    ap.add_argument("--frames", type=int, default=12, help="cameras (one azimuth each)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--variants", default="before,base,texture")
    ap.add_argument("--style", default="dvr_shaded", help="bench_render.py's style, or a comma list of them: "
                    "then each variant of each style is its own configuration, interleaved like the variants "
                    "(e.g. --style dvr_sun,dvr_shadowed --variants texture: what the shadows cost a moving camera)")
    ap.add_argument("--range", nargs=2, type=float, default=(1150.0, 3100.0))
    ap.add_argument("--build-sizes", default=None, help="instead: time the gradient texture's build on these "
                    "phantom sizes (comma list, e.g. 256,512)")
    args = ap.parse_args(argv)
    if args.build_sizes:
        load_addon()
        print(machine_line())
        print(f"load average before {os.getloadavg()}")
        for n, (seconds, size) in build_seconds([int(v) for v in args.build_sizes.split(",")]).items():
            print(f"{n}^3: gradient texture built in {seconds:.3f} s, {size / 2**20:.0f} MiB")
        print(f"load average after {os.getloadavg()}")
        exit_process(0)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in names:
        if v not in VARIANTS:
            ap.error(f"unknown variant {v!r}: one of {', '.join(VARIANTS)}")
    load_addon()
    import phantom
    folder = tempfile.mkdtemp()
    vdb_path = os.path.join(folder, f"phantom{args.n}.vdb")
    vol = phantom.make_phantom(args.n)
    write_vdb(vdb_path, vol.astype(np.float32))
    bench_args = types.SimpleNamespace(size=args.size, frames=args.frames, elevation=20.0, range=tuple(args.range),
                                       shape=vol.shape, spacing=(1.0, 1.0, 1.0), warmup=0)
    del vol
    bench = MidaBench(bench_args, vdb_path, folder)
    bench.scene.mida.texture_format = "R32F"
    styles = [s.strip() for s in args.style.split(",") if s.strip()]
    current = {"name": names[0]}
    install(lambda: current["name"])
    configs = [(style, v) for style in styles for v in names]
    label = {(style, v): v if len(styles) == 1 else f"{style}/{v}" for style, v in configs}

    def use(config):
        style, v = config
        if current.get("style") != style:
            set_style(bench.obj.data, style, *args.range)
            current["style"] = style
        current["name"] = v

    print(machine_line())
    print(f"load average before {os.getloadavg()}")
    from mida_paint.engine import illumination
    times = {c: [] for c in configs}
    per_camera = {c: [] for c in configs}
    images = {}
    for c in configs:            # compile and warm each configuration (the illumination volume built)
        use(c)
        for i in range(args.warmup):
            bench.use_camera(i)
            bench.render()
        images[c] = None if bench.timer.last_color is None else bench.timer.last_color.copy()
    builds = sum(found.builds for found in illumination.cached().values())
    started = time.perf_counter()
    for rnd in range(args.rounds):
        for i in range(args.frames):
            k = (i + rnd) % len(configs)
            order = configs[k:] + configs[:k]
            row = {}
            for c in order:
                use(c)
                bench.use_camera(i)
                row[c] = bench.render()[1]
                times[c].append(row[c])
            for c in configs:
                per_camera[c].append(row[c] / row[configs[0]])
    rebuilt = sum(found.builds for found in illumination.cached().values()) - builds
    wall = time.perf_counter() - started
    bench.timer.restore()
    print(f"load average after {os.getloadavg()} ({wall:.0f} s); illumination volumes rebuilt in the timed "
          f"frames: {rebuilt}")
    base = statistics.median(times[configs[0]])
    print(f"\n{args.n}^3 phantom, {args.size}x{args.size}, style {args.style}, {args.rounds} x {args.frames} "
          "cameras, configurations interleaved per camera")
    first = label[configs[0]]
    print(f"{'variant':>24} {'median ms':>10} {'min ms':>8} {'x first':>10} {'per-camera':>11} "
          f"{'max |diff|':>11}   (first: {first})")
    for c in configs:
        t = times[c]
        diff = (float(np.abs(images[c] - images[configs[0]]).max())
                if images[c] is not None and images[configs[0]] is not None else float("nan"))
        print(f"{label[c]:>24} {statistics.median(t) * 1e3:>10.1f} {min(t) * 1e3:>8.1f} "
              f"{statistics.median(t) / base:>10.3f} {statistics.median(per_camera[c]):>11.3f} {diff:>11.2e}")
    exit_process(0)


if __name__ == "__main__":
    main()
