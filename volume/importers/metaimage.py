"""MetaImage (ITK's .mha with local data, .mhd with a separate .raw or .zraw).

A small parser of the MetaIO text header: one "Key = Value" per line, keys
compared case-insensitively, ending with ElementDataFile, which is
- LOCAL: the voxels follow the header line in the same file (.mha);
- a file name, relative to the header's folder (.mhd + .raw / .zraw);
- "LIST [subdim]" followed by one file name per line, or a sprintf pattern
  "slice%03d.raw MIN MAX STEP [subdim]": each file holds an equal share of the
  voxels (uncompressed data only).
Fields used: NDims (3, or 4 with time last), DimSize, ElementType (MET_UCHAR,
MET_CHAR, MET_USHORT, MET_SHORT, MET_UINT, MET_INT, MET_ULONG, MET_LONG (4
bytes, as MetaIO), MET_ULONG_LONG, MET_LONG_LONG, MET_FLOAT, MET_DOUBLE),
ElementNumberOfChannels (must be 1), BinaryData (must be True),
BinaryDataByteOrderMSB / ElementByteOrderMSB (True: big-endian),
CompressedData (zlib stream, inflated piece by piece), HeaderSize (bytes to
skip in a separate data file; -1: the data are the last bytes of the file),
ElementSpacing (or ElementSize), Offset (or Position, Origin), TransformMatrix
(or Rotation, Orientation) and Modality (MET_MOD_CT -> "CT", values then in HU).

Geometry: ITK images are in LPS. TransformMatrix lists the direction matrix
row after row as MetaIO stores it, and ITK's MetaImageIO reads element
[a * NDims + b] as component b of the direction of image axis a: each run of
NDims numbers is the patient direction of one image axis (i, then j, then k),
i.e. a column of ITK's Direction matrix. So
index_to_patient[:3, a] = TransformMatrix[3a:3a+3] * ElementSpacing[a] and the
translation is Offset (the centre of the first voxel). AnatomicalOrientation is
ignored, as ITK ignores it on reading.
"""

import math
import os
import re

import numpy as np

from . import Scan, ScanImportError, affine_from_axes, allocate_values, no_progress
from .streams import (ByteStream, Segment, guarded, name_of, pick_time, repair_non_finite, require_volume,
                  stream_volume)

HEADER_LIMIT = 1 << 20

ELEMENT_TYPES = {
    "MET_CHAR": "i1", "MET_UCHAR": "u1", "MET_SHORT": "i2", "MET_USHORT": "u2",
    "MET_INT": "i4", "MET_UINT": "u4", "MET_LONG": "i4", "MET_ULONG": "u4",
    "MET_LONG_LONG": "i8", "MET_ULONG_LONG": "u8", "MET_FLOAT": "f4", "MET_DOUBLE": "f8",
}
MODALITIES = {"MET_MOD_CT": "CT", "MET_MOD_MR": "MR", "MET_MOD_NM": "NM", "MET_MOD_US": "US",
              "MET_MOD_PET": "PT", "MET_MOD_PT": "PT"}


def _read_header(path):
    """(fields with lower-case keys, byte offset after the ElementDataFile line, listed file names)."""
    name = name_of(path)
    fields = {}
    listed = None
    with open(path, "rb") as handle:
        while True:
            raw = handle.readline(HEADER_LIMIT)
            if handle.tell() > HEADER_LIMIT:
                raise ScanImportError(f"{name}: no MetaImage header (no ElementDataFile in the first MB)")
            if not raw:
                break
            line = raw.decode("latin-1").strip()
            if listed is not None:
                if line:
                    listed.append(line)
                continue
            if not line:
                continue
            key, sep, value = line.partition("=")
            if not sep or not re.fullmatch(r"[A-Za-z_][\w ]*", key.strip()):
                if not fields:
                    raise ScanImportError(f"{name}: not a MetaImage file (no 'Key = Value' header)")
                raise ScanImportError(f"{name}: the MetaImage header ends without ElementDataFile "
                                      f"(unexpected line {line[:40]!r})")
            key = key.strip().lower()
            fields[key] = value.strip()
            if key == "elementdatafile":
                if value.split()[:1] == ["LIST"]:
                    listed = []
                    continue
                break
        offset = handle.tell()
    if "elementdatafile" not in fields:
        raise ScanImportError(f"{name}: the MetaImage header has no ElementDataFile line")
    return fields, offset, listed


def _numbers(fields, keys, count, default, kind=float):
    for key in keys:
        if key in fields:
            try:
                numbers = [kind(v) for v in fields[key].split()]
            except ValueError:
                raise ScanImportError(f"{key} is not a list of numbers: {fields[key]!r}") from None
            if len(numbers) != count:
                raise ScanImportError(f"{key} has {len(numbers)} values, expected {count}")
            return numbers
    return list(default)


def _flag(fields, *keys):
    for key in keys:
        if key in fields:
            return fields[key].strip().lower() in ("true", "1", "yes")
    return False


def _data_files(spec, listed, path):
    folder = os.path.dirname(os.path.abspath(path))
    tokens = spec.split()
    if listed is not None:
        names = listed
        if not names:
            raise ScanImportError("'ElementDataFile = LIST' is followed by no file names")
    elif "%" in spec and len(tokens) in (4, 5) and all(re.fullmatch(r"-?\d+", t) for t in tokens[1:4]):
        first, last, step = (int(t) for t in tokens[1:4])
        if step == 0 or (last - first) * step < 0:
            raise ScanImportError(f"invalid ElementDataFile range {spec!r}")
        names = [tokens[0] % n for n in range(first, last + (1 if step > 0 else -1), step)]
    else:
        names = [spec]
    files = [n if os.path.isabs(n) else os.path.join(folder, n) for n in names]
    for f in files:
        if not os.path.isfile(f):
            raise ScanImportError(f"its data file {os.path.basename(f)} is missing; the header points to {f}")
    return files


def _parse(path, fields):
    """(sizes, dtype, spacing, origin, directions) from the header fields."""
    if fields.get("objecttype", "Image").lower() != "image":
        raise ScanImportError(f"ObjectType {fields['objecttype']!r} is not an image")
    for key, label in (("ndims", "NDims"), ("dimsize", "DimSize"), ("elementtype", "ElementType")):
        if key not in fields:
            raise ScanImportError(f"the MetaImage header lacks {label}")
    try:
        ndims = int(fields["ndims"])
    except ValueError:
        raise ScanImportError(f"NDims is not a number: {fields['ndims']!r}") from None
    sizes = _numbers(fields, ["dimsize"], ndims, [], int)
    element = fields["elementtype"].upper()
    channels = int(fields.get("elementnumberofchannels", "1"))
    if channels != 1:
        raise ScanImportError(f"{channels} values per voxel (colour or vector image) are not supported; "
                              "convert to one value per voxel")
    element = element.removesuffix("_ARRAY")
    if element not in ELEMENT_TYPES:
        raise ScanImportError(f"ElementType {fields['elementtype']} is not supported")
    if "binarydata" in fields and not _flag(fields, "binarydata"):
        raise ScanImportError("ASCII MetaImage data (BinaryData = False) is not supported")
    if ndims < 3 or (ndims == 3 and min(sizes) < 2):
        raise ScanImportError(f"a single image is not a volume (shape {' x '.join(map(str, sizes))}); "
                              "import a series or stack of at least two slices")
    if ndims > 4:
        raise ScanImportError(f"{ndims}D MetaImage data is not supported (3D or 4D only)")
    msb = _flag(fields, "binarydatabyteordermsb", "elementbyteordermsb")
    dtype = np.dtype(ELEMENT_TYPES[element]).newbyteorder(">" if msb else "<")
    spacing = _numbers(fields, ["elementspacing", "elementsize"], ndims, [1.0] * ndims)[:3]
    origin = _numbers(fields, ["offset", "position", "origin"], ndims, [0.0] * ndims)[:3]
    matrix = _numbers(fields, ["transformmatrix", "rotation", "orientation"], ndims * ndims,
                      np.eye(ndims).ravel())
    rows = np.asarray(matrix, dtype=np.float64).reshape(ndims, ndims)[:3, :3]
    # row a of MetaIO's element order is the direction of image axis a: a column of index_to_patient
    return sizes, dtype, spacing, origin, rows.T


@guarded("MetaImage")
def read(path, options, progress=no_progress):
    name = name_of(path)
    fields, offset, listed = _read_header(path)
    try:
        sizes, dtype, spacing, origin, directions = _parse(path, fields)
        spec = fields["elementdatafile"]
        local = spec.upper() == "LOCAL"
        files = [os.path.abspath(path)] if local else _data_files(spec, listed, path)
    except ScanImportError as error:
        raise ScanImportError(f"{name}: {error}") from None
    shape = require_volume(sizes[:3], path)
    extra = 3 if len(sizes) == 4 and sizes[3] > 1 else None
    index = pick_time(options.time_index, sizes[3] if extra else 1, path)
    layout = sizes[:3] + ([sizes[3]] if extra else [])

    compressed = _flag(fields, "compresseddata")
    header_size = int(fields.get("headersize", "0"))
    total = math.prod(sizes) * dtype.itemsize
    if compressed and len(files) > 1:
        raise ScanImportError(f"{name}: compressed data split over several files is not supported")
    if total % len(files):
        raise ScanImportError(f"{name}: {len(files)} data files cannot hold equal shares of the "
                              f"{' x '.join(map(str, sizes))} voxels")
    if compressed and header_size == -1:
        size = int(fields.get("compresseddatasize", "0"))
        if size <= 0:
            raise ScanImportError(f"{name}: HeaderSize = -1 with compressed data needs CompressedDataSize")
        start = [os.path.getsize(files[0]) - size]
    elif header_size == -1:
        start = [-1] * len(files)
    else:
        start = [offset if local else max(header_size, 0)] * len(files)
    share = total // len(files)
    segments = [Segment(f, share, offset=s, codec="zlib" if compressed else "")
                for f, s in zip(files, start)]
    values = allocate_values(shape)
    with ByteStream(segments, path) as stream:
        stream_volume(values, stream, dtype, layout, extra, index, progress)

    modality = MODALITIES.get(fields.get("modality", "").upper(), "")
    scan = Scan(values=values, index_to_patient=affine_from_axes(directions, spacing, origin),
                modality=modality, units="HU" if modality == "CT" else "", source=path)
    if dtype.kind == "f":
        repair_non_finite(scan, path)
    return scan
