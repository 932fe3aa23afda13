"""A CT-like phantom cut open by a plane with a grey cap, and a sphere cutter: docs/images/cutters_cap.png.

    .venv/bin/python examples/cut_still.py [OUT.png] [--size 480 360]

The 128^3 phantom of bench/phantom.py (HU + 1024: skin, fat, organs, lungs, ribs, spine, skull, contrast
vessels) shown as bone and vessels (MIDA, gamma -0.3), cut by a tilted plane through the chest and
head: the cap draws the cut face with a soft-tissue window (level 1060, width 400: organs grey, bone
white, the lungs below the window left open), and a capped sphere at the right hip hides what lies in it.
"""

import argparse
import math
import os
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "bench"))
sys.path.insert(0, os.path.join(ROOT, "tools"))
sys.path.insert(0, os.path.join(ROOT, "examples"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default=os.path.join(ROOT, "docs", "images", "cutters_cap.png"))
    parser.add_argument("--size", nargs=2, type=int, default=(480, 360))
    args = parser.parse_args()
    import bpy
    import numpy as np
    import mida_cli
    import phantom
    import still_scene
    addon = mida_cli.load_addon()
    addon.register()
    from mida_paint.operators import cutter_ops
    from mida_paint.volume import vdb
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.utils.expose_bundled_modules()
    import openvdb
    folder = tempfile.mkdtemp()
    path = os.path.join(folder, "phantom.vdb")
    values = phantom.make_phantom(128).astype(np.float32)
    vdb.write_dense(openvdb, path, values, (0.02, 0.02, 0.02), (-1.28, -1.28, -1.28))
    volume = bpy.data.volumes.new("Phantom")
    volume.filepath = path
    obj = bpy.data.objects.new("Phantom", volume)
    bpy.context.scene.collection.objects.link(obj)
    style = volume.mida.outside
    style.range_low, style.range_high = 1150.0, 3100.0     # bone and contrast, soft tissue hidden
    style.base_color, style.gamma, style.opacity = (1.0, 0.86, 0.72), -0.3, 0.9
    volume.mida.inside.range_low, volume.mida.inside.range_high = 1150.0, 3100.0
    volume.mida.ranges_initialized = True
    bpy.context.view_layer.update()
    plane = cutter_ops.add_cutter(obj, "PLANE")
    # the arrow (the side kept) points back and down: the front of the chest and head is cut away
    plane.object.rotation_euler = (math.radians(-143.0), 0.0, math.radians(10.0))
    plane.object.location = (0.0, -0.1, 0.25)
    plane.cap, plane.cap_level, plane.cap_window = 'GREY', 1060.0, 400.0
    sphere = cutter_ops.add_cutter(obj, "SPHERE")
    sphere.object.matrix_world.identity()
    sphere.object.location, sphere.object.scale = (0.55, -0.1, -0.45), (0.32, 0.32, 0.32)
    sphere.cap, sphere.cap_level, sphere.cap_window = 'GREY', 1060.0, 400.0
    scene = still_scene.setup(args.size, (2.6, -4.2, 2.4), (0.0, 0.0, 0.05))
    scene.render.filepath = args.out
    scene.render.image_settings.file_format = 'PNG'
    bpy.ops.render.render(write_still=True)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
