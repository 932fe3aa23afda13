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
are relative to the header's folder. "line skip" and "byte skip" apply to every
data file, as the NRRD spec says; each file holds an equal share of the voxels.

Geometry: index_to_patient columns are the "space directions" of the three
spatial axes (axes with a direction; the others are "none"), translation the
"space origin", converted to LPS from the "space" field:
right-anterior-superior (RAS) flips x and y, left-anterior-superior (LAS) flips
x, left-posterior-superior (LPS) is kept. scanner-xyz, 3D-right-handed and
3D-left-handed (and a header with only "space dimension") carry no anatomical
frame: their coordinates are taken as LPS unchanged, with a warning (ITK and
3D Slicer treat them the same way). Without space directions, "spacings" give
an axis-aligned LPS grid at the origin. "space units" of cm, m or um are
converted to millimetres.

A fourth axis of size above 1 (kind time, list, vector, ...; or an axis with no
space direction) is the time/volume axis: `options.time_index` picks the
element. Colour axes (RGB-color, ...) are refused.
"""

import math
import os
import re

import numpy as np

from . import Scan, ScanImportError, allocate_values, no_progress
from .streams import (ByteStream, Segment, array_volume, guarded, name_of, pick_time, repair_non_finite,
                  require_volume, stream_volume)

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
SPATIAL_KINDS = {"domain", "space"}
UNIT_MM = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "cm": 10.0, "m": 1000.0,
           "um": 1e-3, "micron": 1e-3, "\u00b5m": 1e-3, "nm": 1e-6}
ENCODINGS = {"raw": "", "gzip": "zlib", "gz": "zlib", "bzip2": "bzip2", "bz2": "bzip2",
             "ascii": "ascii", "text": "ascii", "txt": "ascii"}
DATA_FILE_FIELD = re.compile(r"^\s*data ?file\s*:=?\s*(.*)$", re.IGNORECASE)


def _read_header(path):
    """(pynrrd header dict, byte offset of attached data, list of data-file names or None)."""
    import nrrd
    name = name_of(path)
    with open(path, "rb") as handle:
        magic = handle.readline()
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
    except Exception as error:
        raise ScanImportError(f"{name}: the NRRD header is not valid ({error})") from error
    return header, offset, listed


def _field(header, *names, default=None):
    for key in names:
        if key in header:
            return header[key]
    return default


def _data_files(header, listed, path):
    """The data files of a detached header (absolute paths), or None for attached data."""
    spec = _field(header, "data file", "datafile")
    if spec is None:
        return None
    folder = os.path.dirname(os.path.abspath(path))
    spec = str(spec).strip()
    tokens = spec.split()
    if listed is not None:
        names = [n for n in listed if n and not n.startswith("#")]
        if not names:
            raise ScanImportError(f"{name_of(path)}: 'data file: LIST' is followed by no file names")
    elif "%" in spec and len(tokens) in (4, 5) and all(re.fullmatch(r"-?\d+", t) for t in tokens[1:4]):
        first, last, step = (int(t) for t in tokens[1:4])
        if step == 0 or (last - first) * step < 0:
            raise ScanImportError(f"{name_of(path)}: invalid data file range '{spec}'")
        try:
            names = [tokens[0] % n for n in range(first, last + (1 if step > 0 else -1), step)]
        except (TypeError, ValueError) as error:
            raise ScanImportError(f"{name_of(path)}: invalid data file pattern '{tokens[0]}' ({error})") from None
    else:
        names = [spec]
    files = [n if os.path.isabs(n) else os.path.join(folder, n) for n in names]
    missing = [f for f in files if not os.path.isfile(f)]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise ScanImportError(
            f"{name_of(path)}: its data file {os.path.basename(missing[0])} is missing{more}; "
            f"the header points to {missing[0]}")
    return files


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
        warnings.append(f"NRRD space '{space}' is not anatomical; its x, y, z were taken as patient LPS")
        return np.eye(3)
    raise ScanImportError(f"unknown NRRD space '{space}'")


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
        spatial = [a for a in range(dims) if np.all(np.isfinite(directions[a]))]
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
    if directions is not None:
        matrix = directions[spatial].T
        frame = _frame(header, warnings)
    else:
        spacings = np.asarray(_field(header, "spacings", default=[np.nan] * dims), dtype=np.float64)
        steps = [s if np.isfinite(s) and s != 0 else 1.0 for s in spacings[spatial]]
        matrix = np.diag(steps)
        frame = _frame(header, warnings) if _field(header, "space") is not None else np.eye(3)
    origin = np.asarray(_field(header, "space origin", default=[0.0, 0.0, 0.0]), dtype=np.float64)[:3]
    origin = np.where(np.isfinite(origin), origin, 0.0)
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
    try:
        dtype = nrrd.reader._determine_datatype(header)
    except KeyError:
        raise ScanImportError(f"{name}: NRRD voxel type '{header['type']}' is not supported") from None
    except nrrd.NRRDError as error:
        raise ScanImportError(f"{name}: {error}") from None
    if int(_field(header, "dimension", default=len(sizes))) != len(sizes):
        raise ScanImportError(f"{name}: 'dimension' does not match the number of sizes")
    if encoding not in ENCODINGS:
        raise ScanImportError(f"{name}: NRRD encoding '{header['encoding']}' is not supported "
                              "(use raw, gzip, bzip2 or ascii)")
    try:
        spatial, extra, index_to_patient, warnings = _geometry(header, sizes, path)
    except ScanImportError as error:
        raise ScanImportError(f"{name}: {error}") from None
    shape = require_volume([sizes[a] for a in spatial], path)
    index = pick_time(options.time_index, sizes[extra] if extra is not None else 1, path)
    # size-1 non-spatial axes do not change the layout: drop them
    kept = [a for a in range(len(sizes)) if a in spatial or a == extra]
    layout = [sizes[a] for a in kept]
    extra_at = kept.index(extra) if extra is not None else None

    files = _data_files(header, listed, path)
    line_skip = int(_field(header, "line skip", "lineskip", default=0))
    byte_skip = int(_field(header, "byte skip", "byteskip", default=0))
    codec = ENCODINGS[encoding]
    total = math.prod(sizes) * dtype.itemsize
    values = allocate_values(shape)
    if codec == "ascii" or (codec and byte_skip == -1):
        if files is not None and len(files) > 1:
            raise ScanImportError(f"{name}: {encoding} data split over several files is not supported")
        if files:
            header = {k: v for k, v in header.items() if k not in ("data file", "datafile")}
            header["data file"] = files[0]
        with open(path, "rb") as handle:
            handle.seek(offset)
            data = nrrd.read_data(header, handle, filename=path, index_order="F")
        array_volume(values, data.reshape(layout, order="F"), extra_at, index, progress)
    else:
        names = files or [path]
        if total % len(names):
            raise ScanImportError(f"{name}: {len(names)} data files cannot hold equal shares of the "
                                  f"{' x '.join(map(str, sizes))} voxels")
        if byte_skip < -1 or line_skip < 0:
            raise ScanImportError(f"{name}: invalid 'byte skip' or 'line skip'")
        share = total // len(names)
        segments = [Segment(f, share, offset=(offset if files is None else 0), line_skip=line_skip,
                            byte_skip=max(byte_skip, 0), codec=codec) for f in names]
        if byte_skip == -1:
            for seg in segments:
                seg.offset, seg.line_skip = -1, 0
        with ByteStream(segments, path) as stream:
            stream_volume(values, stream, dtype, layout, extra_at, index, progress)
    scan = Scan(values=values, index_to_patient=index_to_patient, source=path,
                description=str(_field(header, "content", default="")), warnings=warnings)
    if dtype.kind == "f":
        repair_non_finite(scan, path)
    return scan
