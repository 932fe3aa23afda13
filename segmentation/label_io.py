"""Label masks as .vdb files next to the scan's: a FloatGrid of 1.0 on the label's voxels
(background 0, so only the label's leaves are stored), with the scan grid's transform, so the
label lines up with the scan voxel for voxel. Written through vdb.write_grid: an exclusive
temporary file, read back and verified before it takes its name, never over another file."""

import os
import re

import numpy as np

from ..volume import vdb

GRID_NAME = "mask"


def label_path(scan_path, label_name):
    """A free-to-try file name for a label next to the scan: head.vdb -> head_label_Skull.vdb."""
    stem = os.path.splitext(os.path.basename(scan_path))[0]
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", label_name).strip("_") or "label"
    return os.path.join(os.path.dirname(os.path.abspath(scan_path)), f"{stem}_label_{safe}.vdb")


def _translated(index_to_object, offset):
    m = np.asarray(index_to_object, np.float64).copy()
    m[:3, 3] = m[:3, :3] @ np.asarray(offset, np.float64) + m[:3, 3]
    return m


def write_label(openvdb, path, mask, box_lo, box_hi, index_to_object, metadata=None, progress=None):
    """Write the mask's box (inclusive) to a new file at path (or a numbered name beside it);
    returns the path written. Raises safe_write.WriteError."""
    sl = tuple(slice(int(a), int(b) + 1) for a, b in zip(box_lo, box_hi))
    block = mask[sl].astype(np.float32)
    return vdb.write_grid(openvdb, path, block, _translated(index_to_object, box_lo), GRID_NAME,
                          metadata, background=0.0, progress=progress, if_exists="RENAME")


def read_label(openvdb, path, shape, index_to_object):
    """The label's bool mask on the scan's voxels (shape, index_to_object of the scan's dense
    grid). Raises vdb.VolumeLoadError when the file is missing, unreadable or does not line up."""
    grid = vdb.read_dense(openvdb, path, GRID_NAME)
    relative = np.linalg.inv(np.asarray(index_to_object, np.float64)) @ grid.index_to_object
    offset = np.round(relative[:3, 3]).astype(int)
    if not (np.allclose(relative[:3, :3], np.eye(3), atol=1e-6) and np.allclose(relative[:3, 3], offset, atol=1e-4)):
        raise vdb.VolumeLoadError(f"label {os.path.basename(path)!r} does not line up with the scan's voxels")
    mask = np.zeros(tuple(shape), bool)
    src_lo = np.maximum(-offset, 0)
    dst_lo = np.maximum(offset, 0)
    n = np.minimum(np.array(grid.shape) - src_lo, np.array(shape) - dst_lo)
    if np.all(n > 0):
        mask[tuple(slice(int(d), int(d + k)) for d, k in zip(dst_lo, n))] = \
            grid.values[tuple(slice(int(s), int(s + k)) for s, k in zip(src_lo, n))] > 0.5
    return mask
