"""DICOM Segmentation objects (SEG, Segmentation Storage 1.2.840.10008.5.1.4.1.1.66.4) -> the
segments on one voxel lattice, for labelmap.read. bpy-free: pydicom and numpy.

    is_segmentation(path) -> bool       a DICOM file whose SOPClassUID is a SEG's or Modality 'SEG'
    read(path, options, progress) -> Segmentation

What is read: one multi-frame SEG file whose frames are described by its functional groups:
PerFrameFunctionalGroupsSequence (each frame's PlanePositionSequence ImagePositionPatient and
SegmentIdentificationSequence ReferencedSegmentNumber; PlaneOrientationSequence and
PixelMeasuresSequence there or in the SharedFunctionalGroupsSequence), SegmentationType BINARY
(1-bit frames, pydicom unpacks them) or FRACTIONAL (a voxel belongs to the segment where its value
is at least half of MaximumFractionalValue). Not read: SegmentationType LABELMAP, a SEG without
functional groups, a folder of several SEG files.

Geometry, in the convention of the other readers (index (i, j, k) of a voxel centre -> patient
LPS mm): i along a row (ImageOrientationPatient[:3], PixelSpacing[1]), j down a column
(ImageOrientationPatient[3:], PixelSpacing[0]), k along the slice normal. Frames of a segment
come in any order and may be sparse (a segment drawn on a few slices): every distinct position of
every frame is placed on one lattice along the normal, its step the smallest gap between the
positions (or SpacingBetweenSlices where the gaps are whole multiples of it, a segment drawn on
every other slice); slices no frame lands on are background. Gaps that are not whole multiples of
the step are refused: the frames are not one lattice. labelmap.fit then pairs the lattice with
the scan's voxels, or refuses it with its own message.

Segments: segment numbers are the label values; names from SegmentSequence SegmentLabel, colours
from RecommendedDisplayCIELabValue (DICOM's 0-65535 scaled CIELab, D65, converted to sRGB as
dcmtk and 3D Slicer do), else the palette. Where segments overlap the later segment (the higher
number) keeps the voxel and a warning says how many voxels.

Hostile headers get the DICOM reader's checks (dicom.py): the pixel data must fit the bytes the
file holds after its header before anything is allocated, the lattice must fit in memory
(`references.require_memory`, the limit of a scan of its size), geometry values must be finite
and orthonormal; a frame without a position, an orientation or voxel size that differs between
frames, a frame of a segment SegmentSequence does not define are refused in one line naming the
file and the frame, never quoting header text.
"""

import os
import types
from dataclasses import dataclass, field

import numpy as np

from .. import colour_tables, orientation
from . import ReadOptions, Scan, ScanImportError, no_progress, references
from . import dicom
from .streams import library_messages, name_of

SEGMENTATION_STORAGE = "1.2.840.10008.5.1.4.1.1.66.4"
LABEL_MAP_SEGMENTATION_STORAGE = "1.2.840.10008.5.1.4.1.1.66.7"    # SegmentationType LABELMAP (2024)
SEG_CLASSES = (SEGMENTATION_STORAGE, LABEL_MAP_SEGMENTATION_STORAGE)
SAME_POSITION_MM = 0.01     # frames closer than this along the normal lie on one slice (or 5% of
SAME_POSITION = 0.05        # SpacingBetweenSlices: writers that round positions per segment)
MULTIPLE_TOLERANCE = 0.1    # of the step: a gap this far from a whole multiple is no lattice
D65_WHITE = np.array([0.950456, 1.0, 1.088754])        # dcmtk's CIELab white (cielabutil.cc)
XYZ_TO_LINEAR_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                               [-0.9692660, 1.8760108, 0.0415560],
                               [0.0556434, -0.2040259, 1.0572252]])


@dataclass
class SegmentInfo:
    """One segment of SegmentSequence."""
    number: int                 # SegmentNumber: the label value
    name: str
    color: tuple = None         # sRGB 0 to 1, None where the file recommends none


@dataclass
class Segmentation:
    indices: np.ndarray         # uint8 [i, j, k]: n for segments[n - 1], 0 background
    index_to_patient: np.ndarray
    segments: list              # SegmentInfo, in number order
    voxels: list                # voxel count of each segment
    warnings: list = field(default_factory=list)


def is_segmentation(path):
    """True for a DICOM file that is a Segmentation object (its SOPClassUID, or Modality 'SEG')."""
    if dicom.pydicom is None or not os.path.isfile(path):
        return False
    kind = dicom._sniff(path)
    if not kind:
        return False
    try:
        with library_messages():
            ds = dicom.pydicom.dcmread(path, stop_before_pixels=True, force=(kind == "raw"),
                                       specific_tags=["SOPClassUID", "Modality"])
            sop = dicom._safe_uid(ds.get("SOPClassUID", ""))
            modality = dicom._safe_text(ds.get("Modality", ""), 16, ascii=True)
    except Exception:       # unreadable: the scan reader's refusal says why
        return False
    return sop in SEG_CLASSES or modality.upper() == "SEG"


def dicom_lab_to_rgb(value):
    """sRGB (0 to 1) of a RecommendedDisplayCIELabValue: L* = v0 / 65535 * 100,
    a*, b* = v / 65535 * 255 - 128, relative to D65 (as dcmtk's IODCIELabUtil and Slicer)."""
    v = np.asarray(value, np.float64)
    lab = np.array([v[0] * 100.0, v[1] * 255.0, v[2] * 255.0]) / 65535.0 - np.array([0.0, 128.0, 128.0])
    fy = (lab[0] + 16.0) / 116.0
    f = np.array([fy + lab[1] / 500.0, fy, fy - lab[2] / 200.0])
    xyz = np.where(f > 6 / 29, f ** 3, 3 * (6 / 29) ** 2 * (f - 4 / 29)) * D65_WHITE
    linear = np.clip(XYZ_TO_LINEAR_SRGB @ xyz, 0.0, 1.0)
    rgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return tuple(float(c) for c in np.clip(rgb, 0.0, 1.0))


# -- header -----------------------------------------------------------------------------------
def _fail(path, text):
    return ScanImportError(f"{name_of(path)}: {text}")


def _us(value):
    """A whole number of an US/IS element, or None."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return int(number) if np.isfinite(number) and number == int(number) else None


def _segments(ds, path):
    """{segment number: SegmentInfo} of SegmentSequence, a name and colour each."""
    out = {}
    for item in ds.get("SegmentSequence") or []:
        number = _us(item.get("SegmentNumber"))
        if number is None or not 1 <= number <= 65535:
            raise _fail(path, "a SegmentSequence item has no usable SegmentNumber")
        if number in out:
            raise _fail(path, f"SegmentSequence defines segment {number} twice")
        fallback = f"Segment {number}"
        lab = item.get("RecommendedDisplayCIELabValue")
        try:
            lab = [float(v) for v in lab] if lab is not None else None
        except (TypeError, ValueError):
            lab = None
        color = dicom_lab_to_rgb(lab) if lab is not None and len(lab) == 3 and all(
            0 <= v <= 65535 for v in lab) else None
        out[number] = SegmentInfo(number, colour_tables.clean_name(item.get("SegmentLabel", "") or "", fallback),
                                  color)
    return out


def _frames(ds, path, nframes, segments):
    """[(segment number, position, orientation, pixel spacing, header step)] of every frame."""
    per_frame = ds.get("PerFrameFunctionalGroupsSequence")
    if not per_frame:
        raise _fail(path, "holds no frames (no PerFrameFunctionalGroupsSequence): only multi-frame "
                          "segmentations with functional groups are read")
    if len(per_frame) != nframes:
        raise _fail(path, f"its PerFrameFunctionalGroupsSequence describes {len(per_frame)} frames, "
                          f"NumberOfFrames says {nframes}")
    shared = ds.get("SharedFunctionalGroupsSequence")
    shared = shared[0] if shared else None
    frames = []
    for f, item in enumerate(per_frame):
        groups = (item, shared)
        where = f"frame {f + 1} of {nframes}"
        try:
            number = _us(dicom._group_value(groups, "SegmentIdentificationSequence", "ReferencedSegmentNumber"))
            ipp = dicom._floats(dicom._group_value(groups, "PlanePositionSequence", "ImagePositionPatient"), 3,
                                "ImagePositionPatient")
            iop = dicom._floats(dicom._group_value(groups, "PlaneOrientationSequence", "ImageOrientationPatient"),
                                6, "ImageOrientationPatient")
            ps = dicom._floats(dicom._group_value(groups, "PixelMeasuresSequence", "PixelSpacing"), 2,
                               "PixelSpacing", positive=True)
            between = dicom._floats(dicom._group_value(groups, "PixelMeasuresSequence", "SpacingBetweenSlices"),
                                    1, "SpacingBetweenSlices")
            thickness = dicom._floats(dicom._group_value(groups, "PixelMeasuresSequence", "SliceThickness"), 1,
                                      "SliceThickness")
        except dicom._Bad as exc:
            raise _fail(path, f"{where}: {exc}") from None
        if number is None:
            raise _fail(path, f"{where} has no ReferencedSegmentNumber (SegmentIdentificationSequence)")
        if number not in segments:
            raise _fail(path, f"{where} belongs to segment {number}, which its SegmentSequence does not define")
        if ipp is None:
            raise _fail(path, f"{where} has no ImagePositionPatient (PlanePositionSequence): its slice "
                              "cannot be placed")
        if iop is None:
            raise _fail(path, f"{where} has no ImageOrientationPatient (PlaneOrientationSequence)")
        if ps is None:
            raise _fail(path, f"{where} has no PixelSpacing (PixelMeasuresSequence)")
        step = next((float(v[0]) for v in (between, thickness) if v is not None and v[0] > 0), None)
        frames.append((number, ipp, iop, ps, step))
    first = frames[0]
    for f, (_n, _p, iop, ps, _s) in enumerate(frames):
        if np.max(np.abs(iop - first[2])) > 1e-3:
            raise _fail(path, f"its frames lie in different planes: frame {f + 1} has ImageOrientationPatient "
                              f"{dicom._fmt(iop)}, frame 1 {dicom._fmt(first[2])}")
        if np.max(np.abs(ps - first[3])) > 1e-4 * max(1.0, float(np.max(first[3]))):
            raise _fail(path, f"its frames have different pixel sizes: frame {f + 1} {dicom._fmt(ps)} mm, "
                              f"frame 1 {dicom._fmt(first[3])} mm")
    return frames


# -- geometry ---------------------------------------------------------------------------------
def _lattice(path, frames, seg_label):
    """(slice k of each frame, slice count, 4x4 index -> patient) of the frames' positions."""
    row, col, normal = dicom._axes(seg_label, frames[0][2])
    ps = frames[0][3]
    pos = np.stack([fr[1] for fr in frames])
    z = pos @ normal
    header_step = frames[0][4]
    same = max(SAME_POSITION_MM, SAME_POSITION * header_step) if header_step is not None else SAME_POSITION_MM
    order = np.argsort(z, kind="stable")
    distinct = [z[order[0]]]
    for value in z[order[1:]]:
        if value - distinct[-1] > same:
            distinct.append(value)
    distinct = np.array(distinct)
    if len(distinct) == 1:
        if header_step is None:
            raise _fail(path, "all its frames lie on one slice and it gives no SpacingBetweenSlices or "
                              "SliceThickness: its slice spacing is unknown")
        base = header_step
    else:
        base = float(np.min(np.diff(distinct)))
        if header_step is not None and base / header_step > 1 - MULTIPLE_TOLERANCE:
            times = base / header_step      # sparse frames: the header's spacing divides every gap
            if abs(times - round(times)) <= MULTIPLE_TOLERANCE:
                base = header_step
    steps = (distinct - distinct[0]) / base
    if np.max(np.abs(steps - np.round(steps))) > MULTIPLE_TOLERANCE:
        gaps = np.diff(distinct)
        odd = gaps[np.argmax(np.abs(gaps / base - np.round(gaps / base)))]
        raise _fail(path, f"its frame positions are not on one lattice: the gaps between them along the slice "
                          f"normal ({base:.4g} mm the smallest, {odd:.4g} mm) are not whole multiples of one "
                          "spacing; it cannot be one label map without resampling")
    k = np.rint((z - distinct[0]) / base).astype(np.int64)
    count = int(k.max()) + 1
    if count > 1:       # least squares: P = origin + k v (v keeps a gantry tilt's shear, as dicom.py)
        a = np.stack([np.ones(len(k)), k.astype(np.float64)], axis=1)
        coef, *_ = np.linalg.lstsq(a, pos, rcond=None)
        origin, v = coef[0], coef[1]
    else:
        origin, v = pos[0], normal * base
    off = float(np.max(np.linalg.norm(pos - origin - np.outer(k, v), axis=1)))
    if off > 0.5 * min(float(ps.min()), float(np.linalg.norm(v))):
        raise _fail(path, f"its frame positions do not lie on one line along the slice normal (off by up to "
                          f"{off:.3g} mm); it is not one stack of slices")
    mat = np.eye(4)
    mat[:3, 0], mat[:3, 1], mat[:3, 2], mat[:3, 3] = row * ps[1], col * ps[0], v, origin
    return k, count, dicom._check_matrix(seg_label, mat)


# -- the reader -------------------------------------------------------------------------------
def _header(path):
    """(dataset without pixels, offset of its pixel data element, file size, transfer syntax, kind
    ('part10' or 'raw'), the native pixel data element's length or None)."""
    kind = dicom._sniff(path)
    if not kind:
        raise _fail(path, "is not a DICOM file")
    try:
        with open(path, "rb") as fp:
            ds = dicom.pydicom.dcmread(fp, stop_before_pixels=True, force=(kind == "raw"))
            offset = fp.tell()
            size = os.fstat(fp.fileno()).st_size
            meta = getattr(ds, "file_meta", None)
            ts = str(meta.get("TransferSyntaxUID", "")) if meta is not None else ""
            length = dicom._native_length(fp, offset, ts) if kind == "part10" and dicom._safe_uid(ts) \
                and ts != dicom.TS_DEFLATED else None
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    except Exception as exc:
        raise _fail(path, f"cannot be read: the file is truncated or corrupt ({dicom._why(exc)})") from None
    return ds, offset, size, ts, kind, length


def _pixel_checks(path, h, kind, ts, offset, size, length):
    """(rows, columns, frame count, decoder options or None) once the pixel data the header
    describes fits the file; refuses before anything is allocated."""
    rows, cols = h.us(dicom.T_ROWS), h.us(dicom.T_COLUMNS)
    if not rows or not cols:
        raise _fail(path, "holds no frames (no Rows and Columns)")
    if ts and not dicom._safe_uid(ts):
        raise _fail(path, "TransferSyntaxUID is not a UID")
    if (h.us(dicom.T_SAMPLES, 1) or 1) != 1:
        raise _fail(path, "holds colour frames; a segmentation's frames have one sample per pixel")
    nframes = dicom._frame_count(h)
    if offset >= size and ts != dicom.TS_DEFLATED:        # deflated: the position is the inflated stream's
        raise _fail(path, "holds no frames (no pixel data)")
    available = size if ts == dicom.TS_DEFLATED else size - offset - 8
    problem = dicom._size_problem(h, kind, ts, rows, cols, nframes, available, length)
    if problem:
        raise _fail(path, problem)
    pixels = (offset, dicom._pixel_options(h, dicom.pydicom.uid.UID(ts))) \
        if kind == "part10" and ts not in ("", dicom.TS_DEFLATED) else None
    return int(rows), int(cols), nframes, pixels


def _threshold(ds, path):
    """A frame value -> member test: BINARY any value above 0, FRACTIONAL at least half of
    MaximumFractionalValue."""
    kind = dicom._safe_text(ds.get("SegmentationType", ""), 16, ascii=True).upper()
    if kind == "BINARY":
        return 1
    if kind == "FRACTIONAL":
        top = _us(ds.get("MaximumFractionalValue"))
        if top is None or not 1 <= top <= 255:
            raise _fail(path, "a FRACTIONAL segmentation needs a MaximumFractionalValue from 1 to 255")
        return (top + 1) // 2       # value >= top / 2, in whole numbers
    if kind == "LABELMAP":
        raise _fail(path, "is a LABELMAP segmentation, which is not read yet (BINARY and FRACTIONAL are)")
    raise _fail(path, "has no SegmentationType BINARY or FRACTIONAL" if not kind else
                f"has SegmentationType {kind}; BINARY and FRACTIONAL segmentations are read")


def read(path, options=None, progress=no_progress, max_segments=255):
    """The segments of a DICOM SEG file on one lattice (see the module docstring), at most
    max_segments of them with frames (the label map's limit). Raises ScanImportError with one line."""
    options = options or ReadOptions()
    dicom._need_pydicom()
    orientation.parse_override(options.orientation)     # a malformed override reads nothing
    references.require_headroom(path)
    name = name_of(path)
    if options.time_index != 0:
        raise _fail(path, f"time point {options.time_index} does not exist; a segmentation holds one volume "
                          "(choose 0)")
    caught = dicom._LibraryNotes()
    with caught.capture(path):
        ds, offset, size, ts, kind, length = _header(path)
        try:
            h = dicom._Header(ds)
            threshold = _threshold(ds, path)
            rows, cols, nframes, pixels = _pixel_checks(path, h, kind, ts, offset, size, length)
            segments = _segments(ds, path)
            frames = _frames(ds, path, nframes, segments)
        except ScanImportError:
            raise
        except Exception as exc:        # a value pydicom cannot convert
            why = str(exc) if isinstance(exc, dicom._Bad) else f"the header is corrupt ({dicom._why(exc)})"
            raise _fail(path, why) from None
    seg_label = types.SimpleNamespace(label=name, syntaxes={ts: path})
    used = sorted({fr[0] for fr in frames})
    if len(used) > max_segments:
        raise _fail(path, f"holds frames of {len(used)} segments; a label map holds at most {max_segments}")
    code_of = {number: n + 1 for n, number in enumerate(used)}      # segment number order: later wins
    k, count, mat = _lattice(path, frames, seg_label)
    dicom._check_decoders(seg_label)
    references.require_memory((cols, rows, count), path)
    buf = np.zeros((count, rows, cols), np.uint8)      # slice-major, as dicom.read: [i, j, k] is its transpose
    overlap = 0
    first = dicom._Image(path, 0, nframes, None, None, None, 1.0, 0.0, (0,), "", pixels)
    with caught.capture(path):
        for f, arr in dicom._iter_frames(first, rows, cols):
            code = code_of[frames[f][0]]
            slot = buf[k[f]]
            member = arr >= threshold
            overlap += int(np.count_nonzero(member & (slot > 0) & (slot != code)))
            np.copyto(slot, np.uint8(code), where=member & (slot < code))
            progress(f + 1, nframes)
    indices = buf.transpose(2, 1, 0)
    counts = np.bincount(buf.ravel(), minlength=len(used) + 1)[1:]
    warnings = []
    if overlap:
        warnings.append(f"{name}: segments overlap in {overlap} voxels; each holds the later segment's label")
    present = [n for n, c in enumerate(counts) if c > 0]
    if not present:
        raise _fail(path, "holds no labels (every frame is empty)")
    if len(present) < len(used):        # segments whose frames are all empty: numbered without them
        table = np.zeros(len(used) + 1, np.uint8)
        table[[n + 1 for n in present]] = np.arange(1, len(present) + 1)
        np.take(table, buf, out=buf)
        empty = len(used) - len(present)
        warnings.append(f"{name}: {empty} segment{'s' if empty > 1 else ''} with frames but no voxels "
                        f"{'were' if empty > 1 else 'was'} left out")
    scan = Scan(indices, mat, modality="SEG", source=str(path), warnings=warnings)
    orientation.apply_override(scan, options.orientation)
    return Segmentation(scan.values, scan.index_to_patient, [segments[used[n]] for n in present],
                        [int(counts[n]) for n in present], scan.warnings + caught.lines())
