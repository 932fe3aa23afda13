"""Which files a header may make the importer read, and how much memory a scan may ask for.

A detached header (NRRD `data file`, MetaImage `ElementDataFile`, a DICOMDIR's
ReferencedFileID) names other files, a TIFF stack folder lists its slices and a
DICOM folder holds its files (`folder_file`, `folder_member`).
By default they may name only regular files in the header's own folder or below
it, after resolving symlinks: an absolute path, a `..` that climbs out, a
symlink that escapes, a device, fifo or /proc file is refused with one line
naming the header and the path. `ReadOptions.allow_external_files` (the CLI's
--allow-external-files, the import dialog's checkbox) lifts the folder rule for
a user who knows why; non-regular files are refused always (in a DICOM folder, which
may hold anything besides the scan, they are skipped unopened).

Memory (`require_memory`): the import's peak is judged against what the machine has free
and what the process's own limits (RLIMIT_AS, RLIMIT_DATA) leave, before anything is allocated.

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


def _inside(folder, resolved):
    """Whether the resolved path lies in the resolved `folder` or below it."""
    try:
        return os.path.commonpath([folder, resolved]) == folder
    except ValueError:      # different drives
        return False


ALLOW_HINT = "allow other locations with --allow-external-files or the import dialog's 'Allow External Files'"
HEADER_RULE = "a header may reference only files in its own folder or below it"
FOLDER_RULE = "a scan folder may hold only files in it or below it, and this one links out of it"


def _checked(owner, folder, reference, allow_external, must_exist, rule=HEADER_RULE):
    """The resolved path of `reference` (relative to `folder`), checked; `owner` names the referrer."""
    try:
        joined = reference if os.path.isabs(reference) else os.path.join(folder, reference)
        resolved = os.path.realpath(joined)
    except (ValueError, OSError):       # NUL bytes, symlink loops
        raise ScanImportError(f"{owner}: refusing to read {shown(reference)}: not a valid file name") from None
    if not allow_external and not _inside(folder, resolved):
        raise ScanImportError(f"{owner}: refusing to read {shown(reference)}: {rule} ({ALLOW_HINT})")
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
    return _checked(_name(folder), os.path.realpath(folder), name, allow_external, True, FOLDER_RULE)


def folder_member(folder, path, allow_external=False):
    """The resolved path of `path`, a file found by walking the scan folder `folder` (the files
    of a DICOM folder, which may hold anything besides the scan), or None for what is no
    regular file (a fifo, socket or device in the folder, a dangling link: skipped, never
    opened). A symlink that resolves out of the folder refuses the scan, as in a TIFF
    folder (`folder_file`), so that no file outside is opened; allow_external lifts that."""
    root = os.path.realpath(folder)
    try:
        resolved = os.path.realpath(path)
    except (ValueError, OSError):       # a symlink loop
        return None
    if not allow_external and not _inside(root, resolved):
        shown_as = os.path.relpath(path, folder) if os.path.isdir(folder) else _name(path)
        raise ScanImportError(f"{_name(folder)}: refusing to read {shown(shown_as)}: {FOLDER_RULE} ({ALLOW_HINT})")
    try:
        info = os.stat(resolved)
    except OSError:
        return None
    return None if _not_regular(info, resolved) else resolved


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


def _proc_fields(path):
    """{'Name': bytes} of a /proc file of 'Name: <n> kB' lines (Linux), else {}."""
    try:
        with open(path) as f:
            return {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f
                    if ":" in line and line.rstrip().endswith("kB")}
    except (OSError, ValueError, IndexError):
        return {}


def system_memory():
    """Bytes the machine can still give: MemAvailable plus free swap (Linux), else None."""
    fields = _proc_fields("/proc/meminfo")
    if not fields:
        return None
    return fields.get("MemAvailable", fields.get("MemFree", 0)) + fields.get("SwapFree", 0)


def limit_room():
    """Bytes this process may still map under its own limits, or None when it has none:
    RLIMIT_AS (`ulimit -v`) less the address space in use (VmSize), RLIMIT_DATA less the
    data in use (VmData, what that limit counts). Past either, an allocation fails however
    much memory the machine has (numpy raises MemoryError, C++ code aborts with bad_alloc)."""
    try:
        import resource
    except ImportError:         # not on Windows
        return None
    status = None       # read only under a limit
    room = None
    for limit, used in ((resource.RLIMIT_AS, "VmSize"), (getattr(resource, "RLIMIT_DATA", None), "VmData")):
        if limit is None:
            continue
        try:
            soft = resource.getrlimit(limit)[0]
        except (OSError, ValueError):
            continue
        if soft == resource.RLIM_INFINITY or soft < 0:
            continue
        status = _proc_fields("/proc/self/status") if status is None else status
        left = max(int(soft) - status.get(used, 0), 0)
        room = left if room is None else min(room, left)
    return room


LIBRARY_HEADROOM = 64 << 20
"""Address space an import needs besides its voxels under a process limit: OpenBLAS maps a
32 MiB buffer on the first matrix operation (and, refused it, retries for ever: a hang, not
an error), threads map their stacks. Only a process limit makes it count: the machine's
memory is overcommitted for such mappings."""


def available_memory():
    """Bytes this process can still allocate for a scan: the machine's (`system_memory`) or
    what its own limits leave (`limit_room`, less LIBRARY_HEADROOM), whichever is less;
    None when neither is known."""
    room = limit_room()
    known = [n for n in (system_memory(), None if room is None else max(room - LIBRARY_HEADROOM, 0))
             if n is not None]
    return min(known) if known else None


def require_headroom(path):
    """Refuse an import at its start when the process's memory limit leaves less than
    LIBRARY_HEADROOM: the readers' first matrix operation would hang in OpenBLAS before
    `require_memory` could judge the scan."""
    room = limit_room()
    if room is not None and room < LIBRARY_HEADROOM:
        raise ScanImportError(
            f"{_name(path)}: only {_gib(room)} of memory is left under this process's memory limit "
            f"(ulimit -v or -d); an import needs {_gib(LIBRARY_HEADROOM)} besides the scan: raise the limit")


def _gib(nbytes):
    """A memory figure in GiB, MiB or kiB, three digits (a small scan's "0.0 GiB" says nothing)."""
    for shift, unit in ((30, "GiB"), (20, "MiB"), (10, "kiB")):
        if nbytes >= 1 << shift or shift == 10:
            value = nbytes / (1 << shift)
            return f"{value:.0f} {unit}" if value >= 100 else f"{value:.3g} {unit}"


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
        room = limit_room()
        limited = room is not None and room - LIBRARY_HEADROOM <= free
        why = " under this process's memory limit (ulimit -v or -d)" if limited else ""
        raise ScanImportError(
            f"{_name(path)}: a {dims} volume needs about {_gib(need)} of memory to import, "
            f"only {_gib(free)} is available{why}")
    return need
