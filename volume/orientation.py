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

Override. A file whose header gets its axes wrong (a non-anatomical space, slices
stored in reverse) is corrected by an orientation override (`parse_override`,
`apply_override`; docs/importing.md, "Orientation override"): three letters that
say which way the index axes i, j, k point in the patient.
"""

import numpy as np

from .importers import ScanImportError

DEFAULT_UNITS_PER_MM = 0.001

# The letter of each LPS axis, for its negative and positive direction.
AXIS_LETTERS = (("R", "L"), ("A", "P"), ("I", "S"))
LETTER_AXES = {letter: (axis, sign) for axis, pair in enumerate(AXIS_LETTERS) for sign, letter in zip((-1, 1), pair)}
LETTER_NAMES = {"L": "left", "R": "right", "P": "posterior", "A": "anterior", "S": "superior", "I": "inferior"}
OVERRIDE_HELP = ("give three letters, where index axes i, j, k point: one each of L/R, P/A and S/I "
                 "(e.g. LPS, RAS, LPI)")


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


def _quoted(spec):
    """The spec for a message: quoted when short and printable, else only its length."""
    if len(spec) <= 16 and spec.isascii() and spec.isprintable():
        return f"'{spec}'"
    return f"of {len(spec)} characters"


def parse_override(spec):
    """The override's axes, ((patient axis, sign) for i, j, k), or None for "" (the file's own).

    `spec` is three letters, case-insensitive: the patient direction index axis i, j, k
    points to (nibabel's axis codes, "RAS" = i towards Right, j Anterior, k Superior;
    not ITK's older from-codes). Anything else raises ScanImportError with one line."""
    if spec is None:
        return None
    if not isinstance(spec, str):
        raise ScanImportError(f"orientation override must be text, not {type(spec).__name__}; {OVERRIDE_HELP}")
    code = spec.strip().upper()
    if not code:
        return None
    if len(code) != 3 or any(c not in LETTER_AXES for c in code):
        raise ScanImportError(f"orientation override {_quoted(spec.strip())} is not valid: {OVERRIDE_HELP}")
    axes = tuple(LETTER_AXES[c] for c in code)
    if len({axis for axis, _sign in axes}) != 3:
        raise ScanImportError(f"orientation override {_quoted(spec.strip())} names one patient axis twice: "
                              f"{OVERRIDE_HELP}")
    return axes


def _nearest_axes(index_to_patient):
    """(patient axis, sign) each index axis points along most nearly (nibabel's
    io_orientation: a tilt or shear of the axes is looked through)."""
    from nibabel.orientations import io_orientation
    return [(int(axis), 1 if sign > 0 else -1)
            for axis, sign in io_orientation(np.asarray(index_to_patient, dtype=np.float64))]


def axis_codes(index_to_patient):
    """The patient direction each index axis points to most nearly, e.g. "LPS"."""
    return "".join(AXIS_LETTERS[axis][sign > 0] for axis, sign in _nearest_axes(index_to_patient))


def override_matrix(index_to_patient, shape, spec):
    """index_to_patient with its patient axes swapped and mirrored about the volume's centre
    so that index axes i, j, k point as `spec` says (the file's tilt and spacing are kept).

    The signed permutation P maps the patient axis each index axis points to now to the
    one the spec names; the new matrix is P applied about the patient centre of the voxel
    box, so the centre stays and the first voxel (the origin) moves where an axis reverses."""
    m = np.asarray(index_to_patient, dtype=np.float64)
    target = parse_override(spec)
    if target is None:
        return m.copy()
    p = np.zeros((3, 3))
    for (now, now_sign), (axis, sign) in zip(_nearest_axes(m), target):
        p[axis, now] = now_sign * sign
    centre = patient_centre(m, shape)
    out = np.eye(4)
    out[:3, :3] = p @ m[:3, :3]
    out[:3, 3] = centre - p @ (centre - m[:3, 3])
    return out


def apply_override(scan, spec):
    """Apply an orientation override (parse_override) to a Scan in place and say so in its
    warnings; "" leaves it as it is. Only the geometry changes: the voxels stay in the
    reader's buffer (vdb.write_scan's grid_axes makes the grid right-handed as always)."""
    if parse_override(spec) is None:
        return scan
    code = spec.strip().upper()
    before = axis_codes(scan.index_to_patient)
    if before == code:
        scan.warnings.append(f"orientation override {code} is the file's own orientation; nothing was changed")
        return scan
    scan.index_to_patient = override_matrix(scan.index_to_patient, scan.shape, code)
    scan.warnings.append(
        f"orientation override {code}: index axes i, j, k now point to the patient's {_names(code)} "
        f"(the file had {before}: {_names(before)}); the volume keeps its centre and voxel spacing")
    return scan


def _names(code):
    return ", ".join(LETTER_NAMES[c] for c in code)
