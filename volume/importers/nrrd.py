"""NRRD (.nrrd with attached data, .nhdr detached headers) with pynrrd.

pynrrd parses the header fields (types, sizes, endian, space directions, ...).
The voxels are streamed by the project's code (`streams.ByteStream`), slab by slab
into the float32 output, for raw, gzip and bzip2 encodings: pynrrd's
`read_data` reads a whole file into memory (and for gzip holds the compressed
and the decompressed bytes at once), cannot report progress or be cancelled,
and knows neither of the multi-file forms. pynrrd still reads the ASCII
encoding, and gzip/bzip2 data with "byte skip: -1" (single data file only).

Data files: attached; "data file: NAME"; "data file: FORMAT MIN MAX STEP [SUBDIM]"
(sprintf-style, e.g. slice.%03d.raw 1 40 1, MAX included, STEP may be negative);
"data file: LIST [SUBDIM]" followed by one file name per line. Relative names
are relative to the header's folder, and must lie in it or below it
(references.referenced_file; ReadOptions.allow_external_files lifts that).
"line skip" and "byte skip" apply to every data file, as the NRRD spec says; each
file holds an equal share of the voxels.

Sizes are checked exactly against the data: an uncompressed file with fewer
bytes is refused, and so is one with more, unless "byte skip: -1" says the voxels
are the file's last bytes (the spec's only form with other data in the file); a
compressed stream must decode to exactly the voxels and end the file.

Geometry: index_to_patient columns are the "space directions" of the three
spatial axes (axes with a direction; the others are "none"), translation the
"space origin", converted to LPS from the "space" field:
right-anterior-superior (RAS) flips x and y, left-anterior-superior (LAS) flips
x, left-posterior-superior (LPS) is kept. scanner-xyz, 3D-right-handed and
3D-left-handed (and a header with only "space dimension") carry no anatomical
frame: their coordinates are taken as LPS unchanged, with a warning (ITK and
3D Slicer treat them the same way). Without space directions, "spacings" give
an axis-aligned LPS grid at the origin (a negative spacing mirrors its axis, with a
warning; an unknown (nan) spacing is taken as 1 mm, with a warning). "space units"
of cm, m or um are converted to millimetres. The voxel axes must be finite, of
a positive size and perpendicular (streams.check_axes): a sheared grid is refused.

A fourth axis of size above 1 (kind time, list, vector, ...; or an axis with no
space direction) is the time/volume axis: `options.time_index` picks the
element. Colour axes (RGB-color, ...) and the components of one value per voxel
(kinds vector, 3-vector, covariant-vector, complex, the matrix kinds, ...) are
refused: one component of them would be a silent wrong result.
"""

import math
import re

import numpy as np

from . import Scan, ScanImportError, allocate_values, no_progress
from .references import data_file_names, open_regular, referenced_file, require_memory
from .streams import (ByteStream, Segment, array_volume, check_axes, guarded, name_of, pick_time,
                      repair_non_finite, require_volume, stream_volume, warn_negative)

HEADER_LIMIT = 1 << 20          # a header longer than this is not a header

FRAMES = {      # NRRD space -> matrix taking its coordinates to LPS
    "right-anterior-superior": np.diag([-1.0, -1.0, 1.0]),
    "left-anterior-superior": np.diag([-1.0, 1.0, 1.0]),
    "left-posterior-superior": np.eye(3),
}
SPACE_ALIASES = {"ras": "right-anterior-superior", "las": "left-anterior-superior",
                 "lps": "left-posterior-superior"}
NON_ANATOMICAL = ("scanner-xyz", "3d-right-handed", "3d-left-handed")
COLOUR_KINDS = {"rgb-color", "hsv-color", "xyz-color", "rgba-color", "3-color", "4-color"}
# kinds whose elements are the components of one value per voxel (a displacement field, a
# tensor), not a series of volumes: component 0 alone would be a silent wrong result
COMPONENT_KINDS = {"vector", "covariant-vector", "normal", "point", "complex", "2-vector", "3-vector",
                   "4-vector", "3-gradient", "3-normal", "quaternion", "2d-symmetric-matrix",
                   "2d-masked-symmetric-matrix", "2d-matrix", "2d-masked-matrix", "3d-symmetric-matrix",
                   "3d-masked-symmetric-matrix", "3d-matrix", "3d-masked-matrix"}
SPATIAL_KINDS = {"domain", "space"}
UNIT_MM = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "cm": 10.0, "m": 1000.0,
           "um": 1e-3, "micron": 1e-3, "\u00b5m": 1e-3, "nm": 1e-6}
ENCODINGS = {"raw": "", "gzip": "zlib", "gz": "zlib", "bzip2": "bzip2", "bz2": "bzip2",
             "ascii": "ascii", "text": "ascii", "txt": "ascii"}
DATA_FILE_FIELD = re.compile(r"^\s*data ?file\s*:=?\s*(.*)$", re.IGNORECASE)
FIELDS = {      # the NRRD spec's field names: the only header text a message may quote
    "dimension", "type", "encoding", "sizes", "endian", "content", "space", "space dimension",
    "space directions", "space origin", "space units", "measurement frame", "spacings", "thicknesses",
    "axis mins", "axismins", "axis maxs", "axismaxs", "kinds", "centerings", "labels", "units",
    "min", "max", "old min", "oldmin", "old max", "oldmax", "sample units", "line skip", "lineskip",
    "byte skip", "byteskip", "data file", "datafile", "number", "block size", "blocksize"}


def _invalid_field(nrrd, lines):
    """Which field pynrrd could not parse, by the field's name only (the error's text
    quotes the header); None when it is not a spec field."""
    for line in lines[1:]:
        try:
            nrrd.read_header([lines[0], line])
        except Exception:
            key = line.split(":", 1)[0].strip().lower()
            return key if key in FIELDS else None
    return None


def _read_header(path):
    """(pynrrd header dict, byte offset of attached data, list of data-file names or None)."""
    import nrrd
    name = name_of(path)
    with open_regular(path) as handle:
        magic = handle.readline(64)
        if not magic.startswith(b"NRRD"):
            raise ScanImportError(f"{name}: not a NRRD file (it does not start with 'NRRD')")
        lines = [magic.decode("ascii", "replace").rstrip()]
        listed = None
        while True:
            raw = handle.readline(HEADER_LIMIT)
            if handle.tell() > HEADER_LIMIT:
                raise ScanImportError(f"{name}: the NRRD header has no end (no blank line in the first MB)")
            line = raw.decode("latin-1").rstrip("\r\n")
            if not raw or not line.strip():
                break       # end of file or the blank line before attached data
            if listed is not None:
                listed.append(line.strip())
                continue
            match = DATA_FILE_FIELD.match(line)
            if match and match.group(1).split()[:1] == ["LIST"]:
                listed = []     # the remaining lines of the header are file names
            lines.append(line)
        offset = handle.tell()
    try:
        header = nrrd.read_header(lines)
    except Exception:
        key = _invalid_field(nrrd, lines)
        what = f"its '{key}' field" if key else "a line of it"
        raise ScanImportError(f"{name}: the NRRD header is not valid ({what} cannot be parsed)") from None
    return header, offset, listed


def _field(header, *names, default=None):
    for key in names:
        if key in header:
            return header[key]
    return default


def _data_files(header, listed, path, allow_external):
    """The data files of a detached header (resolved, checked paths), or None for attached data."""
    spec = _field(header, "data file", "datafile")
    if spec is None:
        return None
    try:
        names = data_file_names(str(spec), listed, "data file")
    except ScanImportError as error:
        raise ScanImportError(f"{name_of(path)}: {error}") from None
    return [referenced_file(path, n, allow_external) for n in names]


def _frame(header, warnings):
    """Matrix from the header's space to LPS."""
    space = _field(header, "space")
    if space is None:
        if _field(header, "space directions") is not None:
            warnings.append("the NRRD header names no anatomical space; its coordinates were taken as LPS")
        return np.eye(3)
    key = str(space).strip().lower()
    key = SPACE_ALIASES.get(key.removesuffix("t") if len(key) == 4 else key, key).removesuffix("-time")
    if key in FRAMES:
        return FRAMES[key]
    if key in NON_ANATOMICAL:
        warnings.append(f"NRRD space '{key}' is not anatomical; its x, y, z were taken as patient LPS")
        return np.eye(3)
    raise ScanImportError("the NRRD 'space' field names no space MIDA knows (RAS, LAS, LPS, scanner-xyz, "
                          "3D-right-handed, 3D-left-handed)")


def _unit_scale(header):
    units = _field(header, "space units")
    if units is None:
        return 1.0
    scales = {UNIT_MM.get(str(u).strip().lower(), 1.0) for u in units}
    return scales.pop() if len(scales) == 1 else 1.0


def _geometry(header, sizes, path):
    """(spatial axes, extra axis or None, 4x4 index_to_patient, warnings)."""
    dims = len(sizes)
    warnings = []
    kinds = [str(k).lower() for k in (_field(header, "kinds") or [])]
    directions = _field(header, "space directions")
    if directions is not None:
        directions = np.asarray(directions, dtype=np.float64)
        if directions.ndim != 2 or directions.shape[0] != dims:
            raise ScanImportError("'space directions' does not give one vector (or none) per axis")
        if directions.shape[1] == 4:        # *-time spaces: the 4th coordinate is time
            directions = np.where(np.isfinite(directions), directions, np.nan)[:, :3]
            directions[np.all(directions == 0, axis=1)] = np.nan
        elif directions.shape[1] != 3:
            raise ScanImportError(f"a {directions.shape[1]}D space is not a volume")
        none = np.all(np.isnan(directions), axis=1)         # pynrrd's "none": a non-spatial axis
        for a in range(dims):
            if not none[a] and not np.all(np.isfinite(directions[a])):
                raise ScanImportError(f"'space directions' gives axis {a} a vector that is not finite")
        spatial = [a for a in range(dims) if not none[a]]
    elif len(kinds) == dims:
        spatial = [a for a in range(dims) if kinds[a] in SPATIAL_KINDS]
    else:
        spatial = list(range(min(dims, 3)))
    if len(spatial) < 3:
        raise ScanImportError(
            f"a single image is not a volume (NRRD with {len(spatial)} spatial axes, sizes "
            f"{' x '.join(map(str, sizes))}); import a series or stack of at least two slices")
    if len(spatial) > 3:
        raise ScanImportError(f"NRRD with {len(spatial)} spatial axes is not a 3D volume")
    others = [a for a in range(dims) if a not in spatial and sizes[a] > 1]
    if len(others) > 1:
        raise ScanImportError(f"NRRD with sizes {' x '.join(map(str, sizes))} has more than one non-spatial "
                              "axis; only a single series of volumes can be imported")
    extra = others[0] if others else None
    if extra is not None and len(kinds) == dims and kinds[extra] in COLOUR_KINDS:
        raise ScanImportError(f"colour ({_field(header, 'kinds')[extra]}) voxels are not supported; "
                              "convert to one value per voxel")
    if extra is not None and len(kinds) == dims and kinds[extra] in COMPONENT_KINDS:
        raise ScanImportError(
            f"axis {extra} is a '{kinds[extra]}' axis: each voxel holds {sizes[extra]} components of one "
            "value (a vector or tensor field), and MIDA imports one value per voxel; save one component "
            "or the magnitude as a scalar NRRD (e.g. `unu slice -a "
            f"{extra} -p 0` or 3D Slicer's Vector to Scalar Volume)")
    if directions is not None:
        matrix = directions[spatial].T
        frame = _frame(header, warnings)
    else:
        spacings = np.asarray(_field(header, "spacings", default=[np.nan] * dims), dtype=np.float64)
        if spacings.shape != (dims,):
            raise ScanImportError("'spacings' does not give one number per axis")
        steps = spacings[spatial]
        if np.any(np.isnan(steps)) and "spacings" in header:
            warnings.append(f"'spacings' gives no size for some axes ({', '.join(f'{v:g}' for v in steps)}); "
                            "1 mm was taken for them")
        steps = np.where(np.isnan(steps), 1.0, steps)
        warn_negative(steps, "'spacings'", warnings)
        matrix = np.diag(steps)
        frame = _frame(header, warnings) if _field(header, "space") is not None else np.eye(3)
    origin = np.asarray(_field(header, "space origin", default=[0.0, 0.0, 0.0]), dtype=np.float64)[:3]
    if not np.all(np.isfinite(origin)):
        warnings.append("'space origin' is not finite; the volume was placed at the origin")
        origin = np.zeros(3)
    scale = _unit_scale(header)
    m = np.eye(4)
    m[:3, :3] = frame @ matrix * scale
    m[:3, 3] = frame @ origin * scale
    return spatial, extra, m, warnings


@guarded("NRRD")
def read(path, options, progress=no_progress):
    import nrrd
    name = name_of(path)
    header, offset, listed = _read_header(path)
    missing = [f for f in ("type", "sizes", "encoding") if f not in header]
    if missing:
        raise ScanImportError(f"{name}: the NRRD header lacks the required field '{missing[0]}'")
    sizes = [int(n) for n in header["sizes"]]
    encoding = str(header["encoding"]).lower()
    if min(sizes, default=0) < 1:
        raise ScanImportError(f"{name}: the NRRD 'sizes' must all be at least 1")
    try:
        dtype = nrrd.reader._determine_datatype(header)
    except KeyError:
        raise ScanImportError(f"{name}: the NRRD 'type' field names no voxel type MIDA reads") from None
    except nrrd.NRRDError:      # e.g. no 'endian' for a multi-byte type
        raise ScanImportError(f"{name}: the NRRD header's 'type' needs an 'endian' field") from None
    if int(_field(header, "dimension", default=len(sizes))) != len(sizes):
        raise ScanImportError(f"{name}: 'dimension' does not match the number of sizes")
    if encoding not in ENCODINGS:
        raise ScanImportError(f"{name}: the NRRD 'encoding' is not one MIDA reads (raw, gzip, bzip2 or ascii)")
    try:
        spatial, extra, index_to_patient, warnings = _geometry(header, sizes, path)
    except ScanImportError as error:
        raise ScanImportError(f"{name}: {error}") from None
    check_axes(index_to_patient[:3, :3], path,
               "'space directions'" if "space directions" in header else "'spacings'")
    shape = require_volume([sizes[a] for a in spatial], path)
    index = pick_time(options.time_index, sizes[extra] if extra is not None else 1, path)
    # size-1 non-spatial axes do not change the layout: drop them
    kept = [a for a in range(len(sizes)) if a in spatial or a == extra]
    layout = [sizes[a] for a in kept]
    extra_at = kept.index(extra) if extra is not None else None

    line_skip = int(_field(header, "line skip", "lineskip", default=0))
    byte_skip = int(_field(header, "byte skip", "byteskip", default=0))
    if byte_skip < -1 or line_skip < 0:
        raise ScanImportError(f"{name}: 'byte skip' must be -1 or more and 'line skip' 0 or more")
    codec = ENCODINGS[encoding]
    whole = codec == "ascii" or (codec and byte_skip == -1)        # read by pynrrd, all at once
    require_memory(sizes if whole else shape, path)
    files = _data_files(header, listed, path, options.allow_external_files)
    total = math.prod(sizes) * dtype.itemsize
    if whole:
        if files is not None and len(files) > 1:
            raise ScanImportError(f"{name}: {encoding} data split over several files is not supported")
        if files:
            header = {k: v for k, v in header.items() if k not in ("data file", "datafile")}
            header["data file"] = files[0]
        with open_regular(path) as handle:
            handle.seek(offset)
            try:
                data = nrrd.read_data(header, handle, filename=path, index_order="F")
            except (nrrd.NRRDError, ValueError):    # their text quotes the data
                raise ScanImportError(f"{name}: the {encoding} voxel data do not match the header's sizes "
                                      f"({' x '.join(map(str, sizes))}) and type") from None
        values = allocate_values(shape)
        array_volume(values, data.reshape(layout, order="F"), extra_at, index, progress)
    else:
        names = files or [path]
        if total % len(names):
            raise ScanImportError(f"{name}: {len(names)} data files cannot hold equal shares of the "
                                  f"{' x '.join(map(str, sizes))} voxels")
        share = total // len(names)
        segments = [Segment(f, share, offset=(offset if files is None else 0), line_skip=line_skip,
                            byte_skip=max(byte_skip, 0), codec=codec) for f in names]
        if byte_skip == -1:
            for seg in segments:
                seg.offset, seg.line_skip = -1, 0
        with ByteStream(segments, path) as stream:
            values = allocate_values(shape)
            stream_volume(values, stream, dtype, layout, extra_at, index, progress)
    scan = Scan(values=values, index_to_patient=index_to_patient, source=path,
                description=str(_field(header, "content", default=""))[:200], warnings=warnings)
    if dtype.kind == "f":
        repair_non_finite(scan, path)
    return scan
