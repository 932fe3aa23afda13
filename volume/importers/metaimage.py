"""MetaImage (ITK's .mha with local data, .mhd with a separate .raw or .zraw).

A small parser of the MetaIO text header: one "Key = Value" per line, keys
compared case-insensitively, ending with ElementDataFile, which is
- LOCAL: the voxels follow the header line in the same file (.mha);
- a file name, relative to the header's folder (.mhd + .raw / .zraw), which must
  lie in that folder or below it (references.referenced_file;
  ReadOptions.allow_external_files lifts that);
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
ignored, as ITK ignores it on reading. TransformMatrix must be a rotation (unit,
perpendicular axes within streams.AXIS_COSINE_TOLERANCE) and ElementSpacing finite
and non-zero; a negative spacing mirrors its axis, with a warning.

Sizes are checked exactly: uncompressed data must hold DimSize's voxels and
nothing more (MetaIO reads exactly that many bytes; "HeaderSize = -1", the
voxels being the file's last bytes, is the one form with other data in the
file); compressed data must decode to exactly the voxels and end the file.
No message quotes the header's values (they may hold patient data).
"""

import math
import os
import re

import numpy as np

from . import Scan, ScanImportError, affine_from_axes, allocate_values, no_progress
from .references import data_file_names, open_regular, referenced_file, require_memory
from .streams import (AXIS_COSINE_TOLERANCE, ByteStream, Segment, check_axes, guarded, name_of, pick_time,
                      repair_non_finite, require_volume, stream_volume, warn_negative)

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
    with open_regular(path) as handle:
        number = 0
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
            number += 1
            if not line:
                continue
            key, sep, value = line.partition("=")
            if not sep or not re.fullmatch(r"[A-Za-z_][\w ]*", key.strip()):
                if not fields:
                    raise ScanImportError(f"{name}: not a MetaImage file (no 'Key = Value' header)")
                raise ScanImportError(f"{name}: the MetaImage header ends without ElementDataFile "
                                      f"(line {number} is not 'Key = Value')")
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


LABELS = {"dimsize": "DimSize", "elementspacing": "ElementSpacing", "elementsize": "ElementSize",
          "offset": "Offset", "position": "Position", "origin": "Origin", "transformmatrix": "TransformMatrix",
          "rotation": "Rotation", "orientation": "Orientation", "ndims": "NDims", "headersize": "HeaderSize",
          "compresseddatasize": "CompressedDataSize", "elementnumberofchannels": "ElementNumberOfChannels"}


def _numbers(fields, keys, count, default, kind=float):
    for key in keys:
        if key in fields:
            try:
                numbers = [kind(v) for v in fields[key].split()]
            except ValueError:
                raise ScanImportError(f"{LABELS[key]} is not a list of numbers") from None
            if len(numbers) != count:
                raise ScanImportError(f"{LABELS[key]} has {len(numbers)} values, expected {count}")
            return numbers
    return list(default)


def _integer(fields, key, default):
    return _numbers(fields, [key], 1, [default], int)[0]


def _flag(fields, *keys):
    for key in keys:
        if key in fields:
            return fields[key].strip().lower() in ("true", "1", "yes")
    return False


def _data_files(spec, listed, path, allow_external):
    names = data_file_names(spec, listed, "ElementDataFile")
    return [referenced_file(path, n, allow_external) for n in names]


def _parse(path, fields):
    """(sizes, dtype, spacing, origin, directions) from the header fields."""
    if fields.get("objecttype", "Image").lower() != "image":
        raise ScanImportError("its ObjectType is not Image")
    for key, label in (("ndims", "NDims"), ("dimsize", "DimSize"), ("elementtype", "ElementType")):
        if key not in fields:
            raise ScanImportError(f"the MetaImage header lacks {label}")
    ndims = _integer(fields, "ndims", 0)
    if not 1 <= ndims <= 4:
        raise ScanImportError(f"NDims is {ndims}; MIDA reads 3D and 4D MetaImage data")
    sizes = _numbers(fields, ["dimsize"], ndims, [], int)
    if min(sizes) < 1:
        raise ScanImportError("DimSize must be at least 1 along every axis")
    if ndims < 3:
        raise ScanImportError(f"a single image is not a volume (shape {' x '.join(map(str, sizes))}); "
                              "import a series or stack of at least two slices")
    element = fields["elementtype"].upper()
    channels = _integer(fields, "elementnumberofchannels", 1)
    if channels != 1:
        raise ScanImportError(f"{channels} values per voxel (colour or vector image) are not supported; "
                              "convert to one value per voxel")
    element = element.removesuffix("_ARRAY")
    if element not in ELEMENT_TYPES:
        raise ScanImportError(f"its ElementType is not supported (MIDA reads {', '.join(ELEMENT_TYPES)})")
    if "binarydata" in fields and not _flag(fields, "binarydata"):
        raise ScanImportError("ASCII MetaImage data (BinaryData = False) is not supported")
    if min(sizes[:3]) < 2:
        raise ScanImportError(f"a single image is not a volume (shape {' x '.join(map(str, sizes))}); "
                              "import a series or stack of at least two slices")
    msb = _flag(fields, "binarydatabyteordermsb", "elementbyteordermsb")
    dtype = np.dtype(ELEMENT_TYPES[element]).newbyteorder(">" if msb else "<")
    spacing = _numbers(fields, ["elementspacing", "elementsize"], ndims, [1.0] * ndims)[:3]
    origin = _numbers(fields, ["offset", "position", "origin"], ndims, [0.0] * ndims)[:3]
    matrix = _numbers(fields, ["transformmatrix", "rotation", "orientation"], ndims * ndims,
                      np.eye(ndims).ravel())
    rows = np.asarray(matrix, dtype=np.float64).reshape(ndims, ndims)[:3, :3]
    with np.errstate(invalid="ignore", over="ignore"):
        lengths = np.sqrt(np.sum(rows * rows, axis=1))
    if not np.all(np.abs(lengths - 1.0) <= AXIS_COSINE_TOLERANCE):
        raise ScanImportError(f"TransformMatrix is not a rotation: its axes have lengths "
                              f"{', '.join(f'{v:g}' for v in lengths)}, not 1")
    # row a of MetaIO's element order is the direction of image axis a: a column of index_to_patient
    return sizes, dtype, spacing, origin, rows.T


@guarded("MetaImage")
def read(path, options, progress=no_progress):
    name = name_of(path)
    fields, offset, listed = _read_header(path)
    try:
        sizes, dtype, spacing, origin, directions = _parse(path, fields)
        header_size = _integer(fields, "headersize", 0)
        packed_size = _integer(fields, "compresseddatasize", 0)
    except ScanImportError as error:
        raise ScanImportError(f"{name}: {error}") from None
    warnings = []
    warn_negative(spacing, "ElementSpacing", warnings)
    index_to_patient = affine_from_axes(directions, spacing, origin)
    check_axes(index_to_patient[:3, :3], path, "ElementSpacing and TransformMatrix")
    if not np.all(np.isfinite(index_to_patient[:3, 3])):
        warnings.append("Offset is not finite; the volume was placed at the origin")
        index_to_patient[:3, 3] = 0.0
    shape = require_volume(sizes[:3], path)
    require_memory(shape, path)
    spec = fields["elementdatafile"]
    local = spec.upper() == "LOCAL"
    try:
        files = [os.path.abspath(path)] if local else _data_files(spec, listed, path, options.allow_external_files)
    except ScanImportError as error:
        message = str(error)
        raise ScanImportError(message if message.startswith(name) else f"{name}: {message}") from None
    extra = 3 if len(sizes) == 4 and sizes[3] > 1 else None
    index = pick_time(options.time_index, sizes[3] if extra else 1, path)
    layout = sizes[:3] + ([sizes[3]] if extra else [])

    compressed = _flag(fields, "compresseddata")
    if header_size < -1:
        raise ScanImportError(f"{name}: HeaderSize must be -1 or more")
    total = math.prod(sizes) * dtype.itemsize
    if compressed and len(files) > 1:
        raise ScanImportError(f"{name}: compressed data split over several files is not supported")
    if total % len(files):
        raise ScanImportError(f"{name}: {len(files)} data files cannot hold equal shares of the "
                              f"{' x '.join(map(str, sizes))} voxels")
    if compressed and header_size == -1:
        if packed_size <= 0:
            raise ScanImportError(f"{name}: HeaderSize = -1 with compressed data needs CompressedDataSize")
        start = [os.path.getsize(files[0]) - packed_size]
        if start[0] < 0:
            raise ScanImportError(f"{name}: CompressedDataSize ({packed_size} bytes) is larger than the data "
                                  f"file ({os.path.getsize(files[0])} bytes)")
    elif header_size == -1:
        start = [-1] * len(files)
    else:
        start = [offset if local else max(header_size, 0)] * len(files)
    share = total // len(files)
    segments = [Segment(f, share, offset=s, codec="zlib" if compressed else "")
                for f, s in zip(files, start)]
    with ByteStream(segments, path) as stream:
        values = allocate_values(shape)
        stream_volume(values, stream, dtype, layout, extra, index, progress)

    modality = MODALITIES.get(fields.get("modality", "").upper(), "")
    scan = Scan(values=values, index_to_patient=index_to_patient, modality=modality,
                units="HU" if modality == "CT" else "", source=path, warnings=warnings)
    if dtype.kind == "f":
        repair_non_finite(scan, path)
    return scan
