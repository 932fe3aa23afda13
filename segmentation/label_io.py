"""Labels as .vdb files next to the scan's, lined up with the scan voxel for voxel (the scan
grid's transform, shifted to the file's box). Two kinds (docs/segmentation.md, "Keep"):
- a grown label's mask: a FloatGrid `mask` of 1.0 on the label's voxels (background 0, so only the
  label's leaves are stored);
- an imported label map: a FloatGrid `labels` of the label numbers 1..255 (background 0), its
  names, colours and file values as JSON in the grid's metadata `mida_label_table`; each label is
  one entry of the scan's label list, naming the file and its number (`map_value`).
Written through vdb.write_grid: an exclusive temporary file, read back and verified before it
takes its name, never over another file unless asked."""

from dataclasses import dataclass, field
import json
import os
import re

import numpy as np

from ..volume import safe_write, vdb
from ..volume.importers import ReadOptions, ScanImportError, labelmap, no_progress

GRID_NAME = "mask"
MAP_GRID_NAME = "labels"
TABLE_KEY = "mida_label_table"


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
    # a view: write_grid makes float32 slabs of it (no full-size float copy of the box)
    return vdb.write_grid(openvdb, path, mask[sl], _translated(index_to_object, box_lo), GRID_NAME,
                          metadata, background=0.0, progress=progress, if_exists="RENAME")


def read_label(openvdb, path, shape, index_to_object, value=0):
    """The label's bool mask on the scan's voxels (shape, index_to_object of the scan's dense
    grid): a mask file's (value 0), or label `value` of a label map's. Raises
    vdb.VolumeLoadError when the file is missing, unreadable or does not line up."""
    return read_labels(openvdb, path, shape, index_to_object, (value,))


def read_labels(openvdb, path, shape, index_to_object, values=(0,)):
    """The union of labels `values` of one file on the scan's voxels (0: the file is a mask)."""
    values = sorted(set(int(v) for v in values))
    mask = np.zeros(tuple(shape), bool)
    placed = read_placed(openvdb, path, shape, index_to_object, GRID_NAME if values == [0] else MAP_GRID_NAME)
    if placed is not None:
        mask[placed[0]] = _inside(placed[1], values)
    return mask


def read_placed(openvdb, path, shape, index_to_object, grid_name):
    """(the scan's voxels it covers, as a tuple of slices; its values there) of a label file's grid, or
    None where it covers none. Raises vdb.VolumeLoadError when the file is missing, unreadable or does
    not line up with the scan's voxels."""
    grid = vdb.read_dense(openvdb, path, grid_name)
    relative = np.linalg.inv(np.asarray(index_to_object, np.float64)) @ grid.index_to_object
    offset = np.round(relative[:3, 3]).astype(int)
    if not (np.allclose(relative[:3, :3], np.eye(3), atol=1e-6) and np.allclose(relative[:3, 3], offset, atol=1e-4)):
        raise vdb.VolumeLoadError(f"label {os.path.basename(path)!r} does not line up with the scan's voxels")
    src_lo = np.maximum(-offset, 0)
    dst_lo = np.maximum(offset, 0)
    n = np.minimum(np.array(grid.shape) - src_lo, np.array(shape) - dst_lo)
    if not np.all(n > 0):
        return None
    return (tuple(slice(int(d), int(d + k)) for d, k in zip(dst_lo, n)),
            grid.values[tuple(slice(int(s), int(s + k)) for s, k in zip(src_lo, n))])


def _inside(block, values):
    if values == [0]:
        return block > 0.5
    if len(values) == 1:
        return block == values[0]
    return np.isin(block, values)


class LabelFile(str):
    """A label's absolute file path that carries the label's number in it: 0 for a mask file,
    1..255 for a label of a label map (the frame snapshot holds these, so the cache keys and the
    reads tell two labels of one map apart)."""

    def __new__(cls, path, value=0):
        self = super().__new__(cls, path)
        self.value = int(value)
        return self

    def __eq__(self, other):
        return str.__eq__(self, other) is True and getattr(other, "value", 0) == self.value

    def __ne__(self, other):
        return not self == other

    def __hash__(self):
        return hash((str(self), self.value))


def read_union(openvdb, files, shape, index_to_object):
    """The union of labels (LabelFile or plain mask paths) on the scan's voxels, each file read once."""
    by_path = {}
    for f in files:
        by_path.setdefault(str(f), set()).add(getattr(f, "value", 0))
    mask = np.zeros(tuple(shape), bool)
    for path, values in by_path.items():
        if 0 in values:         # a mask file: its one label
            mask |= read_labels(openvdb, path, shape, index_to_object, (0,))
            values = values - {0}
        if values:
            mask |= read_labels(openvdb, path, shape, index_to_object, values)
    return mask


# ---------------------------------------------------------------- label maps

def label_map_path(scan_path, segmentation_path):
    """A free-to-try name for a label map next to the scan: head.vdb + organs.seg.nrrd ->
    head_labelmap_organs.vdb."""
    stem = os.path.splitext(os.path.basename(scan_path))[0]
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", labelmap.segmentation_stem(segmentation_path)).strip("_") or "labels"
    return os.path.join(os.path.dirname(os.path.abspath(scan_path)), f"{stem}_labelmap_{safe}.vdb")


def scan_geometry(openvdb, path, grid_name=""):
    """(index_to_object of the scan's first voxel, shape) of a scan .vdb, from its header where
    the import recorded the shape (`grid_shape`), else from the grid's leaf box (read without
    making it dense). Raises vdb.VolumeLoadError."""
    if not os.path.isfile(path):
        raise vdb.VolumeLoadError(f"volume file not found: {path}")
    metas = vdb.grid_metadata(openvdb, path)       # the header once: names, types and metadata
    name = vdb.choose_grid(vdb.name_types(metas), grid_name)
    meta = next(m for m in metas if m.name == name)
    index_to_object = vdb.index_to_object_matrix(meta.transform)
    recorded = dict(meta.metadata).get("grid_shape")
    try:
        shape = tuple(int(n) for n in recorded) if recorded is not None else None
    except (TypeError, ValueError):
        shape = None
    if shape is None or len(shape) != 3 or min(shape) < 1:
        try:
            lo, hi = openvdb.read(path, name).evalLeafBoundingBox()
        except Exception as exc:        # openvdb raises plain RuntimeError/IOError
            raise vdb.VolumeLoadError(f"cannot read grid {name!r} from {path!r}: {exc}") from None
        shape = tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi))
        if min(shape) < 1:
            raise vdb.VolumeLoadError(f"grid {name!r} of {os.path.basename(path)} is empty")
        index_to_object = _translated(index_to_object, lo)
    return index_to_object, shape


@dataclass
class LabelMapResult:
    vdb_path: str
    labels: list                # labelmap.Label, in map order
    names_from: str
    shape: tuple                # of the map's box, on the scan's axes
    offset: tuple               # its first voxel in the scan's
    warnings: list = field(default_factory=list)


def import_label_map(openvdb, source, scan_path, out_path, colour_table=None, options=None, grid_name="",
                     progress=no_progress, if_exists="RENAME"):
    """Read a segmentation, fit it onto the scan's voxels and write it as a label map .vdb at
    out_path (if_exists: safe_write's). Raises ScanImportError (one line) and then leaves nothing
    behind, no folder it made included."""
    options = options or ReadOptions()
    for other, what in ((source, "segmentation"), (scan_path, "scan")):
        if safe_write.same_file(out_path, other) or os.path.abspath(out_path) == os.path.abspath(other):
            raise ScanImportError(f"the output {out_path} is the {what}; choose another name")
    try:
        scan_to_object, scan_shape = scan_geometry(openvdb, scan_path, grid_name)
    except vdb.VolumeLoadError as exc:
        raise ScanImportError(f"scan {os.path.basename(scan_path)}: {exc}") from None
    label_map = labelmap.read(source, options, colour_table, lambda d, t: progress(0.8 * d, t))
    view, offset = labelmap.fit(label_map, scan_to_object, scan_shape, os.path.basename(scan_path))
    metadata = {TABLE_KEY: label_map.table_json(), "mida_scan": os.path.basename(scan_path),
                "source": os.path.basename(source), "mida_labels_from": label_map.names_from}
    try:
        created = safe_write.ensure_folder(os.path.dirname(os.path.abspath(out_path)))
    except safe_write.WriteError as exc:
        raise ScanImportError(str(exc)) from None
    try:
        written = vdb.write_grid(openvdb, out_path, view, _translated(scan_to_object, offset), MAP_GRID_NAME,
                                 metadata, background=0.0, if_exists=if_exists,
                                 progress=lambda d, t: progress(0.8 * t + 0.2 * d, t))
    except safe_write.WriteError as exc:
        safe_write.remove_folders(created)
        raise ScanImportError(str(exc)) from None
    except BaseException:
        safe_write.remove_folders(created)
        raise
    progress(1, 1)
    return LabelMapResult(written, label_map.labels, label_map.names_from, tuple(view.shape), offset,
                          label_map.warnings)


def read_table(openvdb, path):
    """The labels (dicts: index, value, name, color, opacity, voxels, layer) a label map .vdb
    records. Raises vdb.VolumeLoadError for a file that is not one."""
    meta = next((m for m in vdb.grid_metadata(openvdb, path) if m.name == MAP_GRID_NAME), None)
    try:
        table = json.loads(dict(meta.metadata)[TABLE_KEY]) if meta is not None else None
    except (KeyError, TypeError, ValueError):
        table = None
    if not isinstance(table, list):
        raise vdb.VolumeLoadError(f"{os.path.basename(path)} is not a MIDA label map (no '{MAP_GRID_NAME}' grid "
                                  "with its label table)")
    return table
