"""The plumbing the file readers share (raw, NRRD, MetaImage, NIfTI, TIFF):
- `Segment` / `ByteStream`: the voxel bytes of one or several files, raw or
  zlib/gzip/bzip2 compressed, read sequentially into a caller's buffer.
  Compressed data is inflated piece by piece; nothing holds the whole file.
  Sizes are checked exactly: an uncompressed file must hold its voxels and
  nothing more (before anything is read), a compressed stream must hold them
  and end right after them, checksum included, with nothing following it.
  Every skip is bounded by the file's size and reports progress (so that
  cancel works inside it).
- `stream_volume`: fills the float32 output slab by slab (a few MB of native
  voxels at a time) along the file's slowest axis, picking one time point of
  4D data, and calls progress(done, total) per slab.
- `put_slab`: the copy of a slab into the output (a straight copy for blocks in
  file order, cache-sized tiles otherwise).
- `guarded`: turns any library or OS error into a `ScanImportError` naming the
  file and the kind of failure (never the library's text, which can quote the
  file's bytes), refuses a fifo or device as input, and collects the warnings
  and log records libraries emit during the read into `Scan.warnings`;
  `ImportCancelled` passes through.
- `require_volume`, `pick_time`, `check_axes`, `warn_negative`,
  `replace_non_finite` and `repair_non_finite` (the same with the file's name in
  its error): the checks every reader makes. This module imports nothing of the
  readers or of detect (they all import it).
"""

import bz2
import contextlib
from dataclasses import dataclass
import functools
import logging
import math
import os
import re
import stat
import threading
import warnings as _warnings
import zlib

import numpy as np

from . import ImportCancelled, ReadOptions, ScanImportError, no_progress
from .references import open_regular

SLAB_BYTES = 16 << 20       # native bytes per slab: small enough to keep peak memory low
TILE_VOXELS = 1 << 16       # voxels per tile of the transposing copy into the output
CHUNK_BYTES = 1 << 20       # compressed bytes read per step

DTYPES = ("uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64")
MAX_SPACING_MM = 1e6        # a voxel above a kilometre is no scan (1e308 would overflow the geometry)
AXIS_COSINE_TOLERANCE = 1e-3    # |cos| between voxel axes accepted as perpendicular (about 0.06 degrees)
LIBRARY_LOGGERS = ("tifffile", "nibabel.global")


def name_of(path):
    return os.path.basename(os.path.normpath(path)) or path


# -- library warnings ---------------------------------------------------------------
# warnings.catch_warnings is not thread-safe (imports run in worker threads, two at a
# time): while any read runs, one dispatcher takes the warnings and log records of the
# threads that are reading and passes every other thread's on as before. Entering
# (re)installs it, so code that restored the warnings state meanwhile cannot turn it off.
_reading = threading.local()
_lock = threading.Lock()
_readers = 0
_previous = [_warnings.showwarning]
_ALWAYS = ("always", None, Warning, None, 0)     # what simplefilter("always") adds


class _LogFilter(logging.Filter):
    def filter(self, record):
        notes = getattr(_reading, "notes", None)
        if notes is None or record.levelno < logging.WARNING:
            return True
        notes.append(record.getMessage())
        return False


_LOG_FILTER = _LogFilter()


def _show_warning(message, category, filename, lineno, file=None, line=None):
    notes = getattr(_reading, "notes", None)
    if notes is None:
        return _previous[0](message, category, filename, lineno, file, line)
    notes.append(str(message))


def _filters_mutated():
    getattr(_warnings, "_filters_mutated", lambda: None)()


@contextlib.contextmanager
def library_messages():
    """The warnings and log records (tifffile, nibabel) this thread causes inside the block."""
    global _readers
    with _lock:
        if _warnings.showwarning is not _show_warning:
            _previous[0] = _warnings.showwarning
            _warnings.showwarning = _show_warning
        _warnings.simplefilter("always")    # a repeat in the next file is news too
        for logger in LIBRARY_LOGGERS:
            logging.getLogger(logger).addFilter(_LOG_FILTER)
        _readers += 1
    outer = getattr(_reading, "notes", None)
    notes = _reading.notes = []
    try:
        yield notes
    finally:
        _reading.notes = outer
        with _lock:
            _readers -= 1
            if _readers == 0:
                if _warnings.showwarning is _show_warning:
                    _warnings.showwarning = _previous[0]
                if _ALWAYS in _warnings.filters:
                    _warnings.filters.remove(_ALWAYS)
                    _filters_mutated()
                for logger in LIBRARY_LOGGERS:
                    logging.getLogger(logger).removeFilter(_LOG_FILTER)


# A quoted part of a library's message: a repr, which may hold escaped quotes ('a\'b"c') that end no quote
_QUOTED = re.compile(r"b?'(?:[^'\\]|\\.)*'" + r'|b?"(?:[^"\\]|\\.)*"')


def library_note(path, text):
    """A library's warning as a line of Scan.warnings: prefixed with the file name, its
    quoted parts (which can hold the file's bytes) left out, one short line."""
    lines = str(text).strip().splitlines()
    line = re.sub(r"^<[^>]*>\s*", "", lines[0] if lines else "")      # tifffile's "<tifffile.TiffFile 'x'>"
    line = _QUOTED.sub("\0", line.replace("\0", "?"))
    quotes = [i for i in (line.find("'"), line.find('"')) if i >= 0]
    if quotes:                          # a quote left open (its part cut off): nothing from it on
        line = line[:min(quotes)] + "\0"
    line = "".join(c if c.isprintable() else "?" for c in line.replace("\0", "'...'"))
    return f"{name_of(path)}: {line[:160] + ('...' if len(line) > 160 else '')}"


def guarded(fmt):
    """Decorator for a reader's `read`: every unexpected error becomes a ScanImportError."""
    def wrap(read):
        @functools.wraps(read)
        def guarded_read(path, options=None, progress=no_progress):
            name = name_of(path)
            with library_messages() as notes:
                try:
                    if not os.path.isdir(path) and not stat.S_ISREG(os.stat(path).st_mode):
                        raise ScanImportError(f"{name}: not a regular file (a device, fifo or socket cannot be imported)")
                    scan = read(path, options if options is not None else ReadOptions(), progress)
                except ScanImportError as error:
                    if "\n" not in str(error):
                        raise
                    raise ScanImportError(" ".join(str(error).split())) from None
                except ImportCancelled:
                    raise
                except FileNotFoundError as error:
                    raise ScanImportError(f"{name}: file not found: {name_of(error.filename or path)}") from None
                except MemoryError:
                    raise ScanImportError(f"{name}: not enough memory to import this volume") from None
                except OSError as error:
                    raise ScanImportError(f"{name}: cannot be read ({error.strerror or type(error).__name__})") from None
                except Exception as error:      # library errors: corrupt or unusual files; their text may quote the file
                    raise ScanImportError(
                        f"{name}: cannot be read as {fmt} (corrupt or unsupported file: {type(error).__name__})") from None
            for note in notes:
                line = library_note(path, note)
                if line not in scan.warnings:
                    scan.warnings.append(line)
            return scan
        return guarded_read
    return wrap


# -- checks -----------------------------------------------------------------------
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


def _numbers(values):
    return ", ".join(f"{v:g}" for v in np.ravel(values))


def check_axes(axes, path, field):
    """Refuse voxel axes that no scan has: `axes` is 3x3, its columns the patient vectors
    (mm) of index steps i, j, k, from the header field `field`. Each spacing must be finite,
    positive and at most MAX_SPACING_MM; the axes perpendicular within
    AXIS_COSINE_TOLERANCE (a sheared grid would be drawn as a rectangular one)."""
    axes = np.asarray(axes, dtype=np.float64)
    name = name_of(path)
    with np.errstate(over="ignore", invalid="ignore"):
        spacing = np.sqrt(np.sum(axes * axes, axis=0))
    for a in range(3):
        if not np.all(np.isfinite(axes[:, a])) or not 0 < spacing[a] <= MAX_SPACING_MM:
            raise ScanImportError(
                f"{name}: {field} gives axis {'ijk'[a]} the vector ({_numbers(axes[:, a])}): a voxel size must be "
                f"finite, above 0 and at most {MAX_SPACING_MM:g} mm")
    unit = axes / spacing
    cosines = unit.T @ unit
    for a, b in ((0, 1), (0, 2), (1, 2)):
        if abs(cosines[a, b]) > AXIS_COSINE_TOLERANCE:
            angle = math.degrees(math.acos(max(-1.0, min(1.0, cosines[a, b]))))
            raise ScanImportError(
                f"{name}: {field}: axes {'ijk'[a]} and {'ijk'[b]} are {angle:.2f} degrees apart, not 90; "
                "a sheared voxel grid is not supported")


def warn_negative(spacing, field, warnings):
    """A negative spacing mirrors its axis (the geometry keeps the sign); say so, since the
    spacing reported afterwards is the voxel's positive size."""
    negative = [a for a in range(3) if spacing[a] < 0]
    if negative:
        warnings.append(f"{field} is negative along {', '.join('ijk'[a] for a in negative)} "
                        f"({_numbers(spacing[:3])}): the volume is mirrored along that axis")


def memory_chunks(values, chunk):
    """Writable views covering the voxels in memory order (a view of the reader's buffer,
    whatever its layout, so no full-size mask or copy is needed): chunks of `chunk` voxels
    of the flat view, else (a layout no flat view can describe) the planes along axis 0."""
    flat = np.ravel(values, order="K")
    if not np.shares_memory(flat, values):
        return list(values)
    return [flat[s:s + chunk] for s in range(0, flat.size, chunk)]


def replace_non_finite(scan, chunk=1 << 24):
    """NaN/inf voxels become the smallest finite value; all-NaN data is an error.
    Works in chunks (memory_chunks)."""
    parts = memory_chunks(scan.values, chunk)
    bad = 0
    lowest = np.inf
    for part in parts:
        finite = np.isfinite(part)
        count = part.size - int(np.count_nonzero(finite))
        bad += count
        if count < part.size:
            lowest = min(lowest, float(part[finite].min()) if count else float(part.min()))
    if bad == 0:
        return
    if bad == scan.values.size:
        raise ScanImportError("the volume contains no finite values (all voxels are NaN or infinite)")
    for part in parts:
        part[~np.isfinite(part)] = lowest
    scan.warnings.append(f"{bad} voxels were NaN or infinite; they were set to the lowest value ({lowest:g})")


def repair_non_finite(scan, path):
    """NaN/inf voxels -> lowest finite value (warning); all-NaN -> error naming the file."""
    try:
        replace_non_finite(scan)
    except ScanImportError as error:
        raise ScanImportError(f"{name_of(path)}: {error}") from None


# -- byte streams ---------------------------------------------------------------------
@dataclass
class Segment:
    """The voxel bytes one file contributes to a stream."""
    path: str
    nbytes: int                 # decoded bytes this file provides
    offset: int = 0             # where its data starts; -1: the last nbytes of the file (raw only)
    line_skip: int = 0          # text lines to skip after offset (NRRD "line skip")
    byte_skip: int = 0          # bytes to skip after that (decoded bytes when compressed)
    codec: str = ""             # "", "zlib" (zlib or gzip, detected) or "bzip2"
    exact: bool = True          # uncompressed: refuse bytes after the voxels (False: the reader warns)


def _no_step():
    pass


class ByteStream:
    """Sequential reader over the segments of a volume's voxel data.

    `on_step()` is called every CHUNK_BYTES of a skip (stream_volume makes it report
    progress, which raises ImportCancelled on cancel)."""

    def __init__(self, segments, source, on_step=_no_step):
        self._segments = list(segments)
        self._source = source
        self.on_step = on_step
        self._index = -1
        self._file = None
        self._size = 0
        self._left = 0          # bytes of the current segment still to deliver
        self._inflater = None
        self._skipping = False  # inside a segment's byte skip

    def __enter__(self):
        self.check_sizes()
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

    def _where(self, seg=None):
        seg = seg or self._segment
        if os.path.abspath(seg.path) == os.path.abspath(self._source):
            return name_of(self._source)
        return f"{name_of(self._source)}: data file {name_of(seg.path)}"

    def _check_room(self, seg, start, size):
        """An uncompressed file holds exactly the segment's bytes from `start` (all of its
        end, with offset -1 or exact False)."""
        end = start + seg.nbytes
        if seg.byte_skip and start > size:      # the skip alone passes the end: the header is wrong
            raise ScanImportError(
                f"{self._where(seg)}: the header's byte skip ({seg.byte_skip} bytes) passes the end of the file: "
                f"the voxel data would start at byte {start}, the file has {size} bytes (check 'byte skip')")
        if start < 0 or end > size:
            after = f" after byte {start}" if start > 0 else ""
            after += f" (the header's byte skip of {seg.byte_skip} included)" if seg.byte_skip and start > 0 else ""
            raise ScanImportError(
                f"{self._where(seg)} is truncated: {seg.nbytes} bytes of voxel data expected{after}, "
                f"the file holds only {max(size - max(start, 0), 0)} (file size {size} bytes)")
        if seg.exact and seg.offset != -1 and end < size:
            raise ScanImportError(
                f"{self._where(seg)} is too long: {size - end} bytes follow the {seg.nbytes} bytes of voxel "
                f"data the header's sizes and type give (check them)")

    def check_sizes(self):
        """Refuse, before anything is read, uncompressed files whose size does not fit
        (files with a line skip are checked when the lines have been passed)."""
        for seg in self._segments:
            if seg.codec or seg.line_skip:
                continue
            size = os.stat(seg.path).st_size
            start = size - seg.nbytes if seg.offset == -1 else seg.offset + seg.byte_skip
            self._check_room(seg, start, size)

    def _skip_lines(self, count):
        """Pass `count` text lines; each holds at least one byte, so the file's size bounds it."""
        handle = self._file
        if count > self._size - handle.tell():
            raise ScanImportError(f"{self._where()}: the header's line skip ({count} lines) passes the end "
                                  f"of the file ({self._size} bytes)")
        for n in range(count):
            while True:
                line = handle.readline(CHUNK_BYTES)
                if not line:
                    raise ScanImportError(f"{self._where()}: the header's line skip ({count} lines) passes "
                                          f"the end of the file after {n} lines")
                if line.endswith(b"\n"):
                    break
                self.on_step()
            if n % 4096 == 4095:
                self.on_step()

    def _next_segment(self):
        self.close()
        self._index += 1
        if self._index >= len(self._segments):
            raise ScanImportError(f"{name_of(self._source)}: the voxel data ends early")
        seg = self._segment
        self._file = handle = open_regular(seg.path, name_of(self._source))
        self._size = size = os.fstat(handle.fileno()).st_size
        self._left = seg.nbytes
        if seg.offset == -1:
            self._check_room(seg, size - seg.nbytes, size)
            handle.seek(size - seg.nbytes)
            self._inflater = None
            return
        if seg.offset > size:
            raise ScanImportError(f"{self._where()} is truncated: its voxel data would start at byte "
                                  f"{seg.offset}, the file has {size} bytes")
        handle.seek(seg.offset)
        self._skip_lines(seg.line_skip)
        if seg.codec:
            self._inflater = bz2.BZ2Decompressor() if seg.codec == "bzip2" else zlib.decompressobj(32 + 15)
            self._skipping = True
            try:
                self._discard(seg.byte_skip, 0)
            finally:
                self._skipping = False
        else:
            self._inflater = None
            self._check_room(seg, handle.tell() + seg.byte_skip, size)
            handle.seek(seg.byte_skip, os.SEEK_CUR)

    def _truncated(self, got):
        seg = self._segment
        if self._skipping:      # the stream ended whole inside the skip: the header is wrong, not the file
            return ScanImportError(f"{self._where()}: the header's byte skip ({seg.byte_skip} bytes) passes the end "
                                   f"of the decoded data, which holds only {got} bytes (check 'byte skip')")
        after = f" after the header's byte skip of {seg.byte_skip}" if seg.byte_skip else ""
        return ScanImportError(f"{self._where()} is truncated: {seg.nbytes} bytes of voxel data expected{after}, "
                               f"the {'compressed data' if seg.codec else 'file'} holds only {got}")

    def _inflate(self, limit):
        """Up to `limit` more decoded bytes of the current segment: b'' while more input is
        needed or once the compressed stream has ended; raises if the file ends first."""
        d = self._inflater
        if d.eof:
            return b""
        try:
            if isinstance(d, bz2.BZ2Decompressor):
                data = self._file.read(CHUNK_BYTES) if d.needs_input else b""
                if d.needs_input and not data:
                    raise ScanImportError(f"{self._where()} is truncated: the file ends inside the compressed "
                                          "voxel data")
                return d.decompress(data, limit)
            data = d.unconsumed_tail or self._file.read(CHUNK_BYTES)
            out = d.decompress(data, limit)
            if not data and not out and not d.eof:
                raise ScanImportError(f"{self._where()} is truncated: the file ends inside the compressed "
                                      "voxel data")
            return out
        except (zlib.error, OSError, EOFError, ValueError) as error:   # zlib's and bz2's texts are fixed
            raise ScanImportError(f"{self._where()}: the compressed voxel data is corrupt ({error})") from None

    def _fill(self, view, before):
        """Fill `view` from the current segment, `before` of its bytes having been passed."""
        filled = 0
        while filled < len(view):
            if self._inflater is None:
                got = self._file.readinto(view[filled:])
                if not got:         # the file shrank after its size was checked
                    raise self._truncated(before + filled)
            else:
                out = self._inflate(len(view) - filled)
                got = len(out)
                if got:
                    view[filled:filled + got] = out
                elif self._inflater.eof:
                    raise self._truncated(before + filled)
            filled += got

    def _discard(self, count, before):
        scratch = memoryview(bytearray(min(count, CHUNK_BYTES)))
        while count > 0:
            step = min(count, len(scratch))
            self._fill(scratch[:step], before)
            before += step
            count -= step
            self.on_step()

    def _finish(self):
        """All of the segment's bytes are read: a compressed stream must end right here (so
        that zlib and bzip2 check their checksum), with nothing after it in the file."""
        d = self._inflater
        if d is None:
            return          # uncompressed: its size was checked exactly
        while not d.eof:
            if self._inflate(1):
                raise ScanImportError(
                    f"{self._where()}: the compressed data holds more than the {self._segment.nbytes} bytes of "
                    f"voxel data the header's sizes and type give (check them)")
        after = len(d.unused_data) + self._size - self._file.tell()
        if after:
            raise ScanImportError(f"{self._where()}: {after} bytes follow the end of the compressed voxel data")

    def readinto(self, view):
        """Fill the writable buffer `view` with the next len(view) bytes of the stream."""
        view = memoryview(view).cast("B")
        pos = 0
        while pos < len(view):
            if self._left == 0:
                self._next_segment()
            step = min(len(view) - pos, self._left)
            self._fill(view[pos:pos + step], self._segment.nbytes - self._left)
            self._left -= step
            pos += step
            if self._left == 0:
                self._finish()

    def skip(self, count):
        """Pass over `count` bytes (e.g. the time points before the one wanted)."""
        while count > 0:
            if self._left == 0:
                self._next_segment()
            step = min(count, self._left)
            if self._inflater is None:
                self._file.seek(step, os.SEEK_CUR)
            else:
                self._discard(step, self._segment.nbytes - self._left)
            self._left -= step
            count -= step
            if self._left == 0:
                self._finish()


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
    skip = 0
    if extra is not None and extra == len(sizes) - 1:
        # time is the slowest axis: jump to the wanted volume, then read it alone
        skip = index * math.prod(sizes[:-1]) * dtype.itemsize
        sizes, extra = sizes[:-1], None
    inner = sizes[:-1]
    plane = math.prod(inner) * dtype.itemsize      # bytes per step along the slowest axis
    count = sizes[-1]
    step = max(1, min(count, SLAB_BYTES // max(plane, 1)))
    total = -(-count // step)
    done = 0        # slabs finished
    stream.on_step = lambda: progress(done, total)     # skips report (and so can be cancelled) too
    stream.skip(skip)
    buffer = bytearray(step * plane)
    for k0 in range(0, count, step):
        n = min(step, count - k0)
        view = memoryview(buffer)[:n * plane]
        stream.readinto(view)
        block = np.frombuffer(view, dtype=dtype).reshape([n] + inner[::-1]).T
        if extra is not None:
            block = block[(slice(None),) * extra + (index,)]
        put_slab(values, k0, block)
        done += 1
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
