"""volume/safe_write.py without Blender: exclusive temporary files, verified, published without
replacing what is there; every case checks that nothing is left behind and existing files are
byte-identical afterwards."""

import errno
import os
import struct
import subprocess
import sys
import zlib

import pytest

from mida_paint.volume import safe_write


def listing(folder):
    return sorted(os.listdir(folder))


def write_bytes(data):
    def write(path):
        with open(path, "wb") as f:
            f.write(data)
    return write


def png_bytes(width, height):
    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    rows = b"".join(b"\0" + b"\x80" * (3 * width) for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def test_writes_through_an_exclusive_temporary_file_and_publishes(tmp_path):
    seen = []

    def write(path):
        # the writer gets an empty file of ours, by descriptor path, with a random name beside the target
        seen.append((path, os.path.getsize(path), [n for n in os.listdir(tmp_path) if n.endswith(".part")]))
        write_bytes(b"payload")(path)

    final = str(tmp_path / "out.vdb")
    assert safe_write.write_file(final, write) == final
    path, size, temps = seen[0]
    assert path.startswith("/proc/self/fd/") and size == 0
    assert len(temps) == 1 and temps[0].startswith(".out.vdb.")
    assert open(final, "rb").read() == b"payload"
    assert listing(tmp_path) == ["out.vdb"]
    mode = os.stat(final).st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask        # not mkstemp's 0600


def test_existing_file_is_never_replaced_unless_asked(tmp_path):
    final = tmp_path / "out.vdb"
    final.write_bytes(b"precious")
    with pytest.raises(safe_write.WriteError, match="out.vdb exists"):
        safe_write.write_file(str(final), write_bytes(b"new"))
    assert final.read_bytes() == b"precious" and listing(tmp_path) == ["out.vdb"]
    assert safe_write.write_file(str(final), write_bytes(b"new"), if_exists="OVERWRITE") == str(final)
    assert final.read_bytes() == b"new" and listing(tmp_path) == ["out.vdb"]


def test_rename_takes_the_next_free_number_when_linking(tmp_path):
    (tmp_path / "scan.vdb").write_bytes(b"a")
    (tmp_path / "scan_001.vdb").write_bytes(b"b")
    # two jobs that were both told scan_002 is free (output_path's answer): the second gets scan_003
    got = [safe_write.write_file(str(tmp_path / "scan_002.vdb"), write_bytes(b"c"), if_exists="RENAME"),
           safe_write.write_file(str(tmp_path / "scan_002.vdb"), write_bytes(b"d"), if_exists="RENAME"),
           safe_write.write_file(str(tmp_path / "scan.vdb"), write_bytes(b"e"), if_exists="RENAME")]
    assert [os.path.basename(p) for p in got] == ["scan_002.vdb", "scan_003.vdb", "scan_004.vdb"]
    assert listing(tmp_path) == ["scan.vdb", "scan_001.vdb", "scan_002.vdb", "scan_003.vdb", "scan_004.vdb"]
    assert [(tmp_path / n).read_bytes() for n in listing(tmp_path)] == [b"a", b"b", b"c", b"d", b"e"]


def test_planted_symlinks_are_not_followed(tmp_path):
    """Links planted at every name a writer could predict (the final name with .part, the old
    fixed temporary name) point at a victim file; the victim stays byte-identical."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"do not touch")
    out = tmp_path / "out"
    out.mkdir()
    for name in ("out.vdb.part", ".out.vdb.part", "out.vdb"):
        os.symlink(victim, out / name)
    with pytest.raises(safe_write.WriteError, match="exists"):
        safe_write.write_file(str(out / "out.vdb"), write_bytes(b"evil"))
    assert victim.read_bytes() == b"do not touch"
    os.unlink(out / "out.vdb")
    safe_write.write_file(str(out / "out.vdb"), write_bytes(b"data"))
    assert victim.read_bytes() == b"do not touch"
    assert not os.path.islink(out / "out.vdb") and (out / "out.vdb").read_bytes() == b"data"
    assert listing(out) == [".out.vdb.part", "out.vdb", "out.vdb.part"]


def test_overwrite_replaces_a_symlink_not_its_target(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"do not touch")
    os.symlink(victim, tmp_path / "out.png")
    safe_write.write_file(str(tmp_path / "out.png"), write_bytes(b"img"), if_exists="OVERWRITE")
    assert victim.read_bytes() == b"do not touch"
    assert not os.path.islink(tmp_path / "out.png") and (tmp_path / "out.png").read_bytes() == b"img"


def test_name_swapped_for_a_symlink_during_the_write_is_refused(tmp_path):
    """An attacker in the folder replaces the temporary name while the library writes: the
    data still went to our file (descriptor path), and the swapped name is not published."""
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"do not touch")

    def write(path):
        tmp = next(tmp_path / n for n in os.listdir(tmp_path) if n.endswith(".part"))
        os.unlink(tmp)
        os.symlink(victim, tmp)
        write_bytes(b"data")(path)

    with pytest.raises(safe_write.WriteError, match="replaced while writing"):
        safe_write.write_file(str(tmp_path / "out.vdb"), write)
    assert victim.read_bytes() == b"do not touch"
    assert listing(tmp_path) == ["victim.txt"]


def test_disk_full_while_writing_is_an_error_and_leaves_nothing(tmp_path, monkeypatch):
    real_write = os.write

    def full(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def write(path):
        fd = os.open(path, os.O_WRONLY)
        try:
            real_write(fd, b"half")
            monkeypatch.setattr(os, "write", full)
            os.write(fd, b"the rest")
        finally:
            os.close(fd)

    (tmp_path / "keep.txt").write_bytes(b"k")
    with pytest.raises(safe_write.WriteError) as info:
        safe_write.write_file(str(tmp_path / "out.vdb"), write)
    assert str(info.value) == f"cannot write {tmp_path / 'out.vdb'}: No space left on device"
    assert listing(tmp_path) == ["keep.txt"]


def test_failed_fsync_is_an_error(tmp_path, monkeypatch):
    def failing(fd):
        raise OSError(errno.EIO, os.strerror(errno.EIO))
    monkeypatch.setattr(os, "fsync", failing)
    with pytest.raises(safe_write.WriteError, match="Input/output error"):
        safe_write.write_file(str(tmp_path / "out.vdb"), write_bytes(b"x"))
    assert listing(tmp_path) == []


def test_verification_failure_removes_the_temporary_file(tmp_path):
    def verify(path):
        raise ValueError("grid count 0, expected 1")
    (tmp_path / "out.vdb").write_bytes(b"old")
    with pytest.raises(safe_write.WriteError) as info:
        safe_write.write_file(str(tmp_path / "out.vdb"), write_bytes(b"x"), verify, if_exists="OVERWRITE")
    assert "does not read back (grid count 0, expected 1)" in str(info.value)
    assert listing(tmp_path) == ["out.vdb"] and (tmp_path / "out.vdb").read_bytes() == b"old"


def test_writer_exception_propagates_and_leaves_nothing(tmp_path):
    class Cancelled(Exception):
        pass

    def write(path):
        write_bytes(b"partial")(path)
        raise Cancelled()
    with pytest.raises(Cancelled):
        safe_write.write_file(str(tmp_path / "out.vdb"), write)
    assert listing(tmp_path) == []


@pytest.mark.parametrize("case", ["missing", "below_file"])
def test_folder_problems_are_one_line(tmp_path, case):
    (tmp_path / "file").write_bytes(b"f")
    folder = tmp_path / ("nope" if case == "missing" else "file")
    with pytest.raises(safe_write.WriteError) as info:
        safe_write.write_file(str(folder / "out.vdb"), write_bytes(b"x"))
    assert "\n" not in str(info.value) and str(folder) in str(info.value)
    assert listing(tmp_path) == ["file"] and (tmp_path / "file").read_bytes() == b"f"


def test_ensure_folder_reports_what_it_created_and_remove_folders_undoes_it(tmp_path):
    (tmp_path / "a").mkdir()
    created = safe_write.ensure_folder(tmp_path / "a" / "b" / "c")
    assert created == [str(tmp_path / "a" / "b"), str(tmp_path / "a" / "b" / "c")]
    safe_write.remove_folders(created)
    assert listing(tmp_path / "a") == []
    (tmp_path / "f").write_bytes(b"f")
    with pytest.raises(safe_write.WriteError, match="is not a folder"):
        safe_write.ensure_folder(tmp_path / "f" / "sub")
    assert listing(tmp_path) == ["a", "f"]


def test_hard_links_unavailable_falls_back_to_an_exclusive_claim(tmp_path, monkeypatch):
    def no_link(src, dst):
        raise OSError(errno.EPERM, "Operation not permitted")
    monkeypatch.setattr(os, "link", no_link)
    (tmp_path / "out.vdb").write_bytes(b"old")
    with pytest.raises(safe_write.WriteError, match="exists"):
        safe_write.write_file(str(tmp_path / "out.vdb"), write_bytes(b"new"))
    got = safe_write.write_file(str(tmp_path / "out.vdb"), write_bytes(b"new"), if_exists="RENAME")
    assert os.path.basename(got) == "out_001.vdb" and open(got, "rb").read() == b"new"
    assert listing(tmp_path) == ["out.vdb", "out_001.vdb"] and (tmp_path / "out.vdb").read_bytes() == b"old"


def test_concurrent_writers_to_one_name_exactly_one_wins(tmp_path):
    """Processes racing for one name: one publishes, the others get 'exists'; with RENAME all
    publish, each under its own number."""
    script = (
        "import sys, time; sys.path.insert(0, sys.argv[1]);"
        "from volume import safe_write;"
        "t = float(sys.argv[4]);"
        "w = lambda p: (time.sleep(max(0, t - time.time())), open(p, 'wb').write(sys.argv[3].encode()));"
        "r = 0\n"
        "try: safe_write.write_file(sys.argv[2], w, if_exists=sys.argv[5])\n"
        "except safe_write.WriteError as e: print(e); r = 1\n"
        "sys.exit(r)")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for mode in ("ERROR", "RENAME"):
        folder = tmp_path / mode
        folder.mkdir()
        import time
        start = time.time() + 1.0
        procs = [subprocess.Popen([sys.executable, "-c", script, root, str(folder / "scan.vdb"), f"w{n}",
                                   str(start), mode], stdout=subprocess.PIPE, text=True) for n in range(4)]
        results = [(p.wait(30), p.stdout.read()) for p in procs]
        if mode == "ERROR":
            assert sorted(code for code, _ in results) == [0, 1, 1, 1]
            assert all("scan.vdb exists" in text for code, text in results if code)
            assert listing(folder) == ["scan.vdb"]
            assert (folder / "scan.vdb").read_bytes() in {b"w0", b"w1", b"w2", b"w3"}
        else:
            assert [code for code, _ in results] == [0, 0, 0, 0]
            assert listing(folder) == ["scan.vdb", "scan_001.vdb", "scan_002.vdb", "scan_003.vdb"]
            assert {(folder / n).read_bytes() for n in listing(folder)} == {b"w0", b"w1", b"w2", b"w3"}


def test_png_check_needs_signature_header_and_end(tmp_path):
    data = png_bytes(7, 5)
    path = tmp_path / "a.png"
    path.write_bytes(data)
    assert safe_write.png_size(str(path)) == (7, 5)
    path.write_bytes(data[:-6])
    with pytest.raises(safe_write.WriteError, match="truncated"):
        safe_write.png_size(str(path))
    path.write_bytes(b"GIF89a" + data[6:])
    with pytest.raises(safe_write.WriteError, match="not a PNG"):
        safe_write.png_size(str(path))
    path.write_bytes(b"")
    with pytest.raises(safe_write.WriteError, match="not a PNG"):
        safe_write.png_size(str(path))


def test_real_full_disk_on_a_tiny_tmpfs(tmp_path):
    """A 64 kB tmpfs where the machine allows mounting one (root): a writer that does not check
    its writes (as openvdb does not) is caught by the verification, and nothing is left."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        data = png_bytes(300, 300)      # ~1 kB compressed: make it big enough not to fit
        data = data[:-12] + b"\0" * 200_000 + data[-12:]

        def careless(path):
            with open(path, "wb", buffering=0) as f:
                for i in range(0, len(data), 4096):
                    try:
                        f.write(data[i:i + 4096])
                    except OSError:
                        pass        # a writer that ignores its errors

        with pytest.raises(safe_write.WriteError) as info:
            safe_write.write_file(str(mount / "out.png"), careless, lambda p: safe_write.png_size(p))
        assert str(info.value) == f"cannot write {mount / 'out.png'}: no space left on device"
        assert listing(mount) == []
    finally:
        subprocess.run(["umount", str(mount)], check=True)
