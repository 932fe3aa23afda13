"""Files written whole or not at all, never over what is there unless asked (bpy-free).

A file is written under a fresh random name in its target folder, created
exclusively (tempfile.mkstemp: O_CREAT | O_EXCL | O_NOFOLLOW, so neither an
existing file nor a planted symlink is ever opened), synced, checked by the
caller's `verify`, and only then given its final name. The final name is taken
with os.link, which fails when the name exists: two writers racing for one name
cannot both win, and nothing is replaced unless if_exists='OVERWRITE' (then an
atomic os.replace). Libraries that write by path (openvdb, Blender) write
through /proc/self/fd/N where Linux has it, so even a swap of the temporary name
cannot redirect them. On any failure the temporary file is removed.
"""

import errno
import os
import re
import struct
import tempfile

IF_EXISTS = ("ERROR", "RENAME", "OVERWRITE")
MAX_NUMBERED = 9999
# link() not supported by the file system (FAT, some network shares): reserve the name instead
_NO_LINK = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.ENOSYS, errno.EXDEV}
_DISK_FULL_BYTES = 1 << 20


class WriteError(Exception):
    """A file that could not be written; the message is one line naming the file."""


def _umask():
    # mkstemp creates 0600; the final file should get the permissions any other tool would give it
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def _reason(exc):
    return exc.strerror or str(exc) if isinstance(exc, OSError) else str(exc)


def disk_full(folder):
    """True when the folder's file system has (almost) no space left: a likely cause of a
    write that did not read back, since some writers (openvdb) do not report failed writes."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < _DISK_FULL_BYTES


def ensure_folder(folder):
    """Create folder and any missing parents; returns the folders created, deepest last, so a
    failed run can remove them (remove_folders). One-line WriteError when it cannot be made."""
    folder = os.path.abspath(folder)
    missing = []
    probe = folder
    while not os.path.isdir(probe):
        if os.path.lexists(probe):
            raise WriteError(f"cannot create the folder {folder}: {probe} is not a folder")
        missing.append(probe)
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    created = []
    for path in reversed(missing):
        try:
            os.mkdir(path)
        except FileExistsError:
            if not os.path.isdir(path):
                raise WriteError(f"cannot create the folder {folder}: {path} is not a folder") from None
            continue
        except OSError as exc:
            remove_folders(created)
            raise WriteError(f"cannot create the folder {folder}: {_reason(exc)}") from None
        created.append(path)
    return created


def remove_folders(created):
    """Remove the folders a run created (ensure_folder), deepest first, where they are empty."""
    for path in reversed(created):
        try:
            os.rmdir(path)
        except OSError:
            pass


def check_writable(folder):
    """One-line WriteError unless folder is an existing, writable folder."""
    if not os.path.isdir(folder):
        raise WriteError(f"the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise WriteError(f"the folder {folder} is not writable")


def same_file(a, b):
    """True when both paths exist and name one file (through links too)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def inside(path, folder):
    """True when path resolves to a location inside folder."""
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return os.path.commonpath([path, folder]) == folder and path != folder


def numbered_names(path):
    """The names if_exists='RENAME' tries: path, then stem_001.ext, stem_002.ext, ...; a path
    that is already numbered (stem_004.ext, as output_path hands out) goes on from its number,
    so two jobs that were both told stem_004 end up with stem_004 and stem_005."""
    stem, ext = os.path.splitext(path)
    numbered = re.fullmatch(r"(.*)_(\d{3,})", stem)
    first = 1
    if numbered:
        stem, first = numbered.group(1), int(numbered.group(2)) + 1
    yield path
    for n in range(first, MAX_NUMBERED + 1):
        yield f"{stem}_{n:03d}{ext}"


def _reserve(tmp, final):
    """Give tmp the name final without replacing an existing file: False if final exists."""
    try:
        os.link(tmp, final)
    except FileExistsError:
        return False
    except OSError as exc:
        if exc.errno not in _NO_LINK:
            raise
        # no hard links here: claim the name exclusively, then move onto our own claim
        try:
            os.close(os.open(final, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)))
        except FileExistsError:
            return False
        try:
            os.replace(tmp, final)
        except OSError:
            os.unlink(final)    # our empty claim
            raise
        return True
    os.unlink(tmp)
    return True


def publish(tmp, final, if_exists="ERROR"):
    """Give the finished tmp its final name; returns the name taken.

    'ERROR': never replace (WriteError if the name exists); 'RENAME': the first free
    of final, stem_001, stem_002, ... at the moment of linking; 'OVERWRITE': replace."""
    if if_exists not in IF_EXISTS:
        raise ValueError(f"if_exists must be one of {IF_EXISTS}")
    if os.path.isdir(final):
        raise WriteError(f"{final} is a folder")
    try:
        if if_exists == "OVERWRITE":
            os.replace(tmp, final)
            return final
        for candidate in (numbered_names(final) if if_exists == "RENAME" else (final,)):
            if _reserve(tmp, candidate):
                return candidate
    except OSError as exc:
        raise WriteError(f"cannot write {final}: {_reason(exc)}") from None
    if if_exists == "RENAME":
        raise WriteError(f"too many numbered files next to {final}")
    raise WriteError(f"{final} exists; choose another name or allow overwriting")


def stage(final, write, verify=None, by_name=False):
    """Write the complete file under a new temporary name beside final and check it;
    returns that name, for publish() (or discard()) once every output of a run is ready.

    write(path) writes the whole file to path, an empty file of ours (open it for
    writing, truncating, as openvdb and Blender do). It is handed /proc/self/fd/N
    where Linux has it, so a swap of the name cannot redirect it; by_name=True hands
    the temporary name instead, for writers that write a sibling and rename it over
    the given name (Blender's .blend save). verify(path) raises when what was written is
    not what was meant. Errors are one-line WriteErrors; the temporary file never
    survives them."""
    folder = os.path.dirname(os.path.abspath(final))
    check_writable(folder)
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(final) + ".", suffix=".part", dir=folder)
    except OSError as exc:
        raise WriteError(f"cannot write {final}: {_reason(exc)}") from None
    try:
        try:
            os.fchmod(fd, 0o666 & ~_umask())
            fd_path = f"/proc/self/fd/{fd}"
            if by_name or not os.path.exists(fd_path):
                os.close(fd)
                fd = None
                write(tmp)
                # the writer may have put a new file at the name: sync that one, never a link
                fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
            else:
                write(fd_path)
                ours, now = os.fstat(fd), os.lstat(tmp)
                if (ours.st_dev, ours.st_ino) != (now.st_dev, now.st_ino):
                    raise WriteError(f"cannot write {final}: its temporary file was replaced while writing")
            os.fsync(fd)
        finally:
            if fd is not None:
                os.close(fd)
        if verify is not None:
            try:
                verify(tmp)
            except Exception as exc:
                if disk_full(folder):
                    raise WriteError(f"cannot write {final}: no space left on device") from None
                if isinstance(exc, WriteError):
                    raise
                raise WriteError(f"cannot write {final}: the written file does not read back "
                                 f"({_reason(exc)})") from None
        return tmp
    except OSError as exc:
        discard(tmp)
        raise WriteError(f"cannot write {final}: {_reason(exc)}") from None
    except BaseException:
        discard(tmp)
        raise


def discard(tmp):
    """Remove a staged temporary file (no error if it is gone)."""
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def write_file(final, write, verify=None, if_exists="ERROR", by_name=False):
    """Write final whole or not at all (stage, then publish); returns the name the file got."""
    tmp = stage(final, write, verify, by_name)
    try:
        return publish(tmp, final, if_exists)
    finally:
        if os.path.lexists(tmp):
            discard(tmp)


def png_size(path):
    """(width, height) of a complete PNG file, else WriteError: the signature, the IHDR
    chunk and the closing IEND chunk must all be there (a truncated file has no IEND)."""
    with open(path, "rb") as f:
        head = f.read(24)
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 12))
        tail = f.read(12)
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise WriteError(f"{path} is not a PNG file")
    if tail[4:8] != b"IEND":
        raise WriteError(f"{path} is truncated (no IEND chunk)")
    return struct.unpack(">II", head[16:24])
