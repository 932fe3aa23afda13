"""Which files a header may make the importer read, and how much memory a scan may ask for.

A detached header (NRRD `data file`, MetaImage `ElementDataFile`, a DICOMDIR's
ReferencedFileID) names other files, and a TIFF stack folder lists its slices.
By default they may name only regular files in the header's own folder or below
it, after resolving symlinks: an absolute path, a `..` that climbs out, a
symlink that escapes, a device, fifo or /proc file is refused with one line
naming the header and the path. `ReadOptions.allow_external_files` (the CLI's
--allow-external-files, the import dialog's checkbox) lifts the folder rule for
a user who knows why; non-regular files are refused always.

Files are opened with `open_regular`, which never blocks on a fifo and checks
the opened file itself (not only its name), so a file swapped after the check
is still refused.
"""

import os
import re
import stat

from . import ScanImportError

MAX_DATA_FILES = 1 << 20        # more data files than any scan has: a hostile header
PATTERN = re.compile(r"(?:[^%]|%%)*%0?\d{0,2}[diu](?:[^%]|%%)*")   # one %d, width below 100


def _name(path):
    return os.path.basename(os.path.normpath(path)) or path


def shown(reference):
    """A header's reference as a message may quote it: repr (no raw bytes, one line), short."""
    text = reference if len(reference) <= 80 else reference[:30] + "..." + reference[-47:]   # keep the name
    return repr(text)


def _not_regular(info, resolved):
    return not stat.S_ISREG(info.st_mode) or resolved.startswith(("/proc/", "/sys/"))


def _checked(owner, folder, reference, allow_external, must_exist):
    """The resolved path of `reference` (relative to `folder`), checked; `owner` names the referrer."""
    try:
        joined = reference if os.path.isabs(reference) else os.path.join(folder, reference)
        resolved = os.path.realpath(joined)
    except (ValueError, OSError):       # NUL bytes, symlink loops
        raise ScanImportError(f"{owner}: refusing to read {shown(reference)}: not a valid file name") from None
    if not allow_external:
        try:
            inside = os.path.commonpath([folder, resolved]) == folder
        except ValueError:      # different drives
            inside = False
        if not inside:
            raise ScanImportError(
                f"{owner}: refusing to read {shown(reference)}: a header may reference only files in "
                f"its own folder or below it (allow other locations with --allow-external-files or the "
                f"import dialog's 'Allow External Files')")
    try:
        info = os.stat(resolved)
    except FileNotFoundError:
        if must_exist:
            raise ScanImportError(
                f"{owner}: its data file {_name(resolved)} is missing; the header points to "
                f"{shown(reference)}") from None
        return resolved
    except OSError as error:
        raise ScanImportError(f"{owner}: cannot open {shown(reference)} ({error.strerror})") from None
    if _not_regular(info, resolved):
        raise ScanImportError(f"{owner}: refusing to read {shown(reference)}: not a regular file")
    return resolved


def referenced_file(header_path, reference, allow_external=False, must_exist=True):
    """The resolved path of the file `reference` (as written in the header at `header_path`).

    Raises ScanImportError unless it is a regular file inside the header's folder (or
    anywhere, with allow_external). With must_exist False a missing file is returned as
    its resolved path (the caller reports it), but the folder rule still applies."""
    folder = os.path.realpath(os.path.dirname(os.path.abspath(header_path)))
    return _checked(_name(header_path), folder, reference, allow_external, must_exist)


def folder_file(folder, name, allow_external=False):
    """The resolved path of the file `name` listed in `folder` (a slice of a TIFF stack),
    under the same rules: a symlink out of the folder, a fifo or a device is refused."""
    return _checked(_name(folder), os.path.realpath(folder), name, allow_external, True)


def open_regular(path, owner=None):
    """Open `path` for binary reading; refuse anything but a regular file, without
    blocking on a fifo (O_NONBLOCK) and judged by the opened file itself."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    fd = os.open(path, flags)
    try:
        info = os.fstat(fd)
        if _not_regular(info, os.path.realpath(path)):
            raise ScanImportError(f"{owner or _name(path)}: refusing to read {_name(path)}: not a regular file")
        handle = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    return handle


def data_file_names(spec, listed, field):
    """The file names of a detached header's data-file field (NRRD `data file`, MetaImage
    `ElementDataFile`): the listed names after LIST, a sprintf pattern `name%03d.raw MIN MAX
    STEP [SUBDIM]` (MAX included, STEP may be negative) or one name. Raises ScanImportError
    (without the file's name: the caller adds it) for a malformed or oversized pattern."""
    tokens = spec.split()
    if listed is not None:
        names = [n for n in listed if n and not n.startswith("#")]
        if not names:
            raise ScanImportError(f"'{field}: LIST' is followed by no file names")
        return names
    if "%" in spec and len(tokens) in (4, 5) and all(re.fullmatch(r"-?\d{1,12}", t) for t in tokens[1:4]):
        first, last, step = (int(t) for t in tokens[1:4])
        if step == 0 or (last - first) * step < 0:
            raise ScanImportError(f"the {field} range is empty or its step is 0")
        if not PATTERN.fullmatch(tokens[0]):
            raise ScanImportError(f"the {field} pattern must hold one %d (of width below 100)")
        count = (last - first) // step + 1
        if count > MAX_DATA_FILES:
            raise ScanImportError(f"the {field} pattern names {count} files, more than any scan has")
        return [tokens[0] % n for n in range(first, last + (1 if step > 0 else -1), step)]
    return [spec.strip()]


# -- memory ----------------------------------------------------------------------
IMPORT_PEAK_FACTOR = 2.25
"""Peak memory of an import over the float32 size of the scan (bench/memory_import.py:
2.17-2.18x for DICOM, .nii and .nii.gz at 512x512x300)."""


def available_memory():
    """Bytes this process can still allocate: MemAvailable plus free swap (Linux), else None."""
    try:
        with open("/proc/meminfo") as f:
            fields = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f if ":" in line}
        return fields.get("MemAvailable", fields.get("MemFree", 0)) + fields.get("SwapFree", 0)
    except (OSError, ValueError, IndexError):
        return None


def _gib(nbytes):
    return f"{nbytes / (1 << 30):.1f} GiB"


def require_memory(shape, path, factor=IMPORT_PEAK_FACTOR):
    """Refuse, before allocating, a scan whose import would not fit in memory.

    `shape` is the voxel count per axis from the header; the estimate is
    factor x the float32 size. Raises ScanImportError with the figures."""
    voxels = 1
    for n in shape:
        voxels *= max(int(n), 0)
    need = int(voxels * 4 * factor)
    free = available_memory()
    if free is not None and need > free:
        dims = " x ".join(str(int(n)) for n in shape)
        raise ScanImportError(
            f"{_name(path)}: a {dims} volume needs about {_gib(need)} of memory to import, "
            f"only {_gib(free)} is available")
    return need
