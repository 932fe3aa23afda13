"""Headerless raw voxels (the raw-import dialog).

The layout comes from `ReadOptions.raw`: (ni, nj, nk) with i varying fastest in
the file, a numpy dtype name, the byte order, the voxel spacing in millimetres
and the bytes to skip before the voxels. The volume is placed axis-aligned in
patient LPS with its first voxel centre at the origin: index_to_patient = diag(spacing).
"""

import math
import os

import numpy as np

from . import Scan, ScanImportError, allocate_values, no_progress
from .references import require_memory
from .streams import (DTYPES, ByteStream, Segment, guarded, name_of, pick_time, repair_non_finite, require_volume,
                      stream_volume)


@guarded("raw binary")
def read(path, options, progress=no_progress):
    layout = options.raw
    name = name_of(path)
    try:
        shape = tuple(int(n) for n in layout.shape)
    except (TypeError, ValueError):
        raise ScanImportError(f"{name}: raw dimensions must be three whole numbers, got {layout.shape!r}") from None
    if len(shape) != 3 or min(shape) < 1:
        raise ScanImportError(f"{name}: set the raw volume's dimensions (three numbers of at least 1), "
                              f"got {layout.shape!r}")
    require_volume(shape, path)
    pick_time(options.time_index, 1, path)      # a raw layout is one volume: refuse a time point, not ignore it
    if layout.dtype not in DTYPES:
        raise ScanImportError(f"{name}: unsupported raw voxel type {layout.dtype!r}; use one of {', '.join(DTYPES)}")
    if layout.byte_order not in ("little", "big"):
        raise ScanImportError(f"{name}: byte order must be 'little' or 'big', got {layout.byte_order!r}")
    spacing = tuple(float(s) for s in layout.spacing)
    if len(spacing) != 3 or not all(math.isfinite(s) and s > 0 for s in spacing):
        raise ScanImportError(f"{name}: voxel spacing must be three positive numbers, got {layout.spacing!r}")
    header = int(layout.header_bytes)
    if header < 0:
        raise ScanImportError(f"{name}: the header offset cannot be negative ({header})")
    dtype = np.dtype(layout.dtype).newbyteorder("<" if layout.byte_order == "little" else ">")
    size = os.path.getsize(path)
    voxel_bytes = math.prod(shape) * dtype.itemsize
    needed = header + voxel_bytes
    if size < needed:
        raise ScanImportError(
            f"{name} is too small for the layout: {' x '.join(map(str, shape))} {layout.dtype} voxels after a "
            f"{header}-byte header need {needed} bytes, the file has {size} bytes")
    warnings = []
    if size > needed:
        warnings.append(f"{size - needed} bytes after the voxels were ignored (check dimensions and type)")
    require_memory(shape, path)
    with ByteStream([Segment(path, voxel_bytes, offset=header, exact=False)], path) as stream:
        values = allocate_values(shape)
        stream_volume(values, stream, dtype, shape, progress=progress)
    scan = Scan(values=values, index_to_patient=np.diag(spacing + (1.0,)), source=path,
                description=f"raw {layout.dtype} {layout.byte_order}-endian", warnings=warnings)
    if dtype.kind == "f":
        repair_non_finite(scan, path)
    return scan
