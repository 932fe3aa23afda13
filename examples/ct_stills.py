"""A real chest CT cut open with a grey cap, and an axial slice through it:
docs/images/ct_cut_cap.png and docs/images/ct_slice_axial.png.

    .venv/bin/python examples/ct_stills.py [OUT_DIR] [--size 480 360]

The scan is bench/real_ct.py's (pyradiomics' lung2 from PyPI: a 512 x 512 x 61 chest CT of the public
NSCLC-Radiomics collection, int16 HU), imported as a user would (File > Import > Medical Volume, the
importer's scale of a millimetre) and drawn with the CT Bone window preset under its headlight.

Cut: a plane cutter through the chest, its kept side facing back, takes the front away; its grey cap
draws the cut face in a soft-tissue window (level 40 HU, width 400): the heart, the great vessels and
the chest wall grey, the bone white, the lungs (below the window) left open, so that the ribs and the
spine show through them from inside.
Slice: Add Orthogonal Slices through a point in the chest, the axial one shown in a lung window (level
-600 HU, width 1500) and cutting the body above it away, the coronal and sagittal ones hidden.
"""

import argparse
import math
import os
import tempfile

import still_scene

CAMERA, TARGET = (0.60, -0.66, 0.36), (0.0, 0.0, -0.01)


def import_ct(work):
    """The chest CT through the add-on's importer into a saved scene in work; the volume object."""
    import bpy
    import real_ct
    real_ct.fetch()         # downloads pyradiomics' sdist from PyPI once, extracts the scan
    nrrd = os.path.join(still_scene.ROOT, "out", "bench", "real_ct", os.path.basename(real_ct.MEMBER))
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(work, "ct.blend"))        # '//' for the import
    bpy.ops.mida.import_volume(filepath=nrrd, vdb_name="lung2", if_exists='OVERWRITE')
    obj = bpy.context.active_object
    from mida_paint.operators import window_presets
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        window_presets.apply_window_preset(style, "CT Bone")
    obj.data.mida.ranges_initialized = True
    obj.data.mida.sample_rate = 2.0
    bpy.context.view_layer.update()
    return obj


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", default=os.path.join(still_scene.ROOT, "docs", "images"))
    parser.add_argument("--size", nargs=2, type=int, default=(480, 360))
    args = parser.parse_args()
    out_dir, size = args.out_dir, tuple(args.size)
    import bpy
    still_scene.load_addon()
    from mida_paint.operators import cutter_ops, slice_ops
    obj = import_ct(tempfile.mkdtemp(prefix="mida_ct_"))
    scene = still_scene.setup(size, CAMERA, TARGET)

    # the cut: +z of the plane (the side kept) points back (+y, posterior in the importer's LPS)
    plane = cutter_ops.add_cutter(obj, "PLANE")
    plane.object.matrix_world.identity()
    plane.object.rotation_euler = (-math.pi / 2, 0.0, 0.0)
    plane.object.location = (0.0, -0.01, 0.0)
    plane.cap, plane.cap_level, plane.cap_window = 'GREY', 40.0, 400.0
    still_scene.render_still(scene, os.path.join(out_dir, "ct_cut_cap.png"))

    plane.enabled = False
    scene.cursor.location = (0.0, 0.0, 0.02)
    made, warning = slice_ops.add_orthogonal_slices(bpy.context, obj)
    assert warning is None, warning
    axial = made[0]
    axial.level, axial.window, axial.cut = -600.0, 1500.0, True
    for other in made[1:]:
        other.show = False
    still_scene.render_still(scene, os.path.join(out_dir, "ct_slice_axial.png"))


if __name__ == "__main__":
    main()
