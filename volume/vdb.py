"""Read and write scalar VDB grids as dense numpy arrays, in physical units.

The openvdb module is Blender's bundled one; callers pass it in (see
`bundled_openvdb` in the Blender-facing code) so this module stays importable
without Blender.
"""

from dataclasses import dataclass
import os
import struct

import numpy as np

from . import safe_write
from .orientation import grid_axes

FLOAT_GRID_TYPES = ("float", "double", "half")
INTEGER_GRID_TYPES = ("int32", "int64")     # read as float32 (exact up to 2^24)
SCALAR_GRID_TYPES = FLOAT_GRID_TYPES + INTEGER_GRID_TYPES
UNKNOWN_MODALITY = "unknown"     # what write_scan stores for a scan without one


class VolumeLoadError(Exception):
    """A volume that cannot be rendered; the message is shown to the user."""


@dataclass
class DenseGrid:
    name: str
    values: np.ndarray          # float32, shape (ni, nj, nk), indexed [i, j, k]
    index_to_object: np.ndarray  # 4x4: voxel index (centre of voxel ijk at ijk) -> object space
    value_min: float
    value_max: float
    owner: object = None        # keeps alive the buffer `values` may be a view of
    reduction: int = 1          # > 1: values are block means of reduction^3 voxels of the file
    full_shape: tuple = None    # the grid's shape in the file

    @property
    def shape(self):
        return self.values.shape

    @property
    def voxel_size(self):
        """Length of the index axes in object space (before matrix_world)."""
        return np.linalg.norm(self.index_to_object[:3, :3], axis=0)


def grid_metadata(openvdb, path):
    """The header of each grid in the file (name, type, transform, metadata), without voxels."""
    try:
        return openvdb.readAllGridMetadata(path)
    except Exception as exc:  # openvdb raises plain RuntimeError/IOError
        raise VolumeLoadError(f"cannot read VDB file {path!r}: {exc}") from None


def name_types(metas):
    """(name, value type) of each grid header."""
    return [(m.name, _value_type(m)) for m in metas]


def grid_names(openvdb, path):
    """(name, value type) of each grid in the file, without loading voxels."""
    return name_types(grid_metadata(openvdb, path))


def _value_type(grid):
    vt = getattr(grid, "valueTypeName", "")
    return vt() if callable(vt) else vt


def _not_scalar(name, vtype):
    return VolumeLoadError(f"grid {name!r} holds {vtype} values; MIDA renders grids of one number a voxel "
                           f"({', '.join(SCALAR_GRID_TYPES)})")


def choose_grid(names, wanted=""):
    """The grid to render: `wanted` by name, else the first floating-point grid, else the first
    integer one."""
    if not names:
        raise VolumeLoadError("the file contains no grids")
    if wanted:
        for name, vtype in names:
            if name == wanted:
                if vtype not in SCALAR_GRID_TYPES:
                    raise _not_scalar(name, vtype)
                return name
        raise VolumeLoadError(f"no grid named {wanted!r} (the file has {', '.join(n for n, _ in names)})")
    for types in (FLOAT_GRID_TYPES, INTEGER_GRID_TYPES):
        for name, vtype in names:
            if vtype in types:
                return name
    listed = ", ".join(f"{n} ({t})" for n, t in names)
    raise VolumeLoadError(f"no grid of one number a voxel in the file ({', '.join(SCALAR_GRID_TYPES)}): {listed}")


def scan_metadata(openvdb, path, wanted_grid=""):
    """(modality, units) that an import wrote into the chosen grid's metadata (write_scan), so a
    scene built from the .vdb gets the look the import's .blend gets; ('', '') for a VDB made
    elsewhere or one that does not read (the render reports that). Header only, no voxels."""
    try:
        metas = openvdb.readAllGridMetadata(path)
        name = choose_grid(name_types(metas), wanted_grid)
        meta = dict(next(m for m in metas if m.name == name).metadata)
    except Exception:       # openvdb raises plain RuntimeError/IOError; VolumeLoadError
        return "", ""

    def text(key):
        value = meta.get(key, "")
        value = value if isinstance(value, str) else ""
        return value if len(value) <= 64 and value.isprintable() else ""
    modality = text("modality")
    return ("" if modality == UNKNOWN_MODALITY else modality), text("units")


def index_to_object_matrix(transform):
    """4x4 matrix of a linear openvdb Transform (index space -> VDB world = Blender object space)."""
    if not transform.isLinear:
        raise VolumeLoadError("grid has a non-linear (frustum) transform, which is not supported")
    origin = np.asarray(transform.indexToWorld((0.0, 0.0, 0.0)), dtype=np.float64)
    m = np.eye(4)
    for axis in range(3):
        unit = [0.0, 0.0, 0.0]
        unit[axis] = 1.0
        m[:3, axis] = np.asarray(transform.indexToWorld(unit), dtype=np.float64) - origin
    m[:3, 3] = origin
    # a corrupt or hostile file: the renderer inverts this matrix and marches through it
    if not np.all(np.isfinite(m)):
        raise VolumeLoadError("grid has a non-finite transform (voxel size or position is inf or nan)")
    if abs(np.linalg.det(m[:3, :3])) < 1e-300:
        raise VolumeLoadError("grid has a degenerate transform (zero voxel size)")
    return m


SLAB = 32     # i-planes per copy; a multiple of the leaf size (8) so whole leaves are freed
TRANSPOSE_BLOCK = 8     # k-planes per copy of a slab whose k axis is not the fastest in memory


def _release_freed_memory():
    """Return freed heap pages to the OS (glibc); a no-op elsewhere."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def reduced_shape(shape, factor):
    return tuple(-(-int(n) // factor) for n in shape)


def block_mean(block, factor):
    """Means of factor^3 blocks; the array is padded with its edge values to whole blocks."""
    if factor == 1:
        return block
    pad = [(0, -n % factor) for n in block.shape]
    if any(p for _, p in pad):
        block = np.pad(block, pad, mode="edge")
    a, b, c = (n // factor for n in block.shape)
    return block.reshape(a, factor, b, factor, c, factor).mean(axis=(1, 3, 5), dtype=np.float32)


def _copy_slabs(grid, values, lo, hi, is_double, factor=1):
    """Copy the grid into values slab by slab (block means when factor > 1), freeing
    each slab's leaves once copied, so the grid and the dense array never coexist in full."""
    ni = int(hi[0]) - int(lo[0]) + 1
    full_jk = tuple(int(b) - int(a) + 1 for a, b in zip(lo[1:], hi[1:]))
    background = grid.background
    step = max(1, SLAB // factor) * factor
    for i0 in range(0, ni, step):
        i1 = min(ni, i0 + step)
        ijk = (int(lo[0]) + i0, int(lo[1]), int(lo[2]))
        if factor == 1 and not is_double:
            grid.copyToArray(values[i0:i1], ijk=ijk)
        else:
            # openvdb copies into an array of the grid's own type only
            tmp = np.empty((i1 - i0,) + full_jk, dtype=np.float64 if is_double else np.float32)
            grid.copyToArray(tmp, ijk=ijk)
            values[i0 // factor:-(-i1 // factor)] = block_mean(tmp, factor)
            del tmp
        # an inactive constant fill replaces the copied leaves by tiles, which frees them
        grid.fill(ijk, (int(lo[0]) + i1 - 1, int(hi[1]), int(hi[2])), background, False)
        _release_freed_memory()


def read_dense(openvdb, path, wanted_grid="", allocate=None, reduction=None):
    """Load one scalar grid as a dense float32 array.

    The dense box is the grid's leaf-node bounding box, the same box Blender
    draws for a Volume object, so the render and the bounds agree.
    `allocate(count)` returns (1-D float32 array, owner) to fill; by default
    a numpy array. The engine passes a GPU buffer so the voxels are held once.
    `reduction(shape) -> int` may ask for a downsampled copy (block means of
    factor^3 voxels) of a grid too large to render at full resolution.
    """
    if not os.path.isfile(path):
        raise VolumeLoadError(f"volume file not found: {path!r}")
    name = choose_grid(grid_names(openvdb, path), wanted_grid)
    try:
        grid = openvdb.read(path, name)
    except Exception as exc:
        raise VolumeLoadError(f"cannot read grid {name!r} from {path!r}: {exc}") from None
    vtype = _value_type(grid)
    if vtype not in SCALAR_GRID_TYPES:
        raise _not_scalar(name, vtype)
    background = float(grid.background)
    if grid.empty():
        raise VolumeLoadError(f"grid {name!r} is empty: no active voxels (every voxel holds its background "
                              f"{background:g})")
    index_to_object = index_to_object_matrix(grid.transform)
    lo, hi = grid.evalLeafBoundingBox()
    full_shape = tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi))
    far = np.abs(index_to_object[:3, :3]) @ (np.abs(lo) + np.asarray(full_shape)) + np.abs(index_to_object[:3, 3])
    if not np.all(np.isfinite(far)):
        raise VolumeLoadError(f"grid {name!r} has a transform that puts its voxels at infinity")
    factor = max(1, int(reduction(full_shape))) if reduction is not None else 1
    shape = reduced_shape(full_shape, factor)
    count = shape[0] * shape[1] * shape[2]
    if allocate is None:
        flat, owner = np.empty(count, dtype=np.float32), None
    else:
        flat, owner = allocate(count)
    values = flat.reshape(shape)
    _copy_slabs(grid, values, lo, hi, vtype == "double", factor)
    del grid
    offset = np.eye(4)
    offset[:3, 3] = lo
    # a reduced voxel n is the mean of file voxels factor*n .. factor*n + factor-1: its centre
    offset[:3, :3] *= factor
    offset[:3, 3] += (factor - 1) / 2.0
    vmin, vmax = float(values.min()), float(values.max())
    if not (np.isfinite(vmin) and np.isfinite(vmax)):
        finite = values[np.isfinite(values)]
        # the voxels outside the active ones (the padding to whole leaves) hold the background:
        # a grid whose active voxels are all inf or nan would otherwise render its padding
        if finite.size == 0 or not np.any(finite != background):
            raise VolumeLoadError(f"grid {name!r} holds no finite values"
                                  + (f" other than its background {background:g}" if finite.size else ""))
        np.nan_to_num(values, copy=False, nan=float(finite.min()),
                      posinf=float(finite.max()), neginf=float(finite.min()))
        vmin, vmax = float(values.min()), float(values.max())
    return DenseGrid(name, values, index_to_object @ offset, vmin, vmax, owner, factor, full_shape)


def write_dense(openvdb, path, values, voxel_size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0),
                name="density", metadata=None, save_as_half=False, background=0.0, if_exists="OVERWRITE"):
    """Write a dense [i, j, k] array as a FloatGrid with an axis-aligned linear transform.
    Like numpy.save it replaces an existing file by default (atomically, once verified)."""
    index_to_world = np.diag([*voxel_size, 1.0]).astype(float)
    index_to_world[:3, 3] = origin
    return write_grid(openvdb, path, values, index_to_world, name, metadata, save_as_half, background,
                      if_exists=if_exists)


def _float_slab(values, i0):
    """values[i0:i0 + SLAB] as a C-ordered float32 array. Where k is not the fastest axis in memory (a
    NIfTI's or a label map's Fortran order) it is copied a few k-planes at a time: numpy's plain copy of
    such a view strides through the whole slab for every voxel, 6x as long (0.8 s against 0.14 s for
    a 512 x 512 x 300 uint8 map)."""
    view = values[i0:i0 + SLAB]
    if view.strides[-1] == view.itemsize or min(view.shape) == 0:
        return np.ascontiguousarray(view, dtype=np.float32)
    slab = np.empty(view.shape, np.float32)
    for k0 in range(0, view.shape[2], TRANSPOSE_BLOCK):
        slab[:, :, k0:k0 + TRANSPOSE_BLOCK] = view[:, :, k0:k0 + TRANSPOSE_BLOCK]
    return slab


def _dense_to_grid(openvdb, values, background, progress):
    grid = openvdb.FloatGrid(float(background))
    ni = values.shape[0]
    for i0 in range(0, ni, SLAB):
        slab = _float_slab(values, i0)
        grid.copyFromArray(slab, ijk=(i0, 0, 0), tolerance=0.0)
        del slab
        if progress is not None:
            progress(min(ni, i0 + SLAB), ni)
    return grid


def _grid_summary(grid):
    """What a read-back must reproduce: name, active voxel count and bounding box."""
    count = int(grid.activeVoxelCount())
    box = tuple(map(tuple, grid.evalActiveVoxelBoundingBox())) if count else None
    return grid.name, count, box


VDB_MAGIC = 0x56444220
MIN_VDB_VERSION = 222           # file format with the 36-character UUID and grid offsets


def _exact(f, n):
    data = f.read(n)
    if len(data) != n:
        raise VolumeLoadError("the file ends inside its header")
    return data


def _skip_string(f):
    (n,) = struct.unpack("<I", _exact(f, 4))
    if n > 1 << 20:
        raise VolumeLoadError("the file's header is corrupt")
    _exact(f, n)


def check_complete(path):
    """Raise VolumeLoadError unless the file holds every grid its header promises.

    openvdb records in each grid's descriptor where the grid's data ends (written after the
    data), and the next descriptor starts there; the last grid ends at the end of the file.
    A write cut short (a full disk, which openvdb does not report) leaves a shorter file or
    unwritten offsets. Reads only the header and the descriptors, not the voxels."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        magic, version = struct.unpack("<qI", _exact(f, 12))
        if magic != VDB_MAGIC or version < MIN_VDB_VERSION:
            raise VolumeLoadError("not a VDB file of a known version")
        _exact(f, 8)                                # library version
        if not _exact(f, 1)[0]:
            raise VolumeLoadError("the file has no grid offsets")
        _exact(f, 36)                               # UUID
        (entries,) = struct.unpack("<I", _exact(f, 4))
        for _ in range(entries):                    # file metadata: name, type, sized value
            _skip_string(f)
            _skip_string(f)
            (n,) = struct.unpack("<I", _exact(f, 4))
            _exact(f, n)
        (grids,) = struct.unpack("<I", _exact(f, 4))
        start = f.tell()
        for index in range(grids):
            f.seek(start)
            for _ in range(3):                      # name, type, instance parent
                _skip_string(f)
            grid_pos, block_pos, end_pos = struct.unpack("<qqq", _exact(f, 24))
            if not f.tell() <= grid_pos <= block_pos <= end_pos <= size:
                raise VolumeLoadError(f"grid {index + 1} of {grids} is cut short ({size} bytes in the file)")
            start = end_pos
        if start != size:
            raise VolumeLoadError(f"the grids end at byte {start}, the file has {size}")


def verify_written(openvdb, path, expected):
    """Check a file just written against `expected` (_grid_summary of the grid written); raises
    VolumeLoadError naming the difference. openvdb does not report failed writes (a full disk
    leaves a truncated file whose metadata still reads), so completeness is checked from the
    grid offsets (check_complete) and the content from the metadata openvdb stores per grid
    (active voxel count and bounding box): no voxel is read back."""
    check_complete(path)
    metas = openvdb.readAllGridMetadata(path)
    if [m.name for m in metas] != [expected[0]]:
        raise VolumeLoadError(f"expected the one grid {expected[0]!r}, found {len(metas)}")
    meta = dict(metas[0].metadata)
    count = int(meta.get("file_voxel_count", -1))
    box = (tuple(meta["file_bbox_min"]), tuple(meta["file_bbox_max"])) if count > 0 else None
    got = (metas[0].name, count, box)
    if got != expected:
        raise VolumeLoadError(f"grid {expected[0]!r} has {got[1]} active voxels in {got[2]}, "
                              f"expected {expected[1]} in {expected[2]}")


def write_grid(openvdb, path, values, index_to_world, name="density", metadata=None,
               save_as_half=False, background=0.0, progress=None, if_exists="ERROR"):
    """Write a dense [i, j, k] array (any strides) as a FloatGrid with a linear transform;
    returns the path written (with if_exists='RENAME', the numbered name taken).

    `index_to_world` is the 4x4 matrix (column vectors) from voxel index to VDB
    world space. Voxels equal to `background` are stored as inactive (sparse),
    as VDB does; they read back with the same value inside the grid's leaf
    bounding box. The array goes to openvdb in slabs along axis 0: a slab of a
    C-contiguous array is passed as it is (no copy), any other is copied slab by
    slab, so no full-size contiguous copy is made. Pass arrays in memory order
    (orientation.memory_order) to avoid the copies. `progress(done, total)` is
    called per slab and may raise to cancel.

    The file is written whole or not at all (safe_write.write_file): an exclusive
    temporary file, read back and compared before it takes its name; an existing
    file is replaced only with if_exists='OVERWRITE'. Failures raise
    safe_write.WriteError with one line."""
    held = [_dense_to_grid(openvdb, values, background, progress)]
    grid = held[0]
    grid.name = name
    # openvdb takes the matrix for row vectors: the transpose of ours
    grid.transform = openvdb.createLinearTransform(np.asarray(index_to_world, dtype=float).T.tolist())
    grid.saveFloatAsHalf = bool(save_as_half)
    for key, value in (metadata or {}).items():
        grid[key] = value
    expected = _grid_summary(grid)
    del grid

    def write(target):
        openvdb.write(target, grids=held)
        held.clear()        # free the grid before the read-back loads its copy

    def verify(target):
        verify_written(openvdb, target, expected)

    try:
        return safe_write.write_file(path, write, verify, if_exists)
    except (OSError, RuntimeError, ValueError) as exc:  # openvdb raises plain RuntimeError/IOError
        raise safe_write.WriteError(f"cannot write {path}: {exc}") from None
    finally:
        held.clear()


def write_scan(openvdb, path, scan, name="density", metadata=None, progress=None, background=None,
               if_exists="ERROR"):
    """Write an imported Scan: the voxels on orientation.grid_axes (memory order, a
    view, so each slab is a contiguous piece of the reader's buffer, or that piece with
    its planes in reverse order where the grid would otherwise be left-handed), the grid transform
    mapping those axes to patient LPS millimetres (permutation, reversals and
    obliquity included; determinant positive), and the scan's metadata.

    The background (the value of every voxel outside the active ones, including the
    padding of VDB's 8^3 leaves around the scan) is the scan's minimum: the darkest
    value (air, or the scanner's padding) rather than 0, which in HU is soft tissue.
    Voxels at the minimum are stored sparse."""
    values, index_to_patient = grid_axes(scan.values, scan.index_to_patient)
    if background is None:
        background = float(scan.values.min())
    meta = {
        "modality": scan.modality or UNKNOWN_MODALITY,
        "units": scan.units,
        "spacing_mm": tuple(float(s) for s in np.linalg.norm(index_to_patient[:3, :3], axis=0)),
        "patient_space": "LPS (mm)",
        "grid_shape": tuple(int(n) for n in values.shape),     # the scan's box (label maps pair with it)
        "source": os.path.basename(os.path.normpath(scan.source)),
        "description": scan.description,
    }
    meta.update(metadata or {})
    return write_grid(openvdb, path, values, index_to_patient, name, meta, progress=progress,
                      background=background, if_exists=if_exists)
