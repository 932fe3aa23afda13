"""The plumbing the file readers share (raw, NRRD, MetaImage, NIfTI, TIFF):
- `Segment` / `ByteStream`: the voxel bytes of one or several files, raw or
  zlib/gzip/bzip2 compressed, read sequentially into a caller's buffer.
  Compressed data is inflated piece by piece; nothing holds the whole file.
- `stream_volume`: fills the float32 output slab by slab (a few MB of native
  voxels at a time) along the file's slowest axis, picking one time point of
  4D data, and calls progress(done, total) per slab.
  Compressed files are inflated to their end (a few MB at most) so that the
  zlib/gzip/bzip2 checksum catches corrupt data.
- `put_slab`: the copy of a slab into the output (a straight copy for blocks in
  file order, cache-sized tiles otherwise).
- `guarded`: turns any library or OS error into a `ScanImportError` naming the
  file, so a user never sees a traceback; `ImportCancelled` passes through.
- `require_volume`, `pick_time`, `repair_non_finite` (detect.replace_non_finite
  with the file's name in its error): the checks every reader makes.
"""

import bz2
from dataclasses import dataclass
import functools
import math
import os
import zlib

import numpy as np

from . import ImportCancelled, ReadOptions, ScanImportError, no_progress

SLAB_BYTES = 16 << 20       # native bytes per slab: small enough to keep peak memory low
TILE_VOXELS = 1 << 16       # voxels per tile of the transposing copy into the output
CHUNK_BYTES = 1 << 20       # compressed bytes read per step
CHECK_BYTES = 4 << 20       # decoded bytes inflated past the voxels to reach a checksum

DTYPES = ("uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64")


def name_of(path):
    return os.path.basename(os.path.normpath(path)) or path


def guarded(fmt):
    """Decorator for a reader's `read`: every unexpected error becomes a ScanImportError."""
    def wrap(read):
        @functools.wraps(read)
        def guarded_read(path, options=None, progress=no_progress):
            try:
                return read(path, options if options is not None else ReadOptions(), progress)
            except (ScanImportError, ImportCancelled):
                raise
            except FileNotFoundError as error:
                missing = error.filename or path
                raise ScanImportError(f"{name_of(path)}: file not found: {missing}") from error
            except MemoryError as error:
                raise ScanImportError(f"{name_of(path)}: not enough memory to import this volume") from error
            except Exception as error:      # library errors: corrupt or unusual files
                detail = str(error) or type(error).__name__
                raise ScanImportError(
                    f"{name_of(path)}: cannot be read as {fmt} (corrupt or unsupported file: {detail})") from error
        return guarded_read
    return wrap


def require_volume(shape, path):
    """Refuse 2D data (any spatial size below 2) with the message the user needs."""
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 2:
        raise ScanImportError(
            f"{name_of(path)}: a single image is not a volume (shape {' x '.join(map(str, shape))}); "
            "import a series or stack of at least two slices")
    return shape


def pick_time(index, count, path, what="time point"):
    """Validate the time point (volume) of 4D data."""
    index = int(index)
    if not 0 <= index < count:
        raise ScanImportError(
            f"{name_of(path)}: {what} {index} does not exist; the file has {count} "
            f"{what}{'s' if count != 1 else ''} (0 to {count - 1})")
    return index


def repair_non_finite(scan, path):
    """NaN/inf voxels -> lowest finite value (warning); all-NaN -> error naming the file."""
    from .detect import replace_non_finite
    try:
        replace_non_finite(scan)
    except ScanImportError as error:
        raise ScanImportError(f"{name_of(path)}: {error}") from None


@dataclass
class Segment:
    """The voxel bytes one file contributes to a stream."""
    path: str
    nbytes: int                 # decoded bytes this file provides
    offset: int = 0             # where its data starts; -1: the last nbytes of the file (raw only)
    line_skip: int = 0          # text lines to skip after offset (NRRD "line skip")
    byte_skip: int = 0          # bytes to skip after that (decoded bytes when compressed)
    codec: str = ""             # "", "zlib" (zlib or gzip, detected) or "bzip2"


class ByteStream:
    """Sequential reader over the segments of a volume's voxel data."""

    def __init__(self, segments, source):
        self._segments = list(segments)
        self._source = source
        self._index = -1
        self._file = None
        self._left = 0          # bytes of the current segment still to deliver
        self._inflater = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self._file is not None:
            self._file.close()
            self._file = None

    @property
    def _segment(self):
        return self._segments[self._index]

    def _where(self):
        seg = self._segment
        if os.path.abspath(seg.path) == os.path.abspath(self._source):
            return name_of(self._source)
        return f"{name_of(self._source)}: data file {name_of(seg.path)}"

    def _next_segment(self):
        self.close()
        self._index += 1
        if self._index >= len(self._segments):
            raise ScanImportError(f"{name_of(self._source)}: the voxel data ends early")
        seg = self._segment
        try:
            handle = open(seg.path, "rb")
        except FileNotFoundError:
            raise ScanImportError(f"{name_of(self._source)}: data file not found: {seg.path}") from None
        self._file = handle
        size = os.fstat(handle.fileno()).st_size
        if seg.offset == -1:
            start = size - seg.nbytes
            if start < 0:
                raise ScanImportError(
                    f"{self._where()} is truncated: {seg.nbytes} bytes of voxel data expected, "
                    f"the file has {size}")
            handle.seek(start)
        else:
            handle.seek(seg.offset)
            for _ in range(seg.line_skip):
                handle.readline()
        self._left = seg.nbytes
        if seg.codec:
            self._inflater = bz2.BZ2Decompressor() if seg.codec == "bzip2" else zlib.decompressobj(32 + 15)
            self._discard(seg.byte_skip)
        else:
            self._inflater = None
            if seg.offset != -1:
                handle.seek(seg.byte_skip, os.SEEK_CUR)
            available = size - handle.tell()
            if available < seg.nbytes:
                raise ScanImportError(
                    f"{self._where()} is truncated: {seg.nbytes} bytes of voxel data expected after "
                    f"byte {handle.tell()}, only {max(available, 0)} there (file size {size} bytes)")

    def _inflate(self, limit):
        """Up to `limit` decoded bytes of the current compressed segment; None at its end."""
        d = self._inflater
        try:
            if d.eof:
                return None
            if isinstance(d, bz2.BZ2Decompressor):
                data = self._file.read(CHUNK_BYTES) if d.needs_input else b""
                if d.needs_input and not data:
                    return None
                return d.decompress(data, limit)
            data = d.unconsumed_tail or self._file.read(CHUNK_BYTES)
            if not data:
                return d.decompress(b"", limit) or None
            return d.decompress(data, limit)
        except (zlib.error, OSError, EOFError, ValueError) as error:
            raise ScanImportError(f"{self._where()}: the compressed voxel data is corrupt ({error})") from None

    def _fill(self, view):
        """Fill `view` from the current segment (it holds at least len(view) more bytes)."""
        filled = 0
        while filled < len(view):
            if self._inflater is None:
                got = self._file.readinto(view[filled:])
            else:
                out = self._inflate(len(view) - filled)
                got = 0 if out is None else len(out)
                if got:
                    view[filled:filled + got] = out
                elif out is not None:
                    continue
            if not got:
                seg = self._segment
                done = seg.nbytes - self._left + filled
                raise ScanImportError(
                    f"{self._where()} is truncated: {seg.nbytes} bytes of voxel data expected, "
                    f"only {done} could be read")
            filled += got

    def _discard(self, count):
        scratch = memoryview(bytearray(min(count, CHUNK_BYTES)))
        while count > 0:
            step = min(count, len(scratch))
            self._fill(scratch[:step])
            count -= step

    def _check_end(self):
        """After the last wanted byte of a compressed file: inflate a little further to its
        end, so that zlib and bzip2 check their checksum (corruption is found, not rendered)."""
        budget = CHECK_BYTES
        while self._inflater is not None and budget > 0:
            out = self._inflate(CHUNK_BYTES)
            if out is None:
                return
            budget -= CHUNK_BYTES

    def readinto(self, view):
        """Fill the writable buffer `view` with the next len(view) bytes of the stream."""
        view = memoryview(view).cast("B")
        pos = 0
        while pos < len(view):
            if self._left == 0:
                self._next_segment()
            step = min(len(view) - pos, self._left)
            self._fill(view[pos:pos + step])
            self._left -= step
            pos += step
            if self._left == 0:
                self._check_end()

    def skip(self, count):
        """Pass over `count` bytes (e.g. the time points before the one wanted)."""
        while count > 0:
            if self._left == 0:
                self._next_segment()
            step = min(count, self._left)
            if self._inflater is None:
                self._file.seek(step, os.SEEK_CUR)
            else:
                self._discard(step)
            self._left -= step
            count -= step


def put_slab(values, k0, block):
    """values[:, :, k0:k0 + n] = block (ni x nj x n, any dtype and strides).

    The output is in file order (allocate_values: i fastest), so for a block in file
    order this is a straight conversion copy; other layouts go in tiles along j that
    stay in cache (2-3x faster than one strided assignment)."""
    ni, nj, n = block.shape
    dst = values[:, :, k0:k0 + n]
    if dst.flags.f_contiguous and block.flags.f_contiguous:
        dst[...] = block
        return
    step = max(1, TILE_VOXELS // max(ni * n, 1))
    for j0 in range(0, nj, step):
        dst[:, j0:j0 + step] = block[:, j0:j0 + step]


def stream_volume(values, stream, dtype, sizes, extra=None, index=0, progress=no_progress):
    """Fill values[i, j, k] from a stream of voxels in file order (axis 0 fastest).

    sizes: the file's axis sizes, fastest first: three spatial axes and at most
    one more (`extra`, its position in sizes) from which element `index` is taken.
    """
    dtype = np.dtype(dtype)
    sizes = [int(n) for n in sizes]
    if extra is not None and extra == len(sizes) - 1:
        # time is the slowest axis: jump to the wanted volume, then read it alone
        stream.skip(index * math.prod(sizes[:-1]) * dtype.itemsize)
        sizes, extra = sizes[:-1], None
    inner = sizes[:-1]
    plane = math.prod(inner) * dtype.itemsize      # bytes per step along the slowest axis
    count = sizes[-1]
    step = max(1, min(count, SLAB_BYTES // max(plane, 1)))
    buffer = bytearray(step * plane)
    total = -(-count // step)
    for done, k0 in enumerate(range(0, count, step), start=1):
        n = min(step, count - k0)
        view = memoryview(buffer)[:n * plane]
        stream.readinto(view)
        block = np.frombuffer(view, dtype=dtype).reshape([n] + inner[::-1]).T
        if extra is not None:
            block = block[(slice(None),) * extra + (index,)]
        put_slab(values, k0, block)
        progress(done, total)


def array_volume(values, array, extra=None, index=0, progress=no_progress):
    """Fill values from an in-memory array indexed in file order (for readers that load whole files)."""
    if extra is not None:
        array = array[(slice(None),) * extra + (index,)]
    count = array.shape[2]
    step = max(1, SLAB_BYTES // max(array[:, :, 0].nbytes, 1))
    total = -(-count // step)
    for done, k0 in enumerate(range(0, count, step), start=1):
        put_slab(values, k0, array[:, :, k0:k0 + step])
        progress(done, total)
