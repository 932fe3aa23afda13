"""An axial slice through a rendered CT-like phantom: docs/images/slice_axial.png.

    .venv/bin/python examples/slice_still.py [OUT.png] [--size 480 360]

The 128^3 phantom of bench/phantom.py (HU + 1024: skin, fat, organs, lungs, ribs, spine, vessels) drawn as
skin and bone (MIDA), with the three orthogonal slices through a point in the chest (Add Orthogonal
Slices): the axial one opaque with a soft-tissue window (level 1060, width 500) and cutting the body above
it away, its plane scaled to the body's outline, the coronal and sagittal ones hidden.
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
    parser.add_argument("out", nargs="?", default=os.path.join(ROOT, "docs", "images", "slice_axial.png"))
    parser.add_argument("--size", nargs=2, type=int, default=(480, 360))
    args = parser.parse_args()
    import bpy
    import numpy as np
    import mida_cli
    import phantom
    import still_scene
    addon = mida_cli.load_addon()
    addon.register()
    from mida_paint.operators import slice_ops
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
    for style in (volume.mida.outside, volume.mida.inside):
        style.range_low, style.range_high = 1080.0, 3100.0     # skin, bone and contrast; fat and air hidden
        style.base_color, style.gamma, style.opacity = (1.0, 0.86, 0.72), 0.0, 0.9
    volume.mida.ranges_initialized = True
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    scene.cursor.location = (0.0, 0.0, 0.3)                    # in the chest, through the lungs
    made, _ = slice_ops.add_orthogonal_slices(bpy.context, obj)
    axial = made[0]
    axial.level, axial.window, axial.cut = 1060.0, 500.0, True
    axial.object.scale = (0.82, 0.66, 1.0)          # the plane fitted to the body (it covered the box)
    for other in made[1:]:
        other.show = False
    scene = still_scene.setup(args.size, (2.6, -4.8, 2.4), (0.0, 0.0, -0.1))
    scene.render.filepath = args.out
    scene.render.image_settings.file_format = 'PNG'
    bpy.ops.render.render(write_still=True)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
