"""Scripting MIDA Paint: a keyframed fly into the white matter of the demo scan.

    .venv/bin/python examples/api_example.py [VOLUME.vdb] [OUT_DIR] [FRAMES] [SIZE]

Inside Blender (extension installed) the part after "load the add-on" runs as is.
"""

import os
import sys

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
volume_path = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "out", "mni_t1.vdb")
out_dir = sys.argv[2] if len(sys.argv) > 2 else os.path.join(ROOT, "out", "api_example")
frames = int(sys.argv[3]) if len(sys.argv) > 3 else 48
size = int(sys.argv[4]) if len(sys.argv) > 4 else 400

# load the add-on from this repository (not needed inside Blender)
sys.path.insert(0, os.path.join(ROOT, "tools"))
import mida_cli  # noqa: E402
mida_cli.load_addon().register()

from mida_paint.operators import cli  # noqa: E402  (in Blender: bl_ext.user_default.mida_paint)

obj = cli.new_volume_scene(volume_path)
settings = obj.data.mida
style = settings.outside
style.range_low, style.range_high = 90.0, 220.0
style.base_color = (0.95, 0.62, 0.52)
style.gamma = -0.6            # setting a range chose it: the histogram default no longer applies
cli.place_orbit_camera(obj, azimuth=30.0, elevation=15.0)

scene = bpy.context.scene
scene.render.resolution_x = scene.render.resolution_y = size
for frame, low in ((1, 90.0), (frames, 180.0)):
    style.range_low = low
    style.keyframe_insert("range_low", frame=frame)
scene.frame_start, scene.frame_end = 1, frames
scene.render.filepath = os.path.join(out_dir, "peel_####")
scene.render.image_settings.file_format = 'PNG'
bpy.ops.render.render(animation=True)
print(f"rendered {frames} frames to {out_dir}")
