"""A window painted 4 cm under the skin of a CT-like chest, without and with the cut's normals (consistent
clipping, issue 20.1): docs/images/cut_normals.png.

    .venv/bin/python examples/cut_normals_still.py [OUT.png] [--size 360 300]

The 128^3 phantom of bench/phantom.py (HU + 1024, 4 mm voxels: a 51 cm box) drawn with a skin window
outside (shaded DVR over 900-1250: skin, fat and soft tissue, with the phantom's 12 HU noise) and a bone
window inside (shaded DVR over 1150-3100). A metaball on the front of the chest carves a window 4 cm
deep and 15 cm across, through the skin and fat to the ribs. Left: the wall of the window shaded by the data's gradient
(salt-and-pepper: homogeneous tissue's gradient is its noise); right: by the envelope's own normal
within two voxels of it (volume.mida.envelope_consistent_normals, the default).
"""

import math
import os
import tempfile

import still_scene

VOXEL = 0.004          # metres
N = 128


def build_scene(size):
    import bpy
    from mathutils import Vector
    from mida_paint.operators import envelope_ops
    obj = still_scene.phantom_object("Chest", N, VOXEL)
    volume = obj.data
    half = N * VOXEL / 2.0
    skin, bone = volume.mida.outside, volume.mida.inside
    for style, low, high, colour, absorption in ((skin, 900.0, 1250.0, (0.95, 0.72, 0.58), 400.0),
                                                  (bone, 1150.0, 3100.0, (1.0, 0.93, 0.82), 600.0)):
        style.mode, style.shade = 'dvr', True
        style.range_low, style.range_high, style.base_color, style.absorption = low, high, colour, absorption
    volume.mida.ranges_initialized = True
    bpy.context.view_layer.update()
    # the chest's front skin lies at y = 0.62 half = 15.9 cm, the ribs 3.6 cm under it
    env = envelope_ops.ensure_envelope(obj)
    bpy.context.view_layer.update()
    ball = env.data.elements.new(type='BALL')
    front = 0.62 * half
    surface = 0.09                        # the carved ball's radius, its centre 5 cm in front of the skin:
    ball.co = env.matrix_world.inverted() @ Vector((0.0, front + 0.05, 0.05))     # 4 cm deep, 15 cm across
    ball.radius = surface / math.sqrt(1.0 - (env.data.threshold / ball.stiffness) ** (1.0 / 3.0))
    scene = still_scene.setup(size, (0.12, 0.48, 0.16), (0.0, front, 0.045))
    scene.camera.data.clip_start = 0.01
    return obj, scene


def side_by_side(paths, out):
    """The stills left to right, 4 pixels of the background apart, as one PNG."""
    import bpy
    import numpy as np
    images = [bpy.data.images.load(p) for p in paths]
    w, h = images[0].size
    pixels = [np.array(im.pixels[:], np.float32).reshape(h, w, 4) for im in images]
    gap = np.tile(np.array([0.02, 0.02, 0.025, 1.0], np.float32), (h, 4, 1))
    joined = np.concatenate([pixels[0], gap, pixels[1]], axis=1)
    result = bpy.data.images.new("side_by_side", joined.shape[1], h, alpha=True)
    result.pixels.foreach_set(joined.ravel())
    result.filepath_raw, result.file_format = out, 'PNG'
    result.save()


def main():
    args = still_scene.parse_args(__doc__, "cut_normals.png", (360, 300))
    still_scene.load_addon()
    obj, scene = build_scene(args.size)
    folder = tempfile.mkdtemp()
    stills = []
    for on in (False, True):
        obj.data.mida.envelope_consistent_normals = on
        stills.append(os.path.join(folder, f"normals_{'on' if on else 'off'}.png"))
        still_scene.render_still(scene, stills[-1])
    side_by_side(stills, args.out)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
