"""Patient geometry -> Blender geometry: the documented mapping rules.

Axes. Patient coordinates are DICOM's LPS (+x towards the patient's Left, +y
Posterior, +z Superior). Blender's axes take them as they are: +X = Left,
+Y = Posterior, +Z = Superior. In Blender's Front view (looking along +Y) the
patient faces you, nose towards -Y, with their left on your right, the way an
anterior radiograph is shown; Top view looks down onto the head. NIfTI (RAS)
is converted to LPS by its reader, so DICOM, NIfTI and NRRD of the same scan
land the same way round.

Scale. Millimetres are multiplied by `units_per_mm` (default 0.001: one
Blender unit is one metre, Blender's own metric default, so a head is about
0.2 units tall). The user can set another factor on import.

Position. The VDB keeps the scanner's coordinates (its grid transform maps
voxels to LPS millimetres, orientation included; its index axes follow the
voxels' memory order, see `memory_order`), so several scans of one
patient stay registered. The object's matrix scales millimetres to units
and, unless the scanner position is kept, moves the volume's centre to a
chosen point (the 3D cursor).
"""

import numpy as np

DEFAULT_UNITS_PER_MM = 0.001


def permute_axes(values, index_to_patient, perm, flips):
    """A view of `values` whose index axis a is old axis perm[a], reversed where flips[a]
    (no copy), and its index -> patient matrix (every voxel keeps its patient position)."""
    view = np.transpose(values, perm)
    new_to_old = np.zeros((4, 4))
    new_to_old[3, 3] = 1.0
    for a, old in enumerate(perm):
        if flips[a]:
            new_to_old[old, a] = -1.0
            new_to_old[old, 3] = view.shape[a] - 1
        else:
            new_to_old[old, a] = 1.0
    view = view[tuple(slice(None, None, -1) if f else slice(None) for f in flips)]
    return view, np.asarray(index_to_patient, dtype=np.float64) @ new_to_old


def memory_order(values, index_to_patient):
    """`values` on the axes of its memory order, slowest first, every stride positive (a
    view, no copy; C-contiguous when the buffer is), and its index -> patient matrix.

    The VDB is written on these axes (vdb.write_scan), so filling the grid reads the
    reader's buffer front to back whatever order the reader filled it in (DICOM:
    slice-major, so the VDB's x axis runs along the slice normal); the grid transform
    carries the permutation and any reversal, so every voxel stays at its patient position."""
    strides = values.strides
    perm = tuple(sorted(range(values.ndim), key=lambda a: -abs(strides[a])))  # stable on ties
    flips = tuple(strides[a] < 0 for a in perm)
    return permute_axes(values, index_to_patient, perm, flips)


def grid_axes(values, index_to_patient):
    """The axes a scan's VDB is written on: memory order (no transpose), with the slowest
    axis reversed where that order would make the grid left-handed, as VDB tools expect
    right-handed transforms (that reversal costs a plane-order copy of each slab)."""
    values, index_to_patient = memory_order(values, index_to_patient)
    if np.linalg.det(index_to_patient[:3, :3]) < 0:
        values, index_to_patient = permute_axes(values, index_to_patient, (0, 1, 2), (True, False, False))
    return values, index_to_patient


def patient_centre(index_to_patient, shape):
    """The patient position of the centre of the voxel box."""
    centre = (np.asarray(shape, dtype=np.float64) - 1.0) / 2.0
    return (np.asarray(index_to_patient, dtype=np.float64) @ np.append(centre, 1.0))[:3]


def object_matrix(index_to_patient, shape, units_per_mm=DEFAULT_UNITS_PER_MM,
                  keep_position=False, target=(0.0, 0.0, 0.0)):
    """matrix_world of the Volume object whose VDB transform is index -> LPS millimetres."""
    m = np.diag([units_per_mm] * 3 + [1.0])
    if not keep_position:
        m[:3, 3] = np.asarray(target, dtype=np.float64) - units_per_mm * patient_centre(index_to_patient, shape)
    return m
