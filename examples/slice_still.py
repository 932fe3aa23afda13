"""An axial slice through a rendered CT-like phantom: docs/images/slice_axial.png.

    .venv/bin/python examples/slice_still.py [OUT.png] [--size 480 360]

The 128^3 phantom of bench/phantom.py (HU + 1024: skin, fat, organs, lungs, ribs, spine, vessels) drawn as
skin and bone (MIDA), with the three orthogonal slices through a point in the chest (Add Orthogonal
Slices): the axial one opaque with a soft-tissue window (level 1060, width 500) and cutting the body above
it away, its plane scaled to the body's outline, the coronal and sagittal ones hidden.
"""

import still_scene


def main():
    args = still_scene.parse_args(__doc__, "slice_axial.png", (480, 360))
    import bpy
    still_scene.load_addon()
    from mida_paint.operators import slice_ops
    obj = still_scene.phantom_object("Phantom", 128, 0.02)
    volume = obj.data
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
    still_scene.render_still(scene, args.out)


if __name__ == "__main__":
    main()
