"""Which files a header may make the importer read, and how much memory a scan may ask for.

A detached header (NRRD `data file`, MetaImage `ElementDataFile`, a DICOMDIR's
ReferencedFileID) names other files. By default it may name only regular files in
its own folder or below it, after resolving symlinks: an absolute path, a `..`
that climbs out, a symlink that escapes, a device, fifo or /proc file is refused
with one line naming the header and the path. `ReadOptions.allow_external_files`
(the CLI's --allow-external-files, the import dialog's checkbox) lifts the folder
rule for a user who knows why; non-regular files are refused always.
"""

import os
import stat

from . import ScanImportError


def _name(path):
    return os.path.basename(os.path.normpath(path)) or path


def referenced_file(header_path, reference, allow_external=False, must_exist=True):
    """The resolved path of the file `reference` (as written in the header at `header_path`).

    Raises ScanImportError unless it is a regular file inside the header's folder (or
    anywhere, with allow_external). With must_exist False a missing file is returned as
    its resolved path (the caller reports it), but the folder rule still applies."""
    folder = os.path.realpath(os.path.dirname(os.path.abspath(header_path)))
    joined = reference if os.path.isabs(reference) else os.path.join(folder, reference)
    resolved = os.path.realpath(joined)
    shown = reference if len(reference) <= 200 else reference[:200] + "..."
    if not allow_external:
        try:
            inside = os.path.commonpath([folder, resolved]) == folder
        except ValueError:      # different drives
            inside = False
        if not inside:
            raise ScanImportError(
                f"{_name(header_path)}: refusing to read {shown!r}: a header may reference only files in "
                f"its own folder or below it (allow other locations with --allow-external-files or the "
                f"import dialog's 'Allow External Files')")
    try:
        info = os.stat(resolved)
    except FileNotFoundError:
        if must_exist:
            raise ScanImportError(
                f"{_name(header_path)}: its data file {_name(resolved)} is missing; the header points to "
                f"{shown!r}") from None
        return resolved
    except OSError as error:
        raise ScanImportError(f"{_name(header_path)}: cannot open {shown!r} ({error.strerror})") from None
    if not stat.S_ISREG(info.st_mode) or resolved.startswith("/proc/") or resolved.startswith("/sys/"):
        raise ScanImportError(
            f"{_name(header_path)}: refusing to read {shown!r}: not a regular file")
    return resolved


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
