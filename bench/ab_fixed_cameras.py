"""Frame time of one source tree's engine with cameras fixed here, not by the tree's own framing
(bench_render.py places its orbit with the tree's engine/framing.py, so two trees whose framing
differs render different silhouettes): the median bpy.ops.render.render() of 24 orbit frames of
the 256^3 bench phantom at 400x400, DVR (gamma -1) and MIDA (gamma 0), range [1150, 3100].

    for r in 1 2 3 4 5; do for t in OLD_TREE .; do .venv/bin/python bench/ab_fixed_cameras.py $t; done; done

Run it alternately for the trees (a fresh process each: this machine's frame times are bimodal
between processes) and compare the medians and the fastest rounds. The phantom is bench_render's
(out/bench/phantom256.vdb; run bench_render.py once to make it).
"""

import math
import os
import statistics
import sys
import time

tree = os.path.abspath(sys.argv[1])
phantom = os.path.abspath(sys.argv[2] if len(sys.argv) > 2 else os.path.join("out", "bench", "phantom256.vdb"))
sys.path.insert(0, os.path.join(tree, "tests"))
os.chdir(tree)
import conftest  # noqa: E402  (loads the tree as mida_paint)
import bpy  # noqa: E402
import helpers  # noqa: E402

conftest.mida_paint.register()
medians = []
for gamma in (-1.0, 0.0):
    bpy.ops.wm.read_homefile(use_empty=True)
    obj = helpers.add_volume(phantom, low=1150.0, high=3100.0)
    obj.data.mida.outside.gamma = gamma
    helpers.setup_render(400, 400, transparent=True, jitter=True, samples=1)
    times = []
    for i in range(27):
        azimuth = math.radians(15 * i)
        helpers.add_camera((128 + 650 * math.cos(azimuth), 128 + 650 * math.sin(azimuth), 368.0),
                           target=(128, 128, 128), lens=50, clip=(1, 5000))
        start = time.perf_counter()
        bpy.ops.render.render()
        if i >= 3:                      # 3 warm-up frames
            times.append((time.perf_counter() - start) * 1000)
    medians.append(statistics.median(times))
print(f"RESULT {tree} dvr {medians[0]:.1f} ms, mida {medians[1]:.1f} ms")
