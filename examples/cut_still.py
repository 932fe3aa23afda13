"""A CT-like phantom cut open by a plane with a grey cap, and a sphere cutter: docs/images/cutters_cap.png.

    .venv/bin/python examples/cut_still.py [OUT.png] [--size 480 360]

The 128^3 phantom of bench/phantom.py (HU + 1024: skin, fat, organs, lungs, ribs, spine, skull, contrast
vessels) shown as bone and vessels (MIDA, gamma -0.3), cut by a tilted plane through the chest and
head: the cap draws the cut face with a soft-tissue window (level 1060, width 400: organs grey, bone
white, the lungs below the window left open), and a capped sphere at the right hip hides what lies in it.
"""

import math

import still_scene


def main():
    args = still_scene.parse_args(__doc__, "cutters_cap.png", (480, 360))
    import bpy
    still_scene.load_addon()
    from mida_paint.operators import cutter_ops
    obj = still_scene.phantom_object("Phantom", 128, 0.02)
    volume = obj.data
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
    still_scene.render_still(scene, args.out)


if __name__ == "__main__":
    main()
