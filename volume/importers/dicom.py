"""DICOM series -> `Scan` (bpy-free: pydicom and numpy).

    list_series(path, progress, options) -> [SeriesInfo]     largest first
    read(path, options, progress) -> Scan
    is_dicom_file(path) -> bool                     cheap test for format detection

`path` is a folder (scanned recursively; regular files only, which must lie in
the folder: a symlink out of it refuses the scan, `references.folder_member`,
unless `options.allow_external_files`; symlinked folders are not followed), a
file inside a series folder (its folder is scanned, not recursively, under the
same rule, and that file's series is the default) or a DICOMDIR file (the files its records reference: each must
be a regular file in the DICOMDIR's folder or below, `references.referenced_file`,
else the whole DICOMDIR is refused; `options.allow_external_files` lifts the
folder rule).

Hostile headers. Every header is judged before anything is allocated: Rows x
Columns x NumberOfFrames must fit in the bytes the file holds after its header
(uncompressed exactly; compressed at least 8 bytes a frame), and the volume in
memory (`references.require_memory`). A geometry or rescale value that is
present but wrong (not finite, a pixel size outside 1 nm to 1 km, an
ImageOrientationPatient that is not orthonormal) refuses its series with the
file, the field and the numbers. Messages never quote header text: names come
from the file names, and a description or code string that is not short and
printable (a corrupt length swallows the elements after it, patient name
included) is not shown. pydicom's and numpy's warnings become the scan's own
(`_LibraryNotes`).

How a series becomes a volume:

1. Headers only (`stop_before_pixels`, `specific_tags`), one file at a time;
   files are grouped by SeriesInstanceUID. The series read is
   `options.series_uid`, else the chosen file's series, else the one with the
   most slices; the others are named in `Scan.warnings`.
2. Every image (a file, or a frame of a multi-frame object) gets its
   ImagePositionPatient, ImageOrientationPatient, PixelSpacing and rescale,
   from the top level or, for enhanced objects, from the Per-frame / Shared
   Functional Groups. Rows, columns, orientation, pixel spacing, samples per
   pixel must agree across the series (else ScanImportError).
3. Slices are sorted along the slice normal n = IOP[:3] x IOP[3:] by
   IPP . n (never by file name or InstanceNumber). Several images at one
   position (echoes, phases, time points in one series) are read as
   `options.time_index` of each position, with a warning; a time index that
   the series does not hold (any but 0 for one image per position) is refused,
   as the other readers refuse a time point their file does not have.
4. The slice spacing m is fitted to the positions (not SliceThickness); each
   slice gets the grid index k = round((IPP . n - z0) / m).
   Gaps: a missing slice (a gap that is a whole multiple of m) keeps the true
   geometry: the volume gets the missing grid slices, filled by linear
   interpolation between the two slices either side of the gap, and
   `Scan.warnings` says between which positions and slice numbers it lies
   and which k were filled. Positions that are not on a regular grid
   (more than 20% of m off) are an error: they cannot be one volume
   without resampling, which we do not do silently.
5. The k axis of `index_to_patient` is the fitted step between slices, so a
   gantry tilt (slices sheared along the image plane) is kept, with a warning.
6. Pixels are read one file at a time, in k order, by pydicom's decoder for
   the file's transfer syntax, from the pixel data offset the header pass
   found (`Decoder.as_array` on the open file: the header is not parsed a
   second time; uncompressed little-endian integer slices, the common case,
   are read straight into an array, as that decoder would). The volume is allocated once, slice-major ((k, j, i) in
   memory), so each slice is rescaled in float32 straight into its place, one
   contiguous write; `Scan.values` is the [i, j, k] view of it
   (`transpose(2, 1, 0)`, no copy) and `vdb.write_scan` writes the VDB in
   that memory order. Deflated files and files without a file meta header go
   through a full `dcmread(...).pixel_array`.

Compressed transfer syntaxes are decoded by whatever pydicom decoder plugin
is installed; RLE Lossless and Deflated need none. For the others the
decoder's own availability (`get_decoder(uid).is_available`) is checked
before any voxel is read, and the error names the packages pydicom asks for.
"""

import contextlib
import os
import struct

import numpy as np

from . import (ImportCancelled, ReadOptions, Scan, ScanImportError, SeriesInfo,  # noqa: F401
               allocate_values, no_progress, references, streams)
from .streams import MAX_SPACING_MM, library_note, name_of

try:
    import pydicom
except ImportError:  # the importer is optional; the message says what to install
    pydicom = None

# Tags of the header pass. Enhanced (multi-frame) objects need their
# functional groups; everything else is small.
HEADER_TAGS = [
    "SOPClassUID", "SOPInstanceUID", "Modality", "SeriesInstanceUID", "SeriesNumber",
    "SeriesDescription", "StudyDescription", "InstanceNumber", "AcquisitionNumber",
    "EchoNumbers", "TemporalPositionIdentifier", "TriggerTime", "ImagePositionPatient",
    "ImageOrientationPatient", "PixelSpacing", "ImagerPixelSpacing", "SliceThickness",
    "SpacingBetweenSlices", "SamplesPerPixel", "PhotometricInterpretation", "Rows", "Columns",
    "NumberOfFrames", "RescaleSlope", "RescaleIntercept", "RescaleType", "Units",
    "GridFrameOffsetVector", "DoseGridScaling", "DoseUnits",
    "SharedFunctionalGroupsSequence", "PerFrameFunctionalGroupsSequence",
    "DirectoryRecordSequence",
    # what pydicom's decoders need (its Image Pixel module options) and the extended offsets
    "PlanarConfiguration", "BitsAllocated", "BitsStored", "PixelRepresentation",
    "ExtendedOffsetTable", "ExtendedOffsetTableLengths",
]
PIXEL_KEYWORDS = {0x7FE00010: "PixelData", 0x7FE00008: "FloatPixelData", 0x7FE00009: "DoubleFloatPixelData"}

GRID_WARN = 0.02            # slice off its grid position by more than this fraction of the spacing: warn
GRID_FAIL = 0.2             # ... by more than this: error (not a regular stack)
MAX_FILL = 4.0              # the grid may hold at most this many times the slices present
IOP_TOLERANCE = streams.AXIS_COSINE_TOLERANCE    # |row|, |column| this close to 1, their cosine to 0
MIN_SPACING_MM = 1 / MAX_SPACING_MM     # a nanometre: as far below a millimetre as the largest is above
DEFLATE_RATIO = 1032        # zlib's best compression ratio: bounds what a deflated file can hold
TS_DEFLATED = "1.2.840.10008.1.2.1.99"


_TAGS = []


def _header_tags():
    """HEADER_TAGS as pydicom tags, converted once (dcmread converts keywords on every call)."""
    if not _TAGS:
        from pydicom.tag import Tag
        _TAGS.extend(Tag(keyword) for keyword in HEADER_TAGS)
    return _TAGS


def _need_pydicom():
    if pydicom is None:
        raise ScanImportError("DICOM import needs the pydicom package, which is not installed")


def _name(path):
    return os.path.basename(path) or path


class _Bad(ValueError):
    """A header value that is present but wrong; the message names the field, never its content."""


def _clean(path, text):
    """A library's text, one short line without its quoted parts (header values)."""
    return library_note(path, text)[len(name_of(path)) + 2:]


def _why(exc):
    """What went wrong, for a message: our own text, or a library's cleaned of header values."""
    if isinstance(exc, _Bad):
        return str(exc)
    if isinstance(exc, (EOFError, struct.error)):
        return "the file ends early"
    return _clean("", f"{type(exc).__name__}: {exc}")


class _LibraryNotes:
    """pydicom's and numpy's warnings during a read (`streams.library_messages`), kept as
    the scan's own: one line per distinct message, naming the first file that gave it and
    how many others did (a warning of every slice is one line, not hundreds)."""

    def __init__(self):
        self._seen = {}             # cleaned text -> [first file, number of files]

    @contextlib.contextmanager
    def capture(self, path):
        """The block's notes (a list of texts it may empty) are counted as `path`'s."""
        with streams.library_messages() as notes:
            try:
                yield notes
            finally:
                for text in dict.fromkeys(_clean(path, t) for t in notes):
                    self._seen.setdefault(text, [_name(path), 0])[1] += 1

    def lines(self):
        return [f"{first if count == 1 else f'{first} and {count - 1} other file(s)'}: {text}"
                for text, (first, count) in self._seen.items()]


def _safe_text(value, limit=64, ascii=False):
    """A short header string (SeriesDescription; Modality and other code strings, ASCII)
    fit to show: printable, decoded without errors and at most `limit` characters (the
    VR's maximum), else "": a corrupt length may have swallowed the elements after it,
    patient name and ID included, and those carry unprintable tag bytes."""
    text = "" if value is None else str(value).strip(" \x00")
    ok = len(text) <= limit and text.isprintable() and "\ufffd" not in text and (text.isascii() or not ascii)
    return text if ok else ""


def _safe_uid(value):
    text = _safe_text(value, ascii=True)
    return text if all(c.isdigit() or c == "." for c in text) else ""


# ---------------------------------------------------------------------------
# files

def is_dicom_file(path):
    """True for a DICOM Part 10 file ('DICM' at offset 128) or a DICOMDIR."""
    if not os.path.isfile(path):
        return False
    if os.path.basename(path).upper() == "DICOMDIR":
        return True
    try:
        with open(path, "rb") as f:
            head = f.read(132)
    except OSError:
        return False
    return head[128:132] == b"DICM"


def _sniff(path):
    """'part10', 'raw' (no preamble, starts with a group 0002/0008 tag) or None."""
    try:
        with open(path, "rb") as f:
            head = f.read(132)
    except OSError:
        return None
    if head[128:132] == b"DICM":
        return "part10"
    if len(head) >= 8 and head[:2] in (b"\x02\x00", b"\x08\x00") and head[3:4] == b"\x00":
        return "raw"
    return None


def _is_dicomdir(path):
    return os.path.basename(path).upper() == "DICOMDIR"


def _resolve_case(root, parts):
    """The parts of a DICOMDIR ReferencedFileID as they are named on disk, matched
    case-insensitively (file-set IDs are upper case; copies on Linux are often not)."""
    path, matched = root, []
    for part in parts:
        name = part
        candidate = os.path.join(path, part)
        if not os.path.lexists(candidate) and os.path.isdir(path):
            lower = part.lower()
            for entry in os.listdir(path):
                if entry.lower() == lower:
                    name = entry
                    break
        matched.append(name)
        path = os.path.join(path, name)
    return matched


def _dicomdir_files(path, notes, allow_external, progress, caught):
    """The files a DICOMDIR's records reference. One that is not a regular file inside the
    DICOMDIR's folder (a '..' that climbs out, an absolute path, a symlink out, a fifo or
    device) refuses the whole DICOMDIR: a hostile file set is not half read."""
    try:
        with caught.capture(path):
            ds = pydicom.dcmread(path, stop_before_pixels=True, force=True)
            records = ds.get("DirectoryRecordSequence")
    except Exception as exc:
        raise ScanImportError(f"{_name(path)}: cannot read the DICOMDIR ({_why(exc)})") from None
    if records is None:     # garbage read with force=True, or a DICOM file named DICOMDIR
        what = "a DICOM file without directory records" if _sniff(path) else "not a DICOM file"
        raise ScanImportError(f"{_name(path)}: not a DICOMDIR ({what}: corrupt or misnamed); "
                              "import the folder of the scan instead")
    root = os.path.dirname(os.path.abspath(path))
    files, missing = [], []
    for n, rec in enumerate(records):
        if n % 256 == 0:
            progress(0, 1)              # honours cancel while a large DICOMDIR resolves
        try:
            fid = rec.get("ReferencedFileID")
        except Exception:
            fid = None
        if not fid:
            continue
        parts = [fid] if isinstance(fid, str) else [str(p) for p in fid]
        if not all(_safe_text(p, 255) for p in parts):      # 255: a file name's longest
            raise ScanImportError(f"{_name(path)}: directory record {n + 1} has a ReferencedFileID that is "
                                  "not a file name (a corrupt DICOMDIR); nothing was read")
        reference = os.path.join(*_resolve_case(root, parts))
        target = references.referenced_file(path, reference, allow_external, must_exist=False)
        (files if os.path.isfile(target) else missing).append(target)
    if missing:
        notes.append(f"the DICOMDIR references {len(missing)} file(s) that are not there, "
                     f"e.g. {os.path.relpath(missing[0], root)}")
    return sorted(set(files))


def _members(folder, root, names, allow_external):
    """The regular files among `names` in `root` (a folder of the scan `folder`), resolved;
    a symlink out of the scan folder refuses the scan (references.folder_member)."""
    found = (references.folder_member(folder, os.path.join(root, n), allow_external)
             for n in sorted(names) if not _is_dicomdir(n))
    return [p for p in found if p is not None]


def _collect(path, notes, options, progress, caught):
    """(candidate files, the chosen file or None). Only regular files: a fifo in a scan
    folder must not block the import. Files are the resolved paths of the folder's
    entries, which must lie in it (a symlink out of it refuses the scan, unless
    options.allow_external_files); the file the user chose is taken as it is."""
    _need_pydicom()
    if not os.path.exists(path):
        raise ScanImportError(f"not found: {path!r}")
    if not os.path.isdir(path) and not os.path.isfile(path):        # opening a fifo would block
        raise ScanImportError(f"{_name(path)}: not a regular file (a device, fifo or socket cannot be imported)")
    chosen = None
    allow = options.allow_external_files
    if os.path.isdir(path):
        files, linked = [], 0
        for root, dirs, names in os.walk(path):     # never into a symlinked folder
            progress(0, 1)
            dirs.sort()
            linked += sum(os.path.islink(os.path.join(root, d)) for d in dirs)
            files.extend(_members(path, root, names, allow))
        files = list(dict.fromkeys(files))     # a link to a file of the folder names it twice
        if linked:
            notes.append(f"{linked} symbolic link(s) to folders were not followed")
    elif _is_dicomdir(path):
        files = _dicomdir_files(path, notes, allow, progress, caught)
        if not files:
            raise ScanImportError(f"the DICOMDIR {path!r} references no files")
    else:
        chosen = os.path.realpath(path)
        folder = os.path.dirname(os.path.abspath(path))
        others = [n for n in os.listdir(folder) if n != os.path.basename(path)]
        files = sorted(set(_members(folder, folder, others, allow)) | {chosen})
    return files, chosen


# ---------------------------------------------------------------------------
# headers

class _Image:
    """One 2D image: a single-frame file or one frame of a multi-frame file."""
    __slots__ = ("path", "frame", "nframes", "position", "orientation", "pixel_spacing",
                 "slope", "intercept", "order", "sop", "pixels", "z", "k")

    def __init__(self, path, frame, nframes, position, orientation, pixel_spacing,
                 slope, intercept, order, sop, pixels):
        self.path, self.frame, self.nframes = path, frame, nframes
        self.position, self.orientation, self.pixel_spacing = position, orientation, pixel_spacing
        self.slope, self.intercept, self.order, self.sop = slope, intercept, order, sop
        self.pixels = pixels        # (offset of the pixel data element, decoder options) or None
        self.z = 0.0
        self.k = 0


class _Series:
    def __init__(self, uid):
        self.uid = uid
        self.description = ""
        self.modality = ""
        self.units = ""
        self.images = []
        self.files = []
        self.shapes = {}            # (rows, columns) -> count
        self.samples = {}           # (samples per pixel, photometric) -> count
        self.syntaxes = {}          # transfer syntax uid -> first file
        self.first_header = None    # small values for the fallbacks (thickness, spacing)
        self.problems = []          # why files of this series cannot be read (refused on import)

    @property
    def slice_count(self):
        return len(self.images)

    @property
    def label(self):
        """How messages name the series: its description and a file of it."""
        more = f" and {len(self.files) - 1} other file(s)" if len(self.files) > 1 else ""
        return f"series {self.description!r} ({_name(self.files[0])}{more})"

    def info(self):
        (rows, cols), _ = max(self.shapes.items(), key=lambda kv: kv[1])
        return SeriesInfo(uid=self.uid, description=self.description, modality=self.modality,
                          slice_count=self.slice_count, rows=int(rows), columns=int(cols))


def _checked(out, n, keyword, positive):
    """out (a list of floats, or None where they could not be parsed) as n finite numbers
    (from MIN_SPACING_MM to MAX_SPACING_MM, for a size); a wrong value is an error."""
    if out is None or len(out) != n or not all(np.isfinite(out)):
        raise _Bad(f"{keyword} is not {n} finite number(s)" if n > 1 else f"{keyword} is not a finite number")
    out = np.asarray(out, dtype=np.float64)
    if positive and (np.any(out < MIN_SPACING_MM) or np.any(out > MAX_SPACING_MM)):
        raise _Bad(f"{keyword} {_fmt(out)} is wrong: a pixel size must be from {MIN_SPACING_MM:g} to "
                   f"{MAX_SPACING_MM:g} mm")
    return out


def _floats(value, n, keyword, positive=False):
    """n floats of a functional-group value; None when absent or empty, _Bad when wrong."""
    if value is None or (hasattr(value, "__len__") and len(value) == 0):
        return None
    try:
        out = [float(v) for v in (value if n > 1 else [value])]
    except (TypeError, ValueError):
        out = None
    return _checked(out, n, keyword, positive)


def _number(value, default, keyword):
    out = _floats(value, 1, keyword)
    return default if out is None else float(out[0])


def _order_number(value):
    """A number that only orders frames (StackID, TemporalPositionIndex): 0 when unusable."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        return 0.0
    return out if np.isfinite(out) else 0.0


def _group_value(item_list, seq_name, attr):
    """attr of the first item of seq_name in the first functional-group item that has it."""
    for item in item_list:
        if item is None:
            continue
        seq = item.get(seq_name)
        if seq:
            value = seq[0].get(attr)
            if value is not None:
                return value
    return None


class _Header:
    """Fast reads of the header's small values: string-VR (DS, IS, UI, CS) and US elements
    are parsed from pydicom's raw element bytes (`Dataset.get_item`); anything else, or
    anything unexpected, goes through pydicom's normal conversion."""

    def __init__(self, ds):
        self.ds = ds

    def _raw(self, tag):
        try:
            elem = self.ds.get_item(tag)
        except Exception:
            return None, None
        if elem is None:
            return None, None
        if isinstance(elem, tuple) and getattr(elem, "is_raw", False) and isinstance(elem.value, bytes):
            return elem, elem.value
        return elem, None

    def text(self, tag):
        elem, raw = self._raw(tag)
        if elem is None:
            return ""
        if raw is not None and elem.VR in (None, "DS", "IS", "UI", "CS"):
            return raw.decode("ascii", "replace").strip(" \x00")
        value = self.ds.get(tag)
        value = value.value if value is not None else ""
        return "" if value is None else str(value)

    def numbers(self, tag, n):
        """n floats of a DS/IS element, or None."""
        elem, raw = self._raw(tag)
        if elem is None:
            return None
        out = self._parse(tag, elem, raw)
        if out is None or len(out) != n or not all(np.isfinite(out)):
            return None
        return np.asarray(out, dtype=np.float64)

    def checked(self, tag, n, keyword, positive=False):
        """n floats of an element the geometry or the values depend on: None when absent or
        empty, _Bad (naming the field) when present but wrong."""
        elem, raw = self._raw(tag)
        if elem is None or (raw is not None and not raw.strip(b" \x00")) or (
                raw is None and self.ds[tag].is_empty):
            return None
        return _checked(self._parse(tag, elem, raw), n, keyword, positive)

    def checked_number(self, tag, default, keyword):
        out = self.checked(tag, 1, keyword)
        return default if out is None else float(out[0])

    def _parse(self, tag, elem, raw):
        try:
            if raw is not None and elem.VR in (None, "DS", "IS"):
                parts = raw.decode("ascii").strip(" \x00").split("\\")
                out = [float(p) for p in parts]
            else:
                value = self.ds[tag].value
                out = [float(v) for v in (value if isinstance(value, (list, tuple)) or hasattr(value, "__len__")
                                          and not isinstance(value, str) else [value])]
        except (TypeError, ValueError, UnicodeDecodeError):
            return None
        return out

    def number(self, tag, default):
        out = self.numbers(tag, 1)
        return default if out is None else float(out[0])

    def us(self, tag, default=None):
        elem, raw = self._raw(tag)
        if elem is None:
            return default
        if raw is not None and elem.VR in (None, "US") and len(raw) == 2:
            return struct.unpack("<H" if elem.is_little_endian else ">H", raw)[0]
        value = self.ds[tag].value
        return default if value is None else int(value)


# tags read through _Header (ints: no keyword lookups per file)
T_SOP, T_MODALITY, T_SERIES = 0x00080018, 0x00080060, 0x0020000E
T_IPP, T_IOP, T_PIXEL_SPACING, T_IMAGER_SPACING = 0x00200032, 0x00200037, 0x00280030, 0x00181164
T_THICKNESS, T_BETWEEN = 0x00180050, 0x00180088
T_SLOPE, T_INTERCEPT, T_DOSE_SCALING, T_GRID_OFFSETS = 0x00281053, 0x00281052, 0x3004000E, 0x3004000C
T_ACQUISITION, T_TEMPORAL, T_TRIGGER, T_ECHO, T_INSTANCE = 0x00200012, 0x00200100, 0x00181060, 0x00180086, 0x00200013
T_FRAMES, T_ROWS, T_COLUMNS, T_SAMPLES, T_PHOTOMETRIC = 0x00280008, 0x00280010, 0x00280011, 0x00280002, 0x00280004
T_PLANAR, T_BITS_ALLOCATED, T_BITS_STORED, T_PIXEL_REPR = 0x00280006, 0x00280100, 0x00280101, 0x00280103
T_EXTENDED_OFFSETS = 0x7FE00001


def _pixel_options(h, ts):
    """pydicom's decoder options (as `pydicom.pixels.utils.as_pixel_options` makes them)."""
    if T_EXTENDED_OFFSETS in h.ds:
        from pydicom.pixels.utils import as_pixel_options
        return as_pixel_options(h.ds, transfer_syntax_uid=ts)
    opts = {"samples_per_pixel": h.us(T_SAMPLES, 1), "photometric_interpretation": h.text(T_PHOTOMETRIC),
            "number_of_frames": int(h.number(T_FRAMES, 1) or 1), "rows": h.us(T_ROWS),
            "columns": h.us(T_COLUMNS), "bits_allocated": h.us(T_BITS_ALLOCATED),
            "bits_stored": h.us(T_BITS_STORED), "pixel_representation": h.us(T_PIXEL_REPR, 0),
            "transfer_syntax_uid": ts}
    planar = h.us(T_PLANAR)
    if planar is not None:
        opts["planar_configuration"] = planar
    return opts


def _frame_count(h):
    """NumberOfFrames (1 when absent; 0, which some writers put for one frame, too)."""
    n = h.checked_number(T_FRAMES, 1.0, "NumberOfFrames")
    if n < 0 or n != int(n) or n > 2 ** 31 - 1:
        raise _Bad(f"NumberOfFrames {n:g} is not a frame count")
    return max(int(n), 1)


def _frames_of(h, path, pixels, nframes):
    """The _Image records of one dataset (one per frame). A geometry or rescale value that
    is present but wrong (not finite, a pixel size outside 1 nm to 1 km) raises _Bad."""
    ds = h.ds
    sop = h.text(T_SOP) or path
    top_ipp = h.checked(T_IPP, 3, "ImagePositionPatient")
    top_iop = h.checked(T_IOP, 6, "ImageOrientationPatient")
    top_ps = h.checked(T_PIXEL_SPACING, 2, "PixelSpacing", positive=True)
    if top_ps is None:
        top_ps = h.checked(T_IMAGER_SPACING, 2, "ImagerPixelSpacing", positive=True)
    slope = h.checked_number(T_SLOPE, 1.0, "RescaleSlope")
    intercept = h.checked_number(T_INTERCEPT, 0.0, "RescaleIntercept")
    if T_DOSE_SCALING in ds:
        slope = h.checked_number(T_DOSE_SCALING, 1.0, "DoseGridScaling")
    base_order = (h.number(T_ACQUISITION, 0), h.number(T_TEMPORAL, 0), h.number(T_TRIGGER, 0),
                  h.number(T_ECHO, 0), h.number(T_INSTANCE, 0))
    per_frame = ds.get("PerFrameFunctionalGroupsSequence") if nframes > 1 else None
    if per_frame and len(per_frame) == nframes:
        shared = ds.get("SharedFunctionalGroupsSequence")
        shared = shared[0] if shared else None
        images = []
        for f, item in enumerate(per_frame):
            groups = (item, shared)
            ipp = _floats(_group_value(groups, "PlanePositionSequence", "ImagePositionPatient"), 3,
                          "ImagePositionPatient")
            iop = _floats(_group_value(groups, "PlaneOrientationSequence", "ImageOrientationPatient"), 6,
                          "ImageOrientationPatient")
            ps = _floats(_group_value(groups, "PixelMeasuresSequence", "PixelSpacing"), 2, "PixelSpacing",
                         positive=True)
            s = _number(_group_value(groups, "PixelValueTransformationSequence", "RescaleSlope"), slope,
                        "RescaleSlope")
            b = _number(_group_value(groups, "PixelValueTransformationSequence", "RescaleIntercept"), intercept,
                        "RescaleIntercept")
            content = item.get("FrameContentSequence")
            order = base_order
            if content:
                c = content[0]
                idx = tuple(int(v) for v in (c.get("DimensionIndexValues") or []) if str(v).lstrip("-").isdigit())
                order = (_order_number(c.get("TemporalPositionIndex")), _order_number(c.get("StackID"))) \
                    + idx + (f,)
            images.append(_Image(path, f, nframes, ipp if ipp is not None else top_ipp,
                                 iop if iop is not None else top_iop, ps if ps is not None else top_ps,
                                 s, b, order, sop, pixels))
        return images
    if nframes > 1:
        offsets = h.checked(T_GRID_OFFSETS, nframes, "GridFrameOffsetVector")
        if offsets is None:
            step = h.number(T_BETWEEN, 0.0) or h.number(T_THICKNESS, 0.0) or 1.0
            offsets = np.arange(nframes) * step
        images = []
        for f in range(nframes):
            ipp = None
            if top_ipp is not None and top_iop is not None:
                n = np.cross(top_iop[:3], top_iop[3:])
                ipp = top_ipp + offsets[f] * n
            images.append(_Image(path, f, nframes, ipp, top_iop, top_ps, slope, intercept,
                                 base_order + (f,), sop, pixels))
        return images
    return [_Image(path, 0, 1, top_ipp, top_iop, top_ps, slope, intercept, base_order, sop, pixels)]


def _units(ds, modality):
    if modality == "CT":
        rtype = str(ds.get("RescaleType", "") or "").upper()
        return "HU" if rtype in ("", "HU") else rtype
    if modality == "RTDOSE":
        u = str(ds.get("DoseUnits", "") or "")
        return {"GY": "Gy", "RELATIVE": ""}.get(u.upper(), u)
    if modality == "PT":
        return str(ds.get("Units", "") or "")
    return ""


def _size_problem(h, kind, ts, rows, cols, nframes, available, length):
    """Why the pixel data the header describes cannot be in the `available` bytes after it
    (None when it can): absurd Rows, Columns or NumberOfFrames are refused here, from the
    header, before anything is allocated. `length`: the uncompressed pixel data element's
    own length where known, which must be what the header describes (a wrong
    BitsAllocated would otherwise read part of the data as the whole)."""
    bits = h.us(T_BITS_ALLOCATED) or 1
    need = (rows * cols * nframes * (h.us(T_SAMPLES, 1) or 1) * bits + 7) // 8
    if ts == TS_DEFLATED:
        least, how = need // DEFLATE_RATIO, "even deflated"
    elif kind == "part10" and ts and _encapsulated(ts):
        least, how = 8 * nframes, "compressed (8 bytes a frame at least)"     # one item per frame
    else:
        least, how = need, "uncompressed"
    if least <= available:
        if length is not None and length not in (need, need + 1) and length <= available:    # + 1: even padding
            return (f"its pixel data holds {length} bytes, but Rows {rows} x Columns {cols} x NumberOfFrames "
                    f"{nframes} at {bits} bits (BitsAllocated) make {need}: the header is wrong")
        return None
    if available < 0:
        return "the file is truncated or corrupt: its header runs past the end of the file"
    return (f"the file is truncated or corrupt: its Rows {rows} x Columns {cols} x NumberOfFrames {nframes} "
            f"at {bits} bits need {least} bytes of pixel data {how}, only {available} follow the header "
            "(the header is inconsistent with the file size)")


def _native_length(fp, offset, ts):
    """The value length of the native (uncompressed) pixel data element at `offset`, or None."""
    uid = pydicom.uid.UID(ts)
    if not uid.is_transfer_syntax or uid.is_compressed:
        return None
    fp.seek(offset)
    head = fp.read(12)
    order = "<" if uid.is_little_endian else ">"
    if len(head) < 8:
        return None
    group, element = struct.unpack(order + "HH", head[:4])
    if (group << 16 | element) not in PIXEL_KEYWORDS:
        return None
    if uid.is_implicit_VR:
        length = struct.unpack(order + "L", head[4:8])[0]
    elif len(head) == 12:
        length = struct.unpack(order + "L", head[8:12])[0]
    else:
        return None
    return None if length == 0xFFFFFFFF else length


def _encapsulated(ts):
    uid = pydicom.uid.UID(ts)
    return not uid.is_transfer_syntax or uid.is_compressed     # an unknown syntax: assume compressed


def _series_of(series, h, ds, path, modality):
    uid = _safe_uid(h.text(T_SERIES)) or f"(no valid series UID: {os.path.dirname(path)})"
    s = series.get(uid)
    if s is None:       # made whole before it joins: a header that fails here leaves no series without images
        s = _Series(uid)
        s.modality = modality
        desc = _safe_text(ds.get("SeriesDescription", ""))
        if not desc:
            number = h.number(0x00200011, None)          # SeriesNumber
            desc = f"{modality or 'DICOM'} series {number:g}" if number is not None else (modality or "DICOM series")
        s.description = desc
        s.units = _units(ds, modality)
        s.first_header = {"thickness": h.number(T_THICKNESS, 0.0), "between": h.number(T_BETWEEN, 0.0)}
        series[uid] = s
    return s


def _read_file(series, non_images, path, kind, emitted):
    """Add one file's images to its series. Raises for a header that cannot be read at all
    (the file is skipped, with a note); a header value that is present but wrong (a
    geometry value, the size against the file's) becomes a problem of its series."""
    with open(path, "rb") as fp:
        ds = pydicom.dcmread(fp, stop_before_pixels=True, specific_tags=_header_tags(), force=(kind == "raw"))
        offset = fp.tell()      # pydicom stops at the start of the pixel data element
        size = os.fstat(fp.fileno()).st_size
        meta = getattr(ds, "file_meta", None)
        ts = str(meta.get("TransferSyntaxUID", "")) if meta is not None else ""
        length = _native_length(fp, offset, ts) if kind == "part10" and _safe_uid(ts) and ts != TS_DEFLATED \
            else None
    if any("End of file" in text for text in emitted):
        del emitted[:]          # said by the 'could not be read' note instead
        raise _Bad("the header is cut short")
    if "SOPClassUID" not in ds and "Rows" not in ds and "Modality" not in ds:
        raise _Bad("no DICOM elements could be read")
    if "DirectoryRecordSequence" in ds:
        return
    h = _Header(ds)
    rows, cols = h.us(T_ROWS), h.us(T_COLUMNS)
    modality = _safe_text(h.text(T_MODALITY), 16, ascii=True)
    if not rows or not cols:
        non_images[modality or "?"] = non_images.get(modality or "?", 0) + 1
        return
    key = (int(rows), int(cols))
    s = _series_of(series, h, ds, path, modality)
    s.files.append(path)
    try:
        if ts and not _safe_uid(ts):
            raise _Bad("TransferSyntaxUID is not a UID")
        nframes = _frame_count(h)
        # deflated: pydicom inflates the whole file, so its position says nothing
        available = size if ts == TS_DEFLATED else size - offset - 8      # 8: the element's tag and length
        problem = _size_problem(h, kind, ts, *key, nframes, available, length)
        if problem:
            raise _Bad(problem)
        pixels = None
        if kind == "part10" and ts not in ("", TS_DEFLATED):
            pixels = (offset, _pixel_options(h, pydicom.uid.UID(ts)))
        images = _frames_of(h, path, pixels, nframes)
        samples = (h.us(T_SAMPLES, 1), _safe_text(h.text(T_PHOTOMETRIC), 16, ascii=True))
    except Exception as exc:        # _Bad, or a value pydicom cannot convert
        why = str(exc) if isinstance(exc, _Bad) else f"the header is corrupt ({_why(exc)})"
        s.problems.append(f"{_name(path)}: {why}")
        s.shapes.setdefault(key, 0)
        return
    s.images.extend(images)
    s.shapes[key] = s.shapes.get(key, 0) + len(images)
    s.samples[samples] = s.samples.get(samples, 0) + len(images)
    s.syntaxes.setdefault(ts, path)


def _scan_headers(files, progress, notes, caught):
    """{series uid: _Series} of the image files, read from their headers one by one
    (`_read_file`); notes collect what was skipped."""
    series = {}
    unreadable, non_images = [], {}
    total, found = len(files), 0
    for n, path in enumerate(files):
        progress(n, total)
        kind = _sniff(path)
        if not kind:
            continue
        found += 1
        try:
            with caught.capture(path) as emitted:
                _read_file(series, non_images, path, kind, emitted)
        except ImportCancelled:
            raise
        except Exception as exc:
            unreadable.append((path, exc))
    progress(total, total)
    if unreadable:
        path, exc = unreadable[0]
        notes.append(f"{len(unreadable)} file(s) could not be read and were skipped "
                     f"(truncated or corrupt?), e.g. {_name(path)}: {_why(exc)}")
    if non_images and series:       # a slice whose Rows were lost would otherwise vanish silently
        listed = ", ".join(f"{c} {m}" for m, c in sorted(non_images.items()))
        notes.append(f"{sum(non_images.values())} DICOM file(s) without an image were skipped ({listed})")
    return series, unreadable, non_images, found


def _no_images_message(path, unreadable, non_images):
    where = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    parts = [f"no DICOM images found in {where!r}"]
    if non_images:
        listed = ", ".join(f"{c} {m}" for m, c in sorted(non_images.items()))
        parts.append(f"{sum(non_images.values())} DICOM file(s) without pixel data ({listed})")
    if unreadable:
        p, exc = unreadable[0]
        parts.append(f"{len(unreadable)} unreadable file(s), e.g. {_name(p)}: {_why(exc)}")
    return "; ".join(parts) if len(parts) == 1 else parts[0] + " (" + "; ".join(parts[1:]) + ")"


def _scan(path, options, progress, notes, caught):
    files, chosen = _collect(path, notes, options, progress, caught)
    series, unreadable, non_images, found = _scan_headers(files, progress, notes, caught)
    if not found:
        where = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
        raise ScanImportError(f"no DICOM files found in {where!r} ({len(files)} file(s) checked)")
    if not series:
        if len(unreadable) == 1 and not non_images:
            p, exc = unreadable[0]
            raise ScanImportError(f"cannot read {_name(p)}: the file is truncated or corrupt ({_why(exc)})")
        raise ScanImportError(_no_images_message(path, unreadable, non_images))
    ordered = sorted(series.values(), key=lambda s: (-s.slice_count, -_pixels(s), s.uid))
    chosen_uid = ""
    if chosen is not None:
        for s in ordered:
            if chosen in s.files:
                chosen_uid = s.uid
                break
    return ordered, chosen_uid


def _pixels(s):
    (rows, cols), _ = max(s.shapes.items(), key=lambda kv: kv[1])
    return rows * cols


def _refuse_problems(s):
    if s.problems:
        more = f" (and {len(s.problems) - 1} more file(s) like it)" if len(s.problems) > 1 else ""
        raise ScanImportError(f"{s.problems[0]}{more}")


def list_series(path, progress=no_progress, options=None):
    """The image series under `path`, largest first, from their headers alone (no pixel
    data is read or allocated). A series with a file whose header is wrong is refused,
    as its import would be."""
    caught = _LibraryNotes()
    ordered, _ = _scan(path, options or ReadOptions(), progress, [], caught)
    for s in ordered:
        _refuse_problems(s)
    return [s.info() for s in ordered]


# ---------------------------------------------------------------------------
# geometry

def _check_consistent(s):
    colour = [(spp, photo) for spp, photo in s.samples if spp != 1]
    if colour:
        spp, photo = colour[0]
        raise ScanImportError(
            f"{s.label} holds colour images ({photo or 'RGB'}, {spp} samples per pixel); "
            "only grey-scale scans (one sample per pixel) can be imported as a volume")
    for _, photo in s.samples:
        if photo and photo not in ("MONOCHROME1", "MONOCHROME2"):
            raise ScanImportError(f"{s.label} holds {photo} images; only grey-scale "
                                  "(MONOCHROME1/2) scans can be imported as a volume")
    if len(s.shapes) > 1:
        listed = ", ".join(f"{c} image(s) of {r}x{k}" for (r, k), c in sorted(s.shapes.items(), key=lambda kv: -kv[1]))
        raise ScanImportError(f"{s.label} mixes image sizes (rows x columns): {listed}")
    iops = [im.orientation for im in s.images if im.orientation is not None]
    if iops and len(iops) != len(s.images):
        raise ScanImportError(f"{s.label}: {len(s.images) - len(iops)} of {len(s.images)} "
                              "images have no ImageOrientationPatient")
    if iops:
        ref = iops[0]
        bad = [im for im in s.images if np.max(np.abs(im.orientation - ref)) > 1e-3]
        if bad:
            raise ScanImportError(
                f"{s.label} mixes image orientations: {len(bad)} of {len(s.images)} images "
                f"(e.g. {_name(bad[0].path)}: {_fmt(bad[0].orientation)}) differ from {_fmt(ref)}")
    spacings = [im.pixel_spacing for im in s.images if im.pixel_spacing is not None]
    if spacings:
        ref = spacings[0]
        bad = [im for im in s.images if im.pixel_spacing is None
               or np.max(np.abs(im.pixel_spacing - ref)) > 1e-4 * max(1.0, float(np.max(ref)))]
        if bad:
            other = bad[0].pixel_spacing
            raise ScanImportError(
                f"{s.label} has inconsistent pixel spacing: {len(bad)} of {len(s.images)} "
                f"images (e.g. {_name(bad[0].path)}: {_fmt(other) if other is not None else 'none'}) "
                f"differ from {_fmt(ref)} mm")


def _fmt(v):
    return "[" + ", ".join(f"{x:g}" for x in v) + "]"


def _dedupe(images, warnings):
    seen, out, dup = set(), [], 0
    for im in images:
        key = (im.sop, im.frame)
        if key in seen:
            dup += 1
            continue
        seen.add(key)
        out.append(im)
    if dup:
        warnings.append(f"{dup} duplicate image(s) (the same SOP Instance UID twice) were ignored")
    return out


def _clusters(images, tol):
    """Images sorted by z, grouped where z agrees within tol."""
    images = sorted(images, key=lambda im: im.z)
    groups = [[images[0]]]
    for im in images[1:]:
        if im.z - groups[-1][0].z > tol:
            groups.append([im])
        else:
            groups[-1].append(im)
    return groups


def _pick_volume(s, images, time_index, warnings):
    """One image per position: a series with n images at every position holds n volumes."""
    zs = np.sort(np.array([im.z for im in images]))
    steps = np.diff(zs)
    real = steps[steps > 1e-3]
    tol = max(1e-3, 0.05 * float(np.median(real))) if real.size else 1e-3
    groups = _clusters(images, tol)
    sizes = {len(g) for g in groups}
    if sizes == {1}:
        _check_time(s, time_index, 1)
        return [g[0] for g in groups]
    if len(sizes) > 1:
        counts = {}
        for g in groups:
            counts[len(g)] = counts.get(len(g), 0) + 1
        listed = ", ".join(f"{c} position(s) with {n} image(s)" for n, c in sorted(counts.items()))
        worst = max(groups, key=len)
        raise ScanImportError(
            f"{s.label} has several images at some slice positions but not at all "
            f"({listed}; e.g. {len(worst)} at {worst[0].z:.2f} mm along the slice normal: "
            f"{', '.join(_name(im.path) for im in worst[:3])}); cannot tell which belong together")
    n = sizes.pop()
    _check_time(s, time_index, n)
    warnings.append(f"{s.label} holds {n} images at each slice position (echoes, phases "
                    f"or time points); read volume {time_index} of {n} (ordered by acquisition, temporal "
                    "position, trigger time, echo, instance number)")
    return [sorted(g, key=lambda im: im.order)[time_index] for g in groups]


def _check_time(s, time_index, n):
    """The time point (volume) asked for exists among the n images at each slice position."""
    if not 0 <= time_index < n:
        choose = "0" if n == 1 else f"0 to {n - 1}"
        raise ScanImportError(f"{s.label}: time point {time_index} does not exist; the series holds {n} "
                              f"volume{'s' if n != 1 else ''} ({n} image{'s' if n != 1 else ''} per slice "
                              f"position; choose {choose})")


def _need_two(s, images):
    if len(images) < 2:
        where = "" if len(s.images) == 1 else f" (per slice position; {len(s.images)} images in all)"
        raise ScanImportError(f"{s.label} holds one 2D image{where}: a single image is not "
                              "a volume; import a series of slices or a multi-frame object")


def _fallback_order(s, images, warnings):
    """No usable positions: InstanceNumber order, spacing from the header."""
    images = sorted(images, key=lambda im: (im.order[-1], im.path, im.frame))
    hdr = s.first_header or {}
    step = hdr.get("between") or hdr.get("thickness") or 1.0
    for k, im in enumerate(images):
        im.k = k
    axial = "" if images[0].orientation is not None else ", orientation assumed axial"
    warnings.append(f"{s.label} has no ImagePositionPatient/ImageOrientationPatient: slices "
                    f"are ordered by InstanceNumber and spaced {step:g} mm (from the header){axial}")
    return images, step


def _axes(s, iop):
    """Row, column and slice-normal unit vectors of an ImageOrientationPatient, which must
    be orthonormal within IOP_TOLERANCE (beyond rounding, it is a broken header: writing
    it would shear the volume silently)."""
    row, col = iop[:3], iop[3:]
    nr, nc = float(np.linalg.norm(row)), float(np.linalg.norm(col))
    cos = float(row @ col) / (nr * nc) if nr > 0 and nc > 0 else 1.0
    if abs(nr - 1) > IOP_TOLERANCE or abs(nc - 1) > IOP_TOLERANCE or abs(cos) > IOP_TOLERANCE:
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        raise ScanImportError(
            f"{s.label}: ImageOrientationPatient {_fmt(iop)} is not orthonormal: its row and column "
            f"directions are {angle:.4g} degrees apart (must be 90) and {nr:.4g} and {nc:.4g} long (must be 1)")
    row, col = row / nr, col / nc
    normal = np.cross(row, col)
    return row, col, normal / np.linalg.norm(normal)


def _check_matrix(s, mat):
    """The index -> patient matrix is finite, with voxel sizes from MIN_SPACING_MM to MAX_SPACING_MM."""
    sizes = np.linalg.norm(mat[:3, :3], axis=0)
    if not np.all(np.isfinite(mat)) or np.any(sizes < MIN_SPACING_MM) or np.any(sizes > MAX_SPACING_MM):
        raise ScanImportError(f"{s.label}: the voxel geometry (voxel sizes {_fmt(sizes)} mm, origin "
                              f"{_fmt(mat[:3, 3])}) is not finite or not a usable size")
    return mat


def _geometry(s, options, warnings):
    """(images in k order with .k set, grid slice count, 4x4 index_to_patient)."""
    images = _dedupe(s.images, warnings)
    _need_two(s, images)
    ps = images[0].pixel_spacing
    if ps is None:
        ps = np.array([1.0, 1.0])
        warnings.append(f"{s.label} has no PixelSpacing: 1 mm pixels assumed")
    have_geometry = all(im.position is not None and im.orientation is not None for im in images)
    if not have_geometry:
        _check_time(s, options.time_index, 1)      # no positions: every image is a slice of one volume
        images, step = _fallback_order(s, images, warnings)
        iop = images[0].orientation if images[0].orientation is not None else np.array([1.0, 0, 0, 0, 1, 0])
        row, col, normal = _axes(s, iop)
        origin = images[0].position if images[0].position is not None else np.zeros(3)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = row * ps[1], col * ps[0], normal * step, origin
        return images, len(images), _check_matrix(s, m)

    row, col, normal = _axes(s, images[0].orientation)
    for im in images:
        im.z = float(im.position @ normal)
    images = _pick_volume(s, images, options.time_index, warnings)
    _need_two(s, images)

    z = np.array([im.z for im in images])
    steps = np.diff(z)
    m0 = float(np.median(steps))
    if m0 <= 0:
        raise ScanImportError(f"{s.label}: slice positions do not advance along the slice normal")
    k = np.rint((z - z[0]) / m0).astype(np.int64)
    # least-squares fit of z = z0 + k * step, then of the full positions P = P0 + k * v
    step = float(np.polyfit(k, z, 1)[0]) if k[-1] > 0 else m0
    k = np.rint((z - z[0]) / step).astype(np.int64)
    if np.any(np.diff(k) < 1):
        raise ScanImportError(_irregular_message(s, z, steps))
    a = np.stack([np.ones_like(k, dtype=np.float64), k.astype(np.float64)], axis=1)
    pos = np.stack([im.position for im in images])
    coef, *_ = np.linalg.lstsq(a, pos, rcond=None)
    origin, v = coef[0], coef[1]
    step = float(v @ normal)
    dev = np.abs((pos - origin) @ normal - k * step)
    if dev.max() > GRID_FAIL * step:
        raise ScanImportError(_irregular_message(s, z, steps))
    if dev.max() > GRID_WARN * step:
        warnings.append(f"{s.label}: slice positions deviate from a regular grid by up to "
                        f"{dev.max():.3g} mm ({100 * dev.max() / step:.0f}% of the {step:.4g} mm spacing); "
                        "each slice was placed at its nearest grid position")
    inplane = (pos - origin) - np.outer(k, v)
    off = float(np.max(np.linalg.norm(inplane, axis=1)))
    if off > 0.5 * min(float(ps.min()), step):
        raise ScanImportError(f"{s.label}: slice positions do not lie on a straight line "
                              f"(off by up to {off:.3g} mm); it is not one regular stack")
    shear = v - step * normal
    if np.linalg.norm(shear) > 0.01 * step:
        tilt = np.degrees(np.arctan2(np.linalg.norm(shear), step))
        warnings.append(f"{s.label}: slices are sheared by {tilt:.1f} degrees (gantry tilt); "
                        "the volume keeps the true sheared geometry")

    count = int(k[-1]) + 1
    if count > MAX_FILL * len(images):
        raise ScanImportError(
            f"{s.label}: the {len(images)} slices spread over {count} slice positions "
            f"({step:.4g} mm apart); too many are missing to make a volume")
    for im, kk in zip(images, k):
        im.k = int(kk)
    _gap_warnings(s, images, count, step, warnings)
    mat = np.eye(4)
    mat[:3, 0] = row * ps[1]            # i: along a row (columns), PixelSpacing[1]
    mat[:3, 1] = col * ps[0]            # j: down a column (rows), PixelSpacing[0]
    mat[:3, 2] = v
    mat[:3, 3] = origin
    return images, count, _check_matrix(s, mat)


def _irregular_message(s, z, steps):
    lo, hi = float(steps.min()), float(steps.max())
    return (f"{s.label}: slice positions are not on a regular grid (steps between "
            f"{lo:.4g} and {hi:.4g} mm along the slice normal, from {z[0]:.2f} to {z[-1]:.2f} mm); "
            "it cannot be one volume without resampling")


def _gap_warnings(s, images, count, step, warnings):
    if count == len(images):
        return
    gaps = []
    for a, b in zip(images[:-1], images[1:]):
        if b.k - a.k > 1:
            gaps.append(f"between positions {a.z:.2f} and {b.z:.2f} mm along the slice normal "
                        f"(slices {a.k} and {b.k} of the volume, files {_name(a.path)} and {_name(b.path)}; "
                        f"{b.k - a.k - 1} missing)")
    missing = count - len(images)
    shown = "; ".join(gaps[:5]) + (f"; and {len(gaps) - 5} more gap(s)" if len(gaps) > 5 else "")
    warnings.append(f"{s.label} is missing {missing} slice(s) of {count} "
                    f"(spacing {step:.4g} mm): {shown}. The volume keeps its true geometry: the missing "
                    "slices were filled by linear interpolation between the slices either side of each gap")


# ---------------------------------------------------------------------------
# pixels

def _check_decoders(s):
    from pydicom.pixels.decoders.base import get_decoder
    from pydicom.uid import UID
    for ts, path in s.syntaxes.items():
        if not ts:
            continue
        uid = UID(ts)
        try:
            if uid.is_transfer_syntax and not uid.is_compressed:
                continue
            decoder = get_decoder(uid)
        except (NotImplementedError, ValueError):
            raise ScanImportError(
                f"{s.label} is compressed with {uid.name} ({ts}), which pydicom cannot "
                "decode; convert it to uncompressed DICOM (e.g. dcmtk `dcmdjpeg`, gdcm `gdcmconv --raw`)") from None
        if not decoder.is_available:
            needs = "; ".join(decoder.missing_dependencies) or "a decoder plugin"
            raise ScanImportError(
                f"{s.label} is compressed with {uid.name}, and no decoder for it is "
                f"installed. Install one of: {needs} (into Blender's Python), or convert the series to "
                "uncompressed DICOM (e.g. gdcm `gdcmconv --raw`, dcmtk `dcmdjpeg`/`dcmdjpls`)")


def _open_pixels(im, f):
    """Position f at the value of the pixel data element found by the header pass and
    return pydicom's decoder options for it (what `pydicom.pixels.pixel_array` does after
    parsing the header again, which this skips)."""
    offset, opts = im.pixels
    ts = opts["transfer_syntax_uid"]
    f.seek(offset)
    head = f.read(8)
    if len(head) < 8:
        raise EOFError("the file ends before its pixel data")
    order = "<" if ts.is_little_endian else ">"
    group, elem = struct.unpack(order + "HH", head[:4])
    keyword = PIXEL_KEYWORDS.get((group << 16) | elem)
    if keyword is None:
        raise ValueError(f"no pixel data element where the header ends (found ({group:04X},{elem:04X}))")
    opts = dict(opts, pixel_keyword=keyword)
    if not ts.is_implicit_VR:
        opts["pixel_vr"] = head[4:6].decode("ascii")
        f.read(4)   # pixel data VRs have a 32-bit length after two reserved bytes
    return opts


def _dataset_pixels(path):
    """pixel_array through a full dcmread: Deflated files and files without a file meta
    header (their transfer syntax is the encoding pydicom found)."""
    ds = pydicom.dcmread(path, force=True)
    meta = ds.file_meta
    if "TransferSyntaxUID" not in meta:
        implicit, little = ds.original_encoding
        meta.TransferSyntaxUID = (pydicom.uid.ImplicitVRLittleEndian if implicit else
                                  pydicom.uid.ExplicitVRLittleEndian if little else pydicom.uid.ExplicitVRBigEndian)
    return ds.pixel_array


def _decoded(im, decode):
    """Run decode() with pydicom's errors turned into a message about the file."""
    try:
        return decode()
    except (ImportCancelled, ScanImportError):
        raise
    except Exception as exc:
        what = "the pixel data" if im.nframes == 1 else "a frame"
        raise ScanImportError(f"cannot read {what} of {_name(im.path)}: the file is truncated or "
                              f"corrupt ({_why(exc)})") from None


NATIVE_LITTLE_ENDIAN = ("1.2.840.10008.1.2", "1.2.840.10008.1.2.1")   # Implicit / Explicit VR LE


def _is_plain(opts, rows, cols):
    """Uncompressed little-endian integer grey-scale pixels of one frame: read directly."""
    return (opts["transfer_syntax_uid"] in NATIVE_LITTLE_ENDIAN and opts.get("pixel_keyword") == "PixelData"
            and opts.get("samples_per_pixel", 1) == 1 and int(opts.get("number_of_frames") or 1) == 1
            and opts.get("bits_allocated") in (8, 16, 32)
            and (opts.get("rows"), opts.get("columns")) == (rows, cols))


def _plain_pixels(f, opts, rows, cols):
    """What pydicom's native decoder returns for `_is_plain` pixel data (f at the value),
    without its per-call setup: the values as stored, the unused high bits
    (Bits Stored < Bits Allocated) ignored by the same shift pydicom applies."""
    bits = opts["bits_allocated"]
    arr = np.empty((rows, cols), dtype=f"<{'i' if opts.get('pixel_representation', 0) else 'u'}{bits // 8}")
    got = f.readinto(memoryview(arr).cast("B"))
    if got != arr.nbytes:
        raise ValueError(f"the pixel data ends after {got} of {arr.nbytes} bytes")
    stored = opts.get("bits_stored") or bits
    if stored < bits:
        np.left_shift(arr, bits - stored, out=arr)
        np.right_shift(arr, bits - stored, out=arr)
    return arr


def _decode(im, rows, cols):
    """The 2D pixel array of a single-frame file."""
    def decode():
        if im.pixels is None:
            return _dataset_pixels(im.path)
        from pydicom.pixels.decoders.base import get_decoder
        with open(im.path, "rb") as f:
            opts = _open_pixels(im, f)
            if _is_plain(opts, rows, cols):
                return _plain_pixels(f, opts, rows, cols)
            return get_decoder(opts["transfer_syntax_uid"]).as_array(f, validate=True, as_view=True, **opts)[0]
    arr = _decoded(im, decode)
    if arr.shape != (rows, cols):
        raise ScanImportError(f"{_name(im.path)}: pixel data of shape {arr.shape} does not match its "
                              f"{rows}x{cols} header")
    return arr


def _store(slot, pixels, slope, intercept):
    """slot (a contiguous float32 slice of the volume) = pixels * slope + intercept, in one
    pass over the slice where the rescale allows."""
    if slope != 1.0:
        np.multiply(pixels, np.float32(slope), out=slot, dtype=np.float32, casting="unsafe")
        if intercept != 0.0:
            np.add(slot, np.float32(intercept), out=slot)
    elif intercept != 0.0:      # cast and shift in one pass
        np.add(pixels, np.float32(intercept), out=slot, dtype=np.float32, casting="unsafe")
    else:
        np.copyto(slot, pixels, casting="unsafe")


def _fill_gaps(buf, present, step_done):
    """Linear interpolation of the grid slices no image landed on (buf is slice-major)."""
    have = np.flatnonzero(present)
    for k in np.flatnonzero(~present):
        hi = have[np.searchsorted(have, k)]
        lo = have[np.searchsorted(have, k) - 1]
        t = np.float32((k - lo) / (hi - lo))
        out = buf[k]
        np.multiply(buf[lo], np.float32(1) - t, out=out)
        out += t * buf[hi]
        step_done()


def _read_pixels(images, buf, rows, cols, progress, done, total, caught):
    """Decode every image into its slice buf[k] (buf: (count, rows, columns) float32)."""
    present = np.zeros(buf.shape[0], dtype=bool)
    by_file = {}
    for im in images:
        if im.nframes > 1:
            by_file.setdefault(im.path, []).append(im)
    counter = [done]

    def tick():
        counter[0] += 1
        progress(counter[0], total)

    handled = set()
    for im in images:
        if im.nframes == 1:
            with caught.capture(im.path):
                _store(buf[im.k], _decode(im, rows, cols), im.slope, im.intercept)
            present[im.k] = True
            tick()
            continue
        if im.path in handled:
            continue
        handled.add(im.path)
        wanted = {fim.frame: fim for fim in by_file[im.path]}
        with caught.capture(im.path):
            for f, pixels in _iter_frames(im, rows, cols):
                fim = wanted.get(f)
                if fim is not None:
                    _store(buf[fim.k], pixels, fim.slope, fim.intercept)
                    present[fim.k] = True
                    tick()
    if not present.all():
        _fill_gaps(buf, present, tick)


def _iter_frames(im, rows, cols):
    """(frame index, 2D pixels) of a multi-frame file, one frame at a time where pydicom can."""
    if im.pixels is None:
        arr = _decoded(im, lambda: _dataset_pixels(im.path))
        arr = arr[None] if arr.ndim == 2 else arr
        if arr.shape[1:] != (rows, cols) or arr.shape[0] != im.nframes:
            raise ScanImportError(f"{_name(im.path)}: pixel data of shape {arr.shape} does not match its "
                                  f"header ({im.nframes} frames of {rows}x{cols})")
        yield from enumerate(arr)
        return
    from pydicom.pixels.decoders.base import get_decoder
    with open(im.path, "rb") as f:
        opts = _decoded(im, lambda: _open_pixels(im, f))
        frames = _decoded(im, lambda: get_decoder(opts["transfer_syntax_uid"]).iter_array(
            f, validate=True, **opts))
        f_index = 0
        while True:
            item = _decoded(im, lambda: next(frames, None))
            if item is None:
                break
            arr = item[0]
            if arr.shape != (rows, cols):
                raise ScanImportError(f"{_name(im.path)}: frame {f_index} has shape {arr.shape}, the header "
                                      f"says {rows}x{cols}")
            yield f_index, arr
            f_index += 1
    if f_index != im.nframes:
        raise ScanImportError(f"{_name(im.path)}: {f_index} frames decoded, the header says {im.nframes}")


# ---------------------------------------------------------------------------
# the reader

def _pick_series(ordered, chosen_uid, options, warnings):
    wanted = options.series_uid or chosen_uid
    if wanted:
        for s in ordered:
            if s.uid == wanted:
                break
        else:
            listed = ", ".join(f"{x.uid} ({x.description})" for x in ordered[:5])
            raise ScanImportError(f"no series with UID {wanted} here; found: {listed}")
    else:
        s = ordered[0]
    others = [x for x in ordered if x is not s]
    if others:
        listed = "; ".join(f"{x.description!r} ({x.modality}, {x.slice_count} image(s), UID {x.uid})"
                           for x in others[:8])
        more = f"; and {len(others) - 8} more" if len(others) > 8 else ""
        warnings.append(f"{len(ordered)} series found; read {s.description!r} ({s.slice_count} image(s)). "
                        f"The others (pick one with the series option): {listed}{more}")
    return s


def read(path, options=None, progress=no_progress):
    """Read one DICOM series as a Scan (see the module docstring)."""
    options = options or ReadOptions()
    warnings = []
    files = [0]

    def header_progress(done, total):
        # one progress range for both passes: headers count one step a file; the slices
        # that follow are guessed to be as many as the files until they are known
        files[0] = total
        progress(done, 2 * total)

    caught = _LibraryNotes()        # pydicom's and numpy's warnings, as the scan's own
    ordered, chosen_uid = _scan(path, options, header_progress, warnings, caught)
    s = _pick_series(ordered, chosen_uid, options, warnings)
    _refuse_problems(s)
    _check_consistent(s)
    images, count, mat = _geometry(s, options, warnings)
    _check_decoders(s)
    rows, cols = next(iter(s.shapes))
    references.require_memory((cols, rows, count), path)
    # slice-major: each decoded slice is one contiguous write; the [i, j, k] view's k
    # axis is the slowest in memory (vdb.write_scan writes the VDB in memory order)
    buf = allocate_values((count, rows, cols), order="C")
    _read_pixels(images, buf, rows, cols, progress, files[0], files[0] + count, caught)
    return Scan(values=buf.transpose(2, 1, 0), index_to_patient=mat, modality=s.modality, units=s.units,
                source=str(path), description=s.description, warnings=warnings + caught.lines())
