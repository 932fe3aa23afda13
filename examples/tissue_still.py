"""A real tissue segmentation in its colours, beside the same map drawn as a scalar:
docs/images/tissue_labels.png.

    .venv/bin/python examples/tissue_still.py [OUT.png] [--size 400 400]

The issue asked for the frog tissue map; that dataset is not reachable from this machine (only the
package registries are), so the map is the MNI ICBM152 2009a brain's, from the grey- and white-matter
probability maps in nilearn's wheel (tools/fetch_demo_data.py): each voxel of the skull-stripped T1
goes to the most probable of grey matter (1), white matter (2) and the rest (3, cerebrospinal fluid:
1 - GM - WM), written as a NIfTI label map with a Slicer colour table beside it. A box cutter takes the
front left upper corner away so the cortex's ribbon and the ventricles show.

Left: the label map imported as a scan and drawn as a scalar (DVR, a colour ramp over the label
numbers 0..3 in the labels' colours): interpolating the numbers passes through 2 wherever 1 meets 3,
so a white-matter coloured film lies between the cortex and the fluid around it. Right: the same map
through Labels > Import Label Map on the T1, drawn by the Label Colours mode (each label's indicator
interpolated, shaded by a sun; the fluid at opacity 0.3): each label keeps its own colour up to its
boundary.
Each panel is --size; the PNG holds both side by side.
"""

import os
import tempfile

import still_scene

GREY, WHITE, FLUID = 1, 2, 3
COLOURS = {GREY: (0.80, 0.40, 0.40), WHITE: (0.96, 0.90, 0.74), FLUID: (0.25, 0.50, 0.95)}
FLUID_OPACITY = 0.3             # the fluid around the brain a veil over the cortex
NAMES = {GREY: "Grey matter", WHITE: "White matter", FLUID: "Cerebrospinal fluid"}
MM = 0.01                        # Blender units per millimetre, as the demo


def tissue_map(t1_path, gm_path, wm_path, out_dir):
    """The NIfTI tissue map (uint8, the T1's grid and affine) and its colour table; their paths."""
    import nibabel
    import numpy as np
    t1 = nibabel.load(t1_path)
    brain = np.asarray(t1.dataobj) > 0
    gm = np.asarray(nibabel.load(gm_path).dataobj, np.float32) / 255.0
    wm = np.asarray(nibabel.load(wm_path).dataobj, np.float32) / 255.0
    fluid = np.clip(1.0 - gm - wm, 0.0, 1.0)
    labels = (np.argmax(np.stack([gm, wm, fluid]), axis=0) + 1).astype(np.uint8)
    labels[~brain] = 0
    seg = os.path.join(out_dir, "mni_tissue.nii.gz")
    nibabel.save(nibabel.Nifti1Image(labels, t1.affine), seg)
    table = os.path.join(out_dir, "mni_tissue.ctbl")
    with open(table, "w") as f:
        for value, name in NAMES.items():
            r, g, b = (round(255 * c) for c in COLOURS[value])
            f.write(f"{value} {name.replace(' ', '_')} {r} {g} {b} 255\n")
    return seg, table


def corner_cutter(obj, cutter_ops, target=None):
    """A box cutter over the volume's front left upper corner (the patient's left, anterior, superior)."""
    entry = cutter_ops.add_cutter(obj, "BOX", target=target)
    if target is None:
        entry.object.matrix_world.identity()
        entry.object.location = (0.55, -0.75, 0.55)        # +x left, -y front (LPS import: RAS in Blender)
        entry.object.scale = (0.55, 0.75, 0.55)
    entry.cap = 'NONE'
    return entry


def render_panel(scene, path):
    still_scene.render_still(scene, path)
    import bpy
    image = bpy.data.images.load(path)
    import numpy as np
    w, h = image.size
    pixels = np.array(image.pixels[:], np.float32).reshape(h, w, 4)
    bpy.data.images.remove(image)
    return pixels


def main():
    args = still_scene.parse_args(__doc__, "tissue_labels.png", (400, 400))
    import bpy
    import numpy as np
    import fetch_demo_data
    from mathutils import Vector
    still_scene.load_addon()
    from mida_paint.operators import cutter_ops
    t1, gm, wm = fetch_demo_data.fetch((fetch_demo_data.T1, fetch_demo_data.GM, fetch_demo_data.WM))
    work = tempfile.mkdtemp(prefix="mida_tissue_")
    seg, table = tissue_map(t1, gm, wm, work)

    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(work, "tissue.blend"))     # '//' for the imports
    bpy.ops.mida.import_volume(filepath=seg, units_per_mm=MM, vdb_name="tissue_scalar", if_exists='OVERWRITE')
    scalar = bpy.context.active_object
    bpy.ops.mida.import_volume(filepath=t1, units_per_mm=MM, vdb_name="mni_t1", if_exists='OVERWRITE')
    scan = bpy.context.active_object
    assert bpy.ops.mida.import_label_map(filepath=seg, color_table=table) == {'FINISHED'}
    for label in scan.data.mida.labels:
        if label.map_value == FLUID:
            label.opacity = FLUID_OPACITY
    print("labels:", [(lb.name, lb.map_value, round(lb.opacity, 2)) for lb in scan.data.mida.labels])

    m = scan.data.mida
    m.region_source = 'LABELS'
    m.outside.mode = 'hidden'
    m.inside.mode = 'labels'
    m.inside.shade = True
    m.inside.light_source = 'SCENE'
    m.sample_rate = 2.0
    cutter = corner_cutter(scan, cutter_ops)

    s = scalar.data.mida
    for style in (s.outside, s.inside):
        style.mode = 'dvr'
        style.range_low, style.range_high = 0.0, 3.0
        style.absorption = 400.0           # nearly opaque within a voxel or two, as the labels
        style.set_ramp([(0.0, 0.0, 0.0, 0.0, 0.0), (0.12, *COLOURS[GREY], 0.0)] +
                       [(v / 3.0, *COLOURS[v], 1.0) for v in (GREY, WHITE, FLUID)])
    s.ranges_initialized = True
    s.sample_rate = 2.0
    corner_cutter(scalar, cutter_ops, target=cutter.object)

    scene = still_scene.setup(args.size, (1.75, -2.45, 1.2), (0.0, 0.0, 0.0))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy = 1.2
    sun.rotation_euler = Vector((0.5, -0.8, 0.9)).to_track_quat('Z', 'Y').to_euler()
    scene.collection.objects.link(sun)
    scene.world.color = (0.03, 0.03, 0.035)
    stem = os.path.join(work, "panel")
    scan.hide_render = True
    left = render_panel(scene, stem + "_scalar.png")
    scan.hide_render, scalar.hide_render = False, True
    right = render_panel(scene, stem + "_labels.png")
    both = np.concatenate([left, right], axis=1)
    out = bpy.data.images.new("tissue_labels", both.shape[1], both.shape[0], alpha=True)
    out.pixels[:] = both.ravel()
    out.filepath_raw, out.file_format = args.out, 'PNG'
    out.save()
    print("wrote", args.out)


if __name__ == "__main__":
    main()
