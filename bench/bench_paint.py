"""Paint-tool timings: the surface pick on a 512^3 volume (CPU, numpy) and, for reference,
the free-hand tip. Prints medians and writes its section of docs/benchmarks.md.

    .venv/bin/python bench/bench_paint.py [--n 512]
"""

import argparse
import importlib.util
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MARK = "bench_paint"


def load_painting():
    """paint/geometry.py and its reference dependency, without Blender."""
    spec = importlib.util.spec_from_file_location("mida_paint", os.path.join(ROOT, "__init__.py"),
                                                  submodule_search_locations=[ROOT])
    package = importlib.util.module_from_spec(spec)
    sys.modules["mida_paint"] = package
    from mida_paint.paint import geometry
    return geometry


def phantom(n):
    """A noisy ball of radius 0.4 n with a bone-like shell, float32, built slab by slab."""
    vol = np.empty((n, n, n), np.float32)
    c = (n - 1) / 2
    j, k = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    rng = np.random.default_rng(0)
    for i in range(n):
        r = np.sqrt((i - c) ** 2 + (j - c) ** 2 + (k - c) ** 2)
        slab = np.where(r < 0.4 * n, 1000.0, 0.0) + np.where(np.abs(r - 0.35 * n) < 3, 800.0, 0.0)
        vol[i] = slab + rng.normal(0, 20, slab.shape)
    return vol


def write_doc(text):
    path = os.path.join(ROOT, "docs", "benchmarks.md")
    doc = open(path).read() if os.path.exists(path) else "# Benchmarks\n"
    start, end = f"<!-- {MARK} -->", f"<!-- /{MARK} -->"
    block = f"{start}\n{text}\n{end}"
    if start in doc:
        doc = doc[:doc.index(start)] + block + doc[doc.index(end) + len(end):]
    else:
        doc = doc.rstrip() + "\n\n" + block + "\n"
    open(path, "w").write(doc)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--rays", type=int, default=200)
    ap.add_argument("--no-doc", action="store_true")
    args = ap.parse_args()
    painting = load_painting()
    t = time.perf_counter()
    vol = phantom(args.n)
    build = time.perf_counter() - t
    index_to_world = np.diag([0.5, 0.5, 0.5, 1.0])
    centre = (args.n - 1) / 2 * 0.5
    visible = painting.range_visibility(500.0, 3000.0)
    rng = np.random.default_rng(1)
    times, misses = [], 0
    for _ in range(args.rays):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        aim = centre + rng.uniform(-0.2, 0.2, 3) * args.n * 0.5
        origin = aim - d * args.n
        t = time.perf_counter()
        hit = painting.surface_pick(vol, index_to_world, origin, d, 4.0 * args.n, visible)
        if hit is not None:
            painting.surface_normal(vol, index_to_world, hit[0], lambda b: b >= 500.0)
        times.append(time.perf_counter() - t)
        misses += hit is None
    times = np.array(times) * 1000
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
    text = (f"## Paint tool: surface pick (`bench/bench_paint.py`)\n\n"
            f"- Machine: {cpu}, {os.cpu_count()} logical CPUs; numpy {np.__version__}\n"
            f"- Volume: {args.n}^3 float32 noisy ball with a shell (built in {build:.1f} s), range [500, 3000]\n"
            f"- {args.rays} mouse rays toward the centre region, each: surface pick (half-voxel steps, "
            f"8 bisection steps) + smoothed-gradient normal\n\n"
            f"| | median ms | 90th percentile ms | max ms |\n|---|---:|---:|---:|\n"
            f"| pick + normal | {np.median(times):.2f} | {np.percentile(times, 90):.2f} | {times.max():.2f} |\n\n"
            f"Target: under 5 ms on 512^3 — {'met' if np.median(times) < 5 else 'missed'}. "
            f"Misses: {misses}.\n")
    print(text)
    if not args.no_doc:
        write_doc(text)


if __name__ == "__main__":
    main()
