"""Label maps (segmentations): a file of whole-number voxels -> at most MAX_LABELS labels with
names and colours, fitted onto the voxels of the scan they belong to. bpy-free.

A DICOM SEG file (a Segmentation object: dicom_seg.is_segmentation) is read by dicom_seg.py, its
segment numbers the values, its names and colours from its SegmentSequence. Everything else goes
through the scan pipeline (detect.read_scan: the same readers, checks, memory
limits and orientation override as a scan), which gives float32 voxels; here they are checked to
be labels: finite whole numbers from 0 (the background) to MAX_LABEL_VALUE (float32 holds every
whole number up to 2^24 exactly; a file value above it could merge with its neighbour), at most
MAX_LABELS distinct values besides 0. Each value present gets an index 1..N (in value order),
the number the map stores, so a map of any values fits 8 bits and a lookup table.

Names and colours, first found wins:
1. a 3D Slicer .seg.nrrd header: `Segment<N>_Name`, `_Color` ("r g b", 0 to 1), `_LabelValue`,
   `_Layer` (a 4D .seg.nrrd holds one layer of labels per element of its list axis, where
   segments overlap); a header without `_LabelValue` (Slicer before 4.11) gives segment N value 1
   in layer N when there are as many layers as segments, value N + 1 in layer 0 otherwise;
2. a colour table: the one given, or one beside the file named after its stem
   (volume/colour_tables.py);
3. the palette (colour_tables.palette_colour of the file value), named "Label <value>".
A value with no name in 1 or 2 falls back to 3, and the warnings say how many did.

Fitting (`fit`): the map must lie on the scan's voxel lattice: the same spacing, its axes along
the scan's (any order and direction: a NIfTI map of a DICOM scan), its voxel centres on the
scan's within LATTICE_TOLERANCE of a voxel at every corner, and inside the scan's box (a map
cropped to its segments, as Slicer can write, is padded with background). Anything else is
refused with one line that says what differs.
"""

import dataclasses
import json
import os
import re
from dataclasses import dataclass, field

import numpy as np

from .. import colour_tables, orientation
from . import ReadOptions, ScanImportError, no_progress
from .streams import memory_chunks, name_of

MAX_LABELS = 255
MAX_LABEL_VALUE = colour_tables.MAX_VALUE       # 2^24
LATTICE_TOLERANCE = 0.01                        # voxels of the scan, at the map's corners
CHUNK = 1 << 22                                 # voxels per pass of the value checks
SEG_NRRD_SUFFIX = ".seg.nrrd"
_SEGMENT_KEY = re.compile(r"^segment(\d{1,4})_(\w+)$", re.IGNORECASE)


@dataclass
class Label:
    index: int                  # 1..MAX_LABELS: the number the map stores
    value: int                  # the voxel value in the file
    name: str
    color: tuple                # r, g, b from 0 to 1
    opacity: float = 1.0
    voxels: int = 0
    layer: int = 0              # a .seg.nrrd layer


@dataclass
class LabelMap:
    indices: np.ndarray         # uint8 [i, j, k] as the reader indexes the file: Label.index, 0 background
    index_to_patient: np.ndarray
    labels: list
    names_from: str             # where the names came from, for the report
    source: str
    warnings: list = field(default_factory=list)

    def table_json(self):
        """The labels as JSON, for the map's .vdb metadata."""
        return json.dumps([{"index": lb.index, "value": lb.value, "name": lb.name,
                            "color": [round(c, 4) for c in lb.color], "opacity": round(lb.opacity, 4),
                            "voxels": lb.voxels, "layer": lb.layer} for lb in self.labels])


@dataclass
class Segment:
    """One segment of a .seg.nrrd header."""
    number: int
    layer: int
    value: int
    name: str
    color: tuple = None


def distinct_values(scan, path):
    """(sorted int64 values present, their voxel counts), refusing what is no label map."""
    name = name_of(path)
    if any("NaN or infinite" in w for w in scan.warnings):     # the reader repaired them (streams)
        raise ScanImportError(f"{name}: holds NaN or infinite voxels; a label map holds whole numbers "
                              "from 0 (is it a probability map or a scan?)")
    lo, hi = float(scan.values.min()), float(scan.values.max())
    if lo < 0:
        raise ScanImportError(f"{name}: holds the negative value {lo:g}; label values are whole numbers "
                              "from 0 (the background)")
    if hi > MAX_LABEL_VALUE:
        raise ScanImportError(f"{name}: holds the value {hi:.0f}, above {MAX_LABEL_VALUE} (2^24), beyond which "
                              "voxel values cannot be told apart; renumber the labels")
    counts = {}
    small = hi <= (1 << 20)     # bincount over the values' range; else unique per chunk
    total = np.zeros(int(hi) + 1, np.int64) if small else None
    for part in memory_chunks(scan.values, CHUNK):
        whole = part.astype(np.int64)
        if not np.array_equal(whole, part):
            bad = part[whole != part][0]
            raise ScanImportError(f"{name}: holds the value {float(bad):g}, which is not a whole number; a label "
                                  "map holds whole numbers (is it a probability map or a scan?)")
        if small:
            total += np.bincount(whole.ravel(), minlength=total.size)
        else:
            found, n = np.unique(whole, return_counts=True)
            for v, c in zip(found.tolist(), n.tolist()):
                counts[v] = counts.get(v, 0) + c
            if len(counts) > MAX_LABELS + 1:
                break
    if small:
        values = np.flatnonzero(total)
        counts_of = total[values]
    else:
        values = np.array(sorted(counts), np.int64)
        counts_of = np.array([counts[v] for v in values.tolist()], np.int64)
    return values, counts_of


# -- names and colours -------------------------------------------------------------------------
def _floats(text, count):
    try:
        numbers = [float(t) for t in str(text).split()]
    except ValueError:
        return None
    if len(numbers) != count or not all(np.isfinite(numbers)):
        return None
    return numbers


def _whole(text):
    try:
        number = int(str(text).strip())
    except ValueError:
        return None
    return number if 0 <= number <= MAX_LABEL_VALUE else None


def seg_nrrd_segments(header, layers, path):
    """(Segments of a .seg.nrrd header, warnings); ([], []) for a header without segment keys.
    A segment whose LabelValue or Layer is not a usable number is dropped (its voxels get palette
    names), a colour that is not three numbers from 0 to 1 becomes the palette's."""
    fields = {}
    for key, value in header.items():
        match = _SEGMENT_KEY.match(str(key))
        if match:
            fields.setdefault(int(match.group(1)), {})[match.group(2).lower()] = value
    if not fields:
        return [], []
    warnings, dropped, bad_colour = [], 0, 0
    legacy = not any("labelvalue" in keys for keys in fields.values())
    segments = []
    for number in sorted(fields):
        keys = fields[number]
        if legacy:
            layer, value = (number, 1) if layers == len(fields) else (0, number + 1)
        else:
            value = _whole(keys.get("labelvalue", ""))
            layer = _whole(keys.get("layer", "0"))
            if value is None or value == 0 or layer is None or layer >= layers:
                dropped += 1
                continue
        color = _floats(keys.get("color", ""), 3)
        if color is not None and not all(0.0 <= c <= 1.0 for c in color):
            color = None
        if color is None:
            bad_colour += 1
        fallback = f"Segment {number}"
        segments.append(Segment(number, layer, value, colour_tables.clean_name(keys.get("name", fallback), fallback),
                                tuple(color) if color is not None else None))
    name = name_of(path)
    if dropped:
        warnings.append(f"{name}: {dropped} segment{'s' if dropped > 1 else ''} of the header "
                        f"{'have' if dropped > 1 else 'has'} no usable LabelValue or Layer and "
                        f"{'were' if dropped > 1 else 'was'} left out (their voxels get palette names)")
    if bad_colour:
        warnings.append(f"{name}: {bad_colour} segment colour{'s are' if bad_colour > 1 else ' is'} not three "
                        "numbers from 0 to 1; palette colours were used")
    return segments, warnings


def _header_of(path):
    """The pynrrd header and layer count of a .nrrd file (None, 1 for other formats)."""
    from . import nrrd as nrrd_reader
    header, _offset, _listed = nrrd_reader._read_header(path)
    sizes = [int(n) for n in header.get("sizes", [])]
    try:
        _spatial, extra, _m, _w = nrrd_reader._geometry(header, sizes, path)
    except ScanImportError:
        return header, 1        # the read itself says what is wrong
    return header, (sizes[extra] if extra is not None else 1)


# -- reading ----------------------------------------------------------------------------------
def read(path, options=None, colour_table=None, progress=no_progress, fmt=None):
    """The LabelMap of a segmentation file. `colour_table`: a table file to name the labels by
    ("" or None: a .seg.nrrd's header, else a table beside the file). Raises ScanImportError."""
    from . import detect
    options = options or ReadOptions()
    fmt = fmt or detect.detect_format(path)
    seg_object = fmt == detect.DICOM and _is_dicom_seg(path)
    if fmt not in (detect.NIFTI, detect.NRRD, detect.METAIMAGE) and not seg_object:
        raise ScanImportError(f"{name_of(path)}: label maps are imported from NIfTI, NRRD (including Slicer's "
                              f".seg.nrrd), MetaImage and DICOM SEG files, not "
                              f"{detect.FORMAT_LABELS.get(fmt, fmt)}{' images' if fmt == detect.DICOM else ''}")
    table = colour_tables.read_table(colour_table) if colour_table else None   # a bad table reads nothing else
    warnings = list(table.warnings) if table else []
    if seg_object:
        return _read_dicom_seg(path, options, table, warnings, progress)
    segments, layers = [], 1
    if fmt == detect.NRRD:
        header, count = _header_of(path)
        segments, notes = seg_nrrd_segments(header, count, path)
        warnings += notes
        if segments:
            layers = count
    layer_options = [dataclasses.replace(options, time_index=t) for t in range(layers)] if layers > 1 else [options]

    keys, indices, geometry = {}, None, None      # (layer, value) -> Label; the map; the first layer's matrix
    overlap = 0
    for layer, layer_opts in enumerate(layer_options):
        def part(done, total, layer=layer):
            progress(layer * total + done, layers * total)
        scan = detect.read_scan(path, layer_opts, part, fmt)
        warnings += [w for w in scan.warnings if w not in warnings]
        values, _counts = distinct_values(scan, path)
        present = values[values != 0]
        if len(keys) + len(present) > MAX_LABELS:
            raise ScanImportError(f"{name_of(path)}: holds more than {MAX_LABELS} distinct labels"
                                  f"{' (across its layers)' if layers > 1 else ''}; a label map holds at most "
                                  f"{MAX_LABELS}")
        if indices is None:
            indices = np.zeros(scan.values.shape, np.uint8, order="F" if scan.values.flags.f_contiguous else "C")
            geometry = np.asarray(scan.index_to_patient, np.float64)
        codes = np.zeros(len(present), np.uint8)
        for n, value in enumerate(present.tolist()):
            keys[(layer, value)] = Label(len(keys) + 1, value, "", (0.0, 0.0, 0.0), 1.0, 0, layer)
            codes[n] = len(keys)
        for target, source in zip(memory_chunks(indices, CHUNK), memory_chunks(scan.values, CHUNK)):
            mapped = _lookup(source.astype(np.int64), present, codes)
            if layer:
                overlap += int(np.count_nonzero((mapped > 0) & (target > 0)))
                np.copyto(target, mapped, where=mapped > 0)
            else:
                target[...] = mapped
        del scan
    if not keys:
        raise ScanImportError(f"{name_of(path)}: holds no labels (every voxel is 0, the background)")
    if overlap:
        warnings.append(f"{name_of(path)}: segments of different layers overlap in {overlap} voxels; "
                        "each holds the label of the later layer")
    counts = sum(np.bincount(p.ravel(), minlength=MAX_LABELS + 1) for p in memory_chunks(indices, CHUNK))
    for lb in keys.values():
        lb.voxels = int(counts[lb.index])
    names_from = _name_labels(list(keys.values()), segments, table, path, warnings)
    return LabelMap(indices, geometry, list(keys.values()), names_from, path, warnings)


def _is_dicom_seg(path):
    from . import dicom_seg
    return dicom_seg.is_segmentation(path)


def _read_dicom_seg(path, options, table, warnings, progress):
    """The LabelMap of a DICOM SEG file (dicom_seg.read: its segments already numbered 1..N in
    segment-number order, the segment numbers their values)."""
    from . import dicom_seg
    seg = dicom_seg.read(path, options, progress, MAX_LABELS)
    warnings += seg.warnings
    segments = [Segment(s.number, 0, s.number, s.name, s.color) for s in seg.segments]
    labels = [Label(n + 1, s.value, "", (0.0, 0.0, 0.0), 1.0, count, 0)
              for n, (s, count) in enumerate(zip(segments, seg.voxels))]
    names_from = _name_labels(labels, segments, table, path, warnings, "the DICOM SEG header")
    return LabelMap(seg.indices, np.asarray(seg.index_to_patient, np.float64), labels, names_from, path, warnings)


def _lookup(whole, present, codes):
    """The map's number of each voxel value: codes[n] for present[n] (sorted), 0 for 0."""
    if len(present) == 0:
        return np.zeros(whole.shape, np.uint8)
    if present[-1] <= (1 << 20):        # a table over the values' range
        table = np.zeros(int(present[-1]) + 1, np.uint8)
        table[present] = codes
        return table[whole]
    at = np.minimum(np.searchsorted(present, whole), len(present) - 1)
    return np.where(present[at] == whole, codes[at], 0).astype(np.uint8)


def segmentation_stem(path):
    """head.seg.nrrd -> head, liver.nii.gz -> liver."""
    from .detect import SUFFIXES
    base = os.path.basename(path)
    lower = base.lower()
    for suffix in (SEG_NRRD_SUFFIX,) + tuple(s for s, _f in SUFFIXES):
        if lower.endswith(suffix):
            return base[:-len(suffix)]
    return base


def _name_labels(labels, segments, table, path, warnings, header="the .seg.nrrd header"):
    """Give each label its name and colour (segments: those of the file's header, `header`);
    returns where they came from."""
    by_key = {(s.layer, s.value): s for s in segments}
    if table is None and not segments:
        beside = colour_tables.table_beside(path, segmentation_stem(path))
        if beside is not None:
            try:
                table = colour_tables.read_table(beside)
                warnings += table.warnings
            except ScanImportError as exc:
                warnings.append(f"{exc}; palette names and colours were used")
    unnamed = 0
    for lb in labels:
        segment = by_key.get((lb.layer, lb.value)) if table is None else None
        entry = table.entries.get(lb.value) if table is not None else None
        if segment is not None:
            lb.name = segment.name
            lb.color = segment.color or colour_tables.palette_colour(lb.value)
        elif entry is not None:
            lb.name, lb.color, lb.opacity = entry.name, entry.color, entry.opacity
        else:
            unnamed += 1
            lb.name, lb.color = f"Label {lb.value}", colour_tables.palette_colour(lb.value)
    if table is not None:
        names_from = f"the {table.kind} colour table {os.path.basename(table.path)}"
    elif segments:
        names_from = header
    else:
        names_from = "the palette"
    if unnamed and names_from != "the palette":
        warnings.append(f"{unnamed} label{'s have' if unnamed > 1 else ' has'} no entry in {names_from}; "
                        "palette names and colours were used")
    return names_from


# -- fitting onto the scan's voxels -----------------------------------------------------------------
def _mm(values):
    return " x ".join(f"{v:.4g}" for v in values)


def fit(label_map, scan_index_to_patient, scan_shape, scan_name="the scan"):
    """(the map's indices on the scan's index axes (a view), offset of its first voxel in the
    scan's voxels). Raises ScanImportError with one line when the map is not on the scan's voxels."""
    name = name_of(label_map.source)
    prefix = f"{name} does not fit {scan_name}"
    scan_m = np.asarray(scan_index_to_patient, np.float64)
    map_m = np.asarray(label_map.index_to_patient, np.float64)
    map_spacing = np.linalg.norm(map_m[:3, :3], axis=0)
    scan_spacing = np.linalg.norm(scan_m[:3, :3], axis=0)
    map_axes, scan_axes = map_m[:3, :3] / map_spacing, scan_m[:3, :3] / scan_spacing
    along = scan_spacing[np.abs(scan_axes.T @ map_axes).argmax(axis=0)]    # the scan's, on the map's axes
    if not np.allclose(np.sort(map_spacing), np.sort(scan_spacing), rtol=1e-3):
        raise ScanImportError(f"{prefix}: its voxels are {_mm(map_spacing)} mm, the scan's {_mm(along)} mm; "
                              "resample the label map onto the scan")
    relative = np.linalg.inv(scan_m) @ map_m        # map voxel -> scan voxel
    shape = label_map.indices.shape
    corners = np.array([[i, j, k] for i in (0, shape[0] - 1) for j in (0, shape[1] - 1)
                        for k in (0, shape[2] - 1)], np.float64).T
    steps = np.round(relative[:3, :3])
    if not (np.all(np.abs(steps).sum(axis=0) == 1) and np.all(np.abs(steps).sum(axis=1) == 1)):
        steps = None                                # not a signed permutation: turned axes
    if steps is None or np.max(np.abs((relative[:3, :3] - steps) @ corners)) > LATTICE_TOLERANCE:
        turn = float(np.degrees(np.arccos(np.clip(np.abs(scan_axes.T @ map_axes).max(axis=0).min(), 0.0, 1.0))))
        scale = np.linalg.norm(relative[:3, :3], axis=0)         # map voxel sizes in scan voxels
        if np.max(np.abs(scale - 1.0) * (np.array(shape) - 1)) <= LATTICE_TOLERANCE or turn > 1.0:
            raise ScanImportError(f"{prefix}: its voxel axes are turned {turn:.3g} degrees from the scan's; "
                                  "resample the label map onto the scan")
        raise ScanImportError(f"{prefix}: its voxels are {_mm(map_spacing)} mm, the scan's {_mm(along)} mm "
                              "along the same axes; resample the label map onto the scan")
    shift = relative[:3, 3] - np.round(relative[:3, 3])
    if np.max(np.abs(shift)) > LATTICE_TOLERANCE:
        along_map = np.abs(steps.T @ shift)             # in the map's own axes
        raise ScanImportError(f"{prefix}: its voxels lie {_mm(np.round(along_map, 3))} voxels off the scan's "
                              f"(more than {LATTICE_TOLERANCE:g} of a voxel): it was made on another grid")
    perm = tuple(int(np.argmax(np.abs(steps[a]))) for a in range(3))
    flips = tuple(bool(steps[a, perm[a]] < 0) for a in range(3))
    view, moved = orientation.permute_axes(label_map.indices, map_m, perm, flips)
    offset = np.round((np.linalg.inv(scan_m) @ moved)[:3, 3]).astype(int)
    end = offset + np.array(view.shape) - 1
    beyond = int(max(-offset.min(), (end - np.asarray(scan_shape) + 1).max()))
    if beyond > 0:
        scan_along_map = [int(scan_shape[perm.index(b)]) for b in range(3)]
        raise ScanImportError(f"{prefix}: its {' x '.join(map(str, shape))} voxels reach {beyond} voxel"
                              f"{'s' if beyond > 1 else ''} beyond the scan's {' x '.join(map(str, scan_along_map))}")
    return view, tuple(int(o) for o in offset)
