"""Hostile DICOM and NIfTI input through volume.importing.ImportJob (bpy-free).

Every case starts from small files written by pydicom or nibabel and corrupts them by
code. Each asserts its outcome (refused with key words, or imported with a named
warning), that every message is one line and leaks no header content (marker strings
sit in PatientName, PatientID and the NIfTI descrip), that library warnings came back
as the scan's own (prefixed with the file name) and not on stderr, and that the output
folder holds nothing but a successful import's .vdb.
"""

import builtins
import gc
import io
import os
import shutil
import stat
import sys
import time
import warnings

import numpy as np
import pytest

pydicom = pytest.importorskip("pydicom")
nib = pytest.importorskip("nibabel")
from pydicom.uid import generate_uid  # noqa: E402

import helpers  # noqa: E402
from mida_paint.volume import importing  # noqa: E402
from mida_paint.volume.importers import ReadOptions, ScanImportError, dicom, references  # noqa: E402
from scan_files import dicom_dataset  # noqa: E402

PATIENT_NAME, PATIENT_ID, DESCRIP = "Zorglub^Markerpatient", "PIDMARK0042", "DESCRIPMARK99"
MARKERS = (PATIENT_NAME, "Zorglub", "Markerpatient", PATIENT_ID, DESCRIP)
ROWS, COLS, SLICES = 10, 12, 6


# ---------------------------------------------------------------------------
# writers of the clean files

def write_series(folder, tweak=None, slices=SLICES):
    """An axial CT series, one file per slice, with marker strings in the patient fields;
    tweak(k, ds) corrupts slice k's dataset before it is written. Returns the paths."""
    os.makedirs(folder, exist_ok=True)
    # UIDs from the folder's name, not random: the files' bytes (where a fuzz test's flips land) repeat
    name = os.path.basename(os.path.normpath(folder))
    uid = generate_uid(entropy_srcs=[name])
    rng = np.random.default_rng(7)
    paths = []
    for k in range(slices):
        ds = dicom_dataset(ROWS, COLS, uid)
        ds.PatientName, ds.PatientID = PATIENT_NAME, PATIENT_ID
        ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = generate_uid(entropy_srcs=[name, str(k)])
        ds.SeriesDescription = "hostile"
        ds.InstanceNumber = k + 1
        ds.ImagePositionPatient = [0.0, 0.0, 2.5 * k]
        ds.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        ds.PixelSpacing = [0.7, 0.9]
        ds.RescaleSlope, ds.RescaleIntercept = 1.0, -1024.0
        ds.PixelData = rng.integers(0, 2000, size=(ROWS, COLS)).astype("<i2").tobytes()
        if tweak:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")     # pydicom's own checks of the hostile values
                tweak(k, ds)
        path = os.path.join(folder, f"IM{k:04d}")
        ds.save_as(path, enforce_file_format=True)
        paths.append(path)
    return paths


def write_dicomdir(tmp_path, edit=None):
    """scan/media/DICOMDIR (pydicom's FileSet) over a series; edit(records, media) changes
    the image records' ReferencedFileIDs before the DICOMDIR is saved again."""
    from pydicom.fileset import FileSet
    src = tmp_path / "src"
    fs = FileSet()
    for path in write_series(str(src)):
        fs.add(path)
    media = tmp_path / "scan" / "media"
    fs.write(str(media))
    shutil.rmtree(src)
    if edit:
        ds = pydicom.dcmread(str(media / "DICOMDIR"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # pydicom: '..' is not a valid CS value
            edit([r for r in ds.DirectoryRecordSequence if "ReferencedFileID" in r], media)
            ds.save_as(str(media / "DICOMDIR"))
    return media / "DICOMDIR"


def write_nifti(path, values=None, dtype=np.int16, affine=None, qform_only=False):
    values = np.arange(6 * 5 * 4, dtype=np.float64).reshape(6, 5, 4) if values is None else values
    affine = np.diag([0.8, 0.9, 2.0, 1.0]) if affine is None else affine
    img = nib.Nifti1Image(values.astype(dtype), affine)
    img.header["descrip"] = DESCRIP.encode()
    img.set_qform(affine, code=1)
    img.set_sform(None if qform_only else affine, code=0 if qform_only else 1)
    nib.save(img, str(path))
    return path


def patch_nifti(path, **fields):
    """Overwrite header fields of a written .nii as stored (nibabel's own header layout, no checks)."""
    raw = bytearray(open(path, "rb").read())
    header = nib.Nifti1Header.from_fileobj(io.BytesIO(bytes(raw)), check=False)
    for key, value in fields.items():
        header._structarr[key] = value
    raw[:348] = header.binaryblock
    open(path, "wb").write(raw)
    return path


# ---------------------------------------------------------------------------
# running and judging

def run_import(source, out_dir, options=None):
    os.makedirs(out_dir, exist_ok=True)
    job = importing.ImportJob(helpers.openvdb(), str(source), str(out_dir / "scan.vdb"), options)
    with warnings.catch_warnings(record=True) as escaped:
        warnings.simplefilter("always")
        job.run_and_record()
    library = [str(w.message) for w in escaped if not issubclass(w.category, ResourceWarning)]
    assert library == [], f"library warnings escaped the reader: {library}"
    return job


def clean(text):
    assert "\n" not in text and "Traceback" not in text and "\\x" not in text, text
    for marker in MARKERS:
        assert marker not in text, f"header content in a message: {text}"


def refused(job, out_dir, *words):
    assert job.result is None and not job.cancelled and job.error, job.error
    clean(job.error)
    assert not job.error.startswith("import failed"), job.error     # a reader bug, not a refusal
    for word in words:
        assert word.lower() in job.error.lower(), (word, job.error)
    assert os.listdir(out_dir) == []
    return job.error


def imported(job, out_dir, *words):
    assert job.error == "" and job.result is not None, job.error
    for w in job.result.warnings:
        clean(w)
    assert sorted(os.listdir(out_dir)) == ["scan.vdb"]
    matching = [w for w in job.result.warnings if all(word.lower() in w.lower() for word in words)]
    assert matching, (words, job.result.warnings)
    return matching


@pytest.fixture
def opened(monkeypatch):
    """The paths opened while the test runs (builtins.open, io.open, os.open)."""
    paths = []
    real_open, real_os_open = builtins.open, os.open

    def record(path):
        if isinstance(path, (str, bytes, os.PathLike)):
            paths.append(os.path.realpath(os.fsdecode(path)))
            if os.path.exists(path) and stat.S_ISFIFO(os.stat(path).st_mode):
                raise OSError(f"test: a fifo was opened: {path}")       # it would block for ever

    def fake_open(file, *args, **kwargs):
        record(file)
        return real_open(file, *args, **kwargs)

    def fake_os_open(path, *args, **kwargs):
        record(path)
        return real_os_open(path, *args, **kwargs)

    gc.collect()        # earlier tests' garbage (pydicom's FileSet removes its staging folder) is not the scan's
    helpers.openvdb()       # Blender's modules first: their own files are not the scan's
    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(io, "open", fake_open)
    monkeypatch.setattr(os, "open", fake_os_open)
    return paths


def outside(paths, folder):
    """Opened paths that are neither in `folder` nor the libraries' own files."""
    folder = os.path.realpath(folder)
    libraries = tuple(os.path.realpath(p) for p in {sys.prefix, sys.base_prefix, os.path.dirname(os.__file__)})
    return [p for p in paths if os.path.commonpath([folder, p]) != folder and not p.startswith(libraries)
            and not p.startswith(("/proc/meminfo", "/dev/null"))]


# ---------------------------------------------------------------------------
# DICOM: files outside the scan

def _secret(tmp_path):
    """A valid DICOM slice of another series beside the scan folder: read, it would import."""
    return write_series(str(tmp_path / "secret"), slices=1)[0]


@pytest.mark.parametrize("how", ["climbs", "absolute", "symlink", "fifo"])
def test_dicomdir_reference_out_of_its_folder_is_refused_unopened(tmp_path, opened, how):
    secret = _secret(tmp_path)

    def edit(records, media):
        if how == "climbs":
            records[2].ReferencedFileID = ["..", "..", "secret", "IM0000"]
        elif how == "absolute":
            records[2].ReferencedFileID = secret
        elif how == "symlink":
            os.symlink(secret, media / "LINK")
            records[2].ReferencedFileID = ["LINK"]
        else:
            os.mkfifo(media / "FIFO")
            records[2].ReferencedFileID = ["FIFO"]
    dicomdir = write_dicomdir(tmp_path, edit)
    del opened[:]
    started = time.monotonic()
    job = run_import(dicomdir, tmp_path / "out")
    message = refused(job, tmp_path / "out", "DICOMDIR", "refusing to read")
    assert ("not a regular file" if how == "fifo" else "only files in its own folder") in message
    assert time.monotonic() - started < 5            # a fifo opened would block for ever
    assert any(p.startswith(os.path.realpath(dicomdir.parent)) for p in opened)     # the recorder works
    assert outside(opened, dicomdir.parent) == [], outside(opened, dicomdir.parent)
    assert os.path.realpath(secret) not in opened
    with pytest.raises(ScanImportError, match="refusing to read"):     # the Series menu too
        dicom.list_series(str(dicomdir))


def test_dicomdir_outside_reference_allowed_by_the_option(tmp_path):
    secret = _secret(tmp_path)
    dicomdir = write_dicomdir(tmp_path, lambda records, media: setattr(records[2], "ReferencedFileID", secret))
    job = run_import(dicomdir, tmp_path / "out", ReadOptions(allow_external_files=True))
    # the secret slice is another series: the DICOMDIR's own series is read, the other one named
    imported(job, tmp_path / "out", "2 series found")
    infos = dicom.list_series(str(dicomdir), options=ReadOptions(allow_external_files=True))
    assert sorted(i.slice_count for i in infos) == [1, SLICES - 1]


def test_dicomdir_with_a_corrupt_file_id_names_no_content(tmp_path):
    dicomdir = write_dicomdir(tmp_path, lambda records, media: setattr(
        records[1], "ReferencedFileID", ["IM\x01" + PATIENT_ID]))
    refused(run_import(dicomdir, tmp_path / "out"), tmp_path / "out", "DICOMDIR", "ReferencedFileID",
            "not a file name")


@pytest.mark.parametrize("name", ["scan.dcm", "DICOMDIR", "scan.nii"])
def test_fifo_given_as_the_scan_is_refused_without_blocking(tmp_path, opened, name):
    os.makedirs(tmp_path / "scan")
    os.mkfifo(tmp_path / "scan" / name)
    refused(run_import(tmp_path / "scan" / name, tmp_path / "out"), tmp_path / "out", name, "not a regular file")


# ---------------------------------------------------------------------------
# DICOM: a folder's symlinks out of it (the rule of TIFF folders and DICOMDIR records)

def _linked_folder(tmp_path, how):
    """scan/ (a series of SLICES files) with links out of it: 'slice' a valid slice of another
    series, 'series' every file of another series, 'text' a file that is no DICOM at all."""
    scan = tmp_path / "scan"
    write_series(str(scan))
    targets = []
    if how == "slice":
        targets = [_secret(tmp_path)]
    elif how == "series":
        targets = write_series(str(tmp_path / "other"), slices=4)
    else:
        (tmp_path / "secret").mkdir()
        target = tmp_path / "secret" / "notes.txt"
        target.write_text(f"{PATIENT_NAME} {PATIENT_ID}\n" * 20)
        targets = [str(target)]
    for n, target in enumerate(targets):
        os.symlink(target, scan / f"LINK{n}")
    return scan, [os.path.realpath(t) for t in targets]


@pytest.mark.parametrize("how", ["slice", "series", "text"])
def test_dicom_folder_symlink_out_of_it_is_refused_unopened(tmp_path, opened, how):
    """A DICOM folder (walked, or one file of it chosen) with a symlink out of it is refused, as a
    TIFF folder is, before any file outside is opened: not by detection, the import, the Series
    menu nor a --series import of the linked series."""
    scan, targets = _linked_folder(tmp_path, how)
    other_uid = pydicom.dcmread(targets[0]).SeriesInstanceUID if how == "series" else ""
    del opened[:]
    for source, options in ((scan, None), (scan / "IM0002", None), (scan, ReadOptions(series_uid=other_uid))):
        message = refused(run_import(source, tmp_path / "out", options), tmp_path / "out",
                          "scan: refusing to read 'LINK0'", "a scan folder may hold only files in it",
                          "--allow-external-files")
        assert len(message) < 300, message
    with pytest.raises(ScanImportError, match="scan: refusing to read 'LINK0'"):     # --list-series
        dicom.list_series(str(scan))
    assert any(p.startswith(os.path.realpath(scan)) for p in opened)        # the recorder works
    assert outside(opened, scan) == [] and not set(targets) & set(opened), outside(opened, scan)


def test_dicom_folder_symlink_out_of_it_read_with_the_option(tmp_path):
    """Allow External Files lifts the rule: the linked series is listed and imported by its UID."""
    scan, targets = _linked_folder(tmp_path, "series")
    options = ReadOptions(allow_external_files=True)
    assert sorted(i.slice_count for i in dicom.list_series(str(scan), options=options)) == [4, SLICES]
    options.series_uid = pydicom.dcmread(targets[0]).SeriesInstanceUID
    job = run_import(scan, tmp_path / "out", options)
    imported(job, tmp_path / "out", "2 series found", "read 'hostile' (4 image(s))")
    assert job.result.shape == (COLS, ROWS, 4)


def test_dicom_folder_links_inside_it_are_read_once(tmp_path, opened):
    """A symlink to a file of the same folder is no escape: the slice is read once, nothing warned;
    a symlinked folder is not walked (and said so), even one that points out of the scan."""
    scan = tmp_path / "scan"
    write_series(str(scan / "series"))
    os.symlink(scan / "series" / "IM0003", scan / "series" / "ALIAS")
    other = write_series(str(tmp_path / "other"))
    os.symlink(os.path.dirname(other[0]), scan / "elsewhere")
    del opened[:]
    job = run_import(scan, tmp_path / "out")
    imported(job, tmp_path / "out", "1 symbolic link(s) to folders were not followed")
    assert job.result.shape == (COLS, ROWS, SLICES)
    assert not any("duplicate" in w or "series found" in w for w in job.result.warnings), job.result.warnings
    elsewhere = os.path.realpath(tmp_path / "other")
    assert any(p.startswith(os.path.realpath(scan)) for p in opened)        # the recorder works
    assert not [p for p in opened if p.startswith(elsewhere)]


# ---------------------------------------------------------------------------
# DICOM: a time point the series does not hold, a DICOMDIR that is none

def test_dicom_time_point_of_a_single_volume_series_is_refused(tmp_path):
    """--time 5 on a series of one image per position is refused, as MetaImage and TIFF refuse
    it (it was ignored); 0 imports; a series without positions is one volume too."""
    write_series(str(tmp_path / "scan"))
    message = refused(run_import(tmp_path / "scan", tmp_path / "out", ReadOptions(time_index=5)),
                      tmp_path / "out", "time point 5 does not exist", "holds 1 volume", "choose 0")
    assert message.startswith("series 'hostile' (IM0000 and 5 other file(s)): time point 5"), message
    job = run_import(tmp_path / "scan", tmp_path / "out", ReadOptions(time_index=0))
    assert job.error == "" and job.result.shape == (COLS, ROWS, SLICES), job.error

    def no_geometry(k, ds):
        del ds.ImagePositionPatient
        del ds.ImageOrientationPatient
    write_series(str(tmp_path / "flat"), no_geometry)
    refused(run_import(tmp_path / "flat", tmp_path / "out2", ReadOptions(time_index=1)), tmp_path / "out2",
            "time point 1 does not exist", "holds 1 volume")


@pytest.mark.parametrize("content", ["garbage", "slice"])
def test_garbage_dicomdir_is_named_as_such(tmp_path, content):
    """A DICOMDIR of random bytes, or a DICOM slice named DICOMDIR: "not a DICOMDIR", never
    pydicom's AttributeError."""
    (tmp_path / "scan").mkdir()
    path = tmp_path / "scan" / "DICOMDIR"
    if content == "garbage":
        path.write_bytes(np.random.default_rng(3).integers(0, 256, 3000, dtype=np.uint8).tobytes())
        what = "not a DICOM file"
    else:
        shutil.move(write_series(str(tmp_path / "src"), slices=1)[0], path)
        what = "a DICOM file without directory records"
    message = refused(run_import(path, tmp_path / "out"), tmp_path / "out", f"DICOMDIR: not a DICOMDIR ({what}",
                      "import the folder of the scan instead")
    assert "Error" not in message and "attribute" not in message, message
    with pytest.raises(ScanImportError, match="not a DICOMDIR"):
        dicom.list_series(str(path))


# ---------------------------------------------------------------------------
# DICOM: sizes from the header

def test_huge_rows_and_columns_refused_from_the_header(tmp_path):
    def huge(k, ds):
        if k == 2:
            ds.Rows = ds.Columns = 65535
    write_series(str(tmp_path / "scan"), huge)
    started = time.monotonic()
    message = refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out",
                      "IM0002", "Rows 65535", "Columns 65535", "inconsistent with the file size")
    assert "straight line" not in message
    with pytest.raises(ScanImportError, match="inconsistent with the file size"):
        dicom.list_series(str(tmp_path / "scan"))
    assert time.monotonic() - started < 5


def test_absurd_number_of_frames_refused_without_allocating(tmp_path, monkeypatch):
    def frames(k, ds):
        ds.NumberOfFrames = 2 ** 31 - 1
    path = write_series(str(tmp_path / "scan"), frames, slices=1)[0]
    made = []
    real = dicom._Image.__init__
    monkeypatch.setattr(dicom._Image, "__init__", lambda self, *a: made.append(1) or real(self, *a))
    started = time.monotonic()
    refused(run_import(path, tmp_path / "out"), tmp_path / "out", "NumberOfFrames 2147483647",
            "inconsistent with the file size")
    with pytest.raises(ScanImportError, match="NumberOfFrames 2147483647"):
        dicom.list_series(path)
    assert time.monotonic() - started < 5 and made == []


def test_scan_larger_than_memory_refused_with_the_figure(tmp_path, monkeypatch):
    write_series(str(tmp_path / "scan"))
    monkeypatch.setattr(references, "available_memory", lambda: 4096)
    message = refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out",
                      f"{COLS} x {ROWS} x {SLICES} volume needs about", "of memory")
    assert "needs about 6.33 kiB of memory to import, only 4 kiB is available" in message   # 2.25 x float32


def test_truncated_pixel_data(tmp_path):
    paths = write_series(str(tmp_path / "scan"))
    with open(paths[3], "r+b") as f:
        f.truncate(os.path.getsize(paths[3]) - 100)
    refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "IM0003", "truncated",
            "inconsistent with the file size")


def test_bits_allocated_larger_than_the_data(tmp_path):
    write_series(str(tmp_path / "scan"), lambda k, ds: setattr(ds, "BitsAllocated", 32))
    refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "at 32 bits",
            "inconsistent with the file size")


def test_bits_allocated_smaller_than_the_data(tmp_path):
    """8 bits allocated over 16-bit pixels: the file is long enough, but its pixel data
    element holds twice what the header describes; half of it must not be read as all."""
    write_series(str(tmp_path / "scan"), lambda k, ds: setattr(ds, "BitsAllocated", 8))
    refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "pixel data holds 240 bytes",
            "at 8 bits (BitsAllocated) make 120", "the header is wrong")


# ---------------------------------------------------------------------------
# DICOM: geometry and values

def test_sheared_orientation_refused_with_the_numbers(tmp_path):
    c = np.cos(np.radians(45.0))
    write_series(str(tmp_path / "scan"),
                 lambda k, ds: setattr(ds, "ImageOrientationPatient", [1.0, 0.0, 0.0, c, c, 0.0]))
    refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "IM0000",
            "ImageOrientationPatient", "not orthonormal", "45 degrees apart")


def test_orientation_not_unit_length_refused(tmp_path):
    write_series(str(tmp_path / "scan"),
                 lambda k, ds: setattr(ds, "ImageOrientationPatient", [2.0, 0.0, 0.0, 0.0, 1.0, 0.0]))
    refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "not orthonormal", "2 and 1 long")


@pytest.mark.parametrize("spacing", [[0.0, 0.9], [-0.7, 0.9], ["nan", 0.9]])
def test_wrong_pixel_spacing_is_named(tmp_path, spacing):
    write_series(str(tmp_path / "scan"), lambda k, ds: setattr(ds, "PixelSpacing", spacing))
    message = refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "PixelSpacing",
                      "IM000")
    assert "straight line" not in message and "1 mm pixels assumed" not in message


@pytest.mark.parametrize("tag, value", [("ImagePositionPatient", [0.0, "inf", 5.0]),
                                        ("RescaleSlope", "nan"), ("ImageOrientationPatient", [1, 0, 0, 0, 1])])
def test_non_finite_or_short_geometry_and_rescale_named(tmp_path, tag, value):
    write_series(str(tmp_path / "scan"), lambda k, ds: setattr(ds, tag, value) if k == 4 else None)
    refused(run_import(tmp_path / "scan", tmp_path / "out"), tmp_path / "out", "IM0004", tag, "finite")


# ---------------------------------------------------------------------------
# DICOM: corrupted headers, library warnings

def _flip(path, old, new):
    data = open(path, "rb").read()
    assert data.count(old) == 1
    open(path, "wb").write(data.replace(old, new))


@pytest.mark.parametrize("flipped", ["all", "one"])
def test_description_length_flipped_swallows_patient_fields(tmp_path, flipped):
    """A bit flipped in SeriesDescription's length makes its value run over PatientName,
    PatientID and Rows: the swallowed text reaches no message, and a slice lost that way
    is said, not silently dropped."""
    paths = write_series(str(tmp_path / "scan"))
    for path in paths if flipped == "all" else paths[-1:]:     # (0008,103E) LO, length 8 -> 8 + 64
        _flip(path, b"\x08\x00\x3e\x10LO\x08\x00", b"\x08\x00\x3e\x10LO\x48\x00")
    job = run_import(tmp_path / "scan", tmp_path / "out")
    if flipped == "all":
        refused(job, tmp_path / "out", "no DICOM images found", "6 DICOM file(s) without pixel data")
    else:
        imported(job, tmp_path / "out", "1 DICOM file(s) without an image were skipped")
        assert job.result.shape == (COLS, ROWS, SLICES - 1)


def flip_bits(path, rng, count, lo, hi):
    """Flip one random bit at each of `count` random bytes of the file in [lo, hi)."""
    data = bytearray(open(path, "rb").read())
    for pos in rng.integers(lo, hi, size=count):
        data[pos] ^= 1 << int(rng.integers(8))
    open(path, "wb").write(data)


def refused_or_clean(source, out):
    """Import source: either outcome is fine; a leak, a reader bug or a second line is not."""
    job = run_import(source, out)
    if job.error:
        refused(job, out)
    else:
        for w in job.result.warnings:
            clean(w)


def flip_dicom_headers(folders, rng):
    """A series in each folder, 6 bits flipped in each file's header (after the preamble, before the
    pixels), each imported and judged."""
    for n, folder in enumerate(folders):
        for path in write_series(str(folder)):
            flip_bits(path, rng, 6, 132, os.path.getsize(path) - ROWS * COLS * 2)
        refused_or_clean(folder, folder.parent / f"out{n}")


def test_random_header_bit_flips_never_leak(tmp_path):
    """Bit flips anywhere in the header of every file: refused or imported, whichever
    it is, with one-line messages and no patient data."""
    flip_dicom_headers([tmp_path / f"scan{trial}" for trial in range(8)], np.random.default_rng(11))


@pytest.mark.parametrize("seed", range(40))
def test_more_header_bit_flips_never_leak(tmp_path, seed):
    """As above over more files (seeds 37 and 38 once made a series of a header that failed half-way,
    which then had no image and broke the series' ordering: "import failed: ValueError: max() arg is an
    empty sequence"; and a repr holding both quotes leaked bytes into a message)."""
    flip_dicom_headers([tmp_path / f"s{seed}_{trial}" for trial in range(4)], np.random.default_rng(100 + seed))


def test_pydicom_warnings_become_the_scans_own(tmp_path, capfd):
    long = "X" * 60 + PATIENT_NAME        # over LO's 64: pydicom warns, the reader shows no part of it
    write_series(str(tmp_path / "scan"), lambda k, ds: setattr(ds, "SeriesDescription", long))
    job = run_import(tmp_path / "scan", tmp_path / "out")
    lines = imported(job, tmp_path / "out", "exceeds the maximum length")
    assert lines == ["IM0000: The value length (82) exceeds the maximum length of 64 allowed for VR LO."]
    assert job.result.description == "CT series 3"
    assert "exceeds" not in capfd.readouterr().err


def test_numpy_warnings_of_every_slice_are_one_line(tmp_path, capfd):
    """A rescale that overflows float32 in every slice: numpy's warning, once, with the
    number of files that gave it; the infinite voxels are repaired with a warning."""
    write_series(str(tmp_path / "scan"), lambda k, ds: setattr(ds, "RescaleSlope", 3e35))
    job = run_import(tmp_path / "scan", tmp_path / "out")
    lines = imported(job, tmp_path / "out", "overflow")
    assert lines == [f"IM0000 and {SLICES - 1} other file(s): overflow encountered in multiply"]
    imported(job, tmp_path / "out", "voxels were NaN or infinite")
    assert "overflow" not in capfd.readouterr().err


def test_cancel_during_the_header_pass(tmp_path):
    write_series(str(tmp_path / "scan"))
    seen = []
    job = importing.ImportJob(helpers.openvdb(), str(tmp_path / "scan"), str(tmp_path / "scan.vdb"),
                              on_progress=lambda f: seen.append(f) or (job.cancel() if len(seen) == 2 else None))
    job.run_and_record()
    assert job.cancelled and job.result is None and not os.path.exists(tmp_path / "scan.vdb")
    assert max(seen) < 0.5 * importing.READ_SHARE        # stopped among the headers, not after


# ---------------------------------------------------------------------------
# NIfTI

NIFTI_REFUSED = [
    ("vox_offset 0", dict(vox_offset=0), ["vox_offset 0", "header bytes would be read as voxels"]),
    ("vox_offset inside the header", dict(vox_offset=100), ["vox offset 100"]),
    ("NaN sform", dict(srow_x=[np.nan, 0, 0, 0]), ["sform", "nan", "not finite"]),
    ("zero sform column", dict(srow_x=[0, 0, 0, 0], srow_y=[0, 0, 0, 0]), ["sform", "voxel sizes [0, 0, 2]"]),
    ("1e38 sform", dict(srow_x=[1e38, 0, 0, 0]), ["voxel sizes [1e+38"]),
    ("NaN quaternion", dict(sform_code=0, quatern_b=np.nan), ["qform", "not finite"]),
    ("zero pixdim (qform)", dict(sform_code=0, pixdim=[1, 0.8, 0, 2, 1, 1, 1, 1]), ["pixdim[1:4] [0.8, 0, 2]"]),
    ("inf pixdim, no orientation", dict(sform_code=0, qform_code=0, pixdim=[1, np.inf, 0.9, 2, 1, 1, 1, 1]),
     ["pixdim[1:4] [inf"]),
    ("negative dim", dict(dim=[3, 6, -5, 4, 1, 1, 1, 1]), ["dim", "not a valid image size"]),
    ("dims beyond the data", dict(dim=[3, 600, 500, 400, 1, 1, 1, 1]), ["truncated", "needs", "the file has"]),
    ("unknown datatype", dict(datatype=1234), ["data code 1234"]),
    ("datatype larger than the data", dict(datatype=64, bitpix=64), ["truncated", "float64", "needs 1312 bytes"]),
    ("two non-spatial axes", dict(dim=[5, 6, 5, 2, 2, 2, 1, 1]), ["more than one non-spatial axis"]),
]


@pytest.mark.parametrize("case, fields, words", NIFTI_REFUSED, ids=[c[0] for c in NIFTI_REFUSED])
def test_nifti_header_refused(tmp_path, case, fields, words):
    path = patch_nifti(_nifti(tmp_path), **fields)
    refused(run_import(path, tmp_path / "out"), tmp_path / "out", "a.nii", *words)


def _nifti(tmp_path, name="a.nii", **kwargs):
    os.makedirs(tmp_path / "scan", exist_ok=True)
    return write_nifti(tmp_path / "scan" / name, **kwargs)


def test_nifti_datatype_smaller_than_the_data_warned(tmp_path):
    path = patch_nifti(_nifti(tmp_path), datatype=2, bitpix=8)     # uint8 over int16 voxels
    imported(run_import(path, tmp_path / "out"), tmp_path / "out", "a.nii: 120 bytes follow the voxel data",
             "uint8", "check its dim and datatype")


def test_nifti_truncated_voxels(tmp_path):
    path = _nifti(tmp_path)
    data = open(path, "rb").read()
    open(path, "wb").write(data[:-30])
    refused(run_import(path, tmp_path / "out"), tmp_path / "out", "a.nii", "truncated", "the file has")


def test_nifti_gz_truncated_voxels(tmp_path):
    rng = np.random.default_rng(2)
    path = _nifti(tmp_path, "a.nii.gz", values=rng.integers(0, 30000, size=(40, 40, 30)))
    data = open(path, "rb").read()
    open(path, "wb").write(data[:len(data) * 2 // 3])
    refused(run_import(path, tmp_path / "out"), tmp_path / "out", "a.nii.gz", "truncated or corrupt")


def test_nifti_gz_huge_dims_refused_by_memory_in_milliseconds(tmp_path):
    import gzip
    path = _nifti(tmp_path)
    patch_nifti(path, dim=[3, 30000, 30000, 30000, 1, 1, 1, 1])
    gz = tmp_path / "scan" / "b.nii.gz"
    gz.write_bytes(gzip.compress(open(path, "rb").read()))
    started = time.monotonic()
    refused(run_import(gz, tmp_path / "out"), tmp_path / "out", "b.nii.gz", "30000 x 30000 x 30000 volume needs")
    assert time.monotonic() - started < 5


def test_nifti_larger_than_memory(tmp_path, monkeypatch):
    path = _nifti(tmp_path)
    monkeypatch.setattr(references, "available_memory", lambda: 1000)
    refused(run_import(path, tmp_path / "out"), tmp_path / "out", "a.nii", "6 x 5 x 4 volume needs about")


LIMITED_READS = """
import importlib.util, os, resource, sys
root, path, which, spares = sys.argv[1], sys.argv[2], sys.argv[3], [int(n) for n in sys.argv[4:]]
spec = importlib.util.spec_from_file_location("mida_paint", os.path.join(root, "__init__.py"),
                                              submodule_search_locations=[root])
sys.modules["mida_paint"] = module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
from mida_paint.volume.importers import ScanImportError, detect, nifti, references
import nibabel, nibabel.openers, numpy
limit, used = {"as": (resource.RLIMIT_AS, "VmSize"), "data": (resource.RLIMIT_DATA, "VmData")}[which]
hard = resource.getrlimit(limit)[1]
for spare in spares:        # the soft limit may rise again up to the hard one
    resource.setrlimit(limit, (references._proc_fields("/proc/self/status")[used] + spare, hard))
    try:
        scan = detect.read_scan(path)
        print("imported", scan.shape, float(scan.values.max()))
        del scan
    except ScanImportError as error:
        print("refused:", error)
"""


@pytest.mark.parametrize("which", ["as", "data"])
def test_nifti_gz_under_a_process_memory_limit(tmp_path, which):
    """Under ulimit -v (RLIMIT_AS) or -d (RLIMIT_DATA) the memory check counts what the limit
    leaves, not the machine's free memory: a scan that does not fit is refused with the figure
    before anything is allocated (it used to pass, then fail in the allocation or abort);
    a limit too tight for the libraries' own buffers is refused at the start (OpenBLAS would
    hang); a scan that fits imports. In a process of its own, which sets the limit on itself."""
    import gzip
    import subprocess
    values = np.random.default_rng(4).integers(0, 3000, (96, 96, 96)).astype(np.int16)
    path = write_nifti(tmp_path / "big.nii", values)
    gz = tmp_path / "big.nii.gz"
    gz.write_bytes(gzip.compress(path.read_bytes()))
    mib = 1 << 20
    need = 96 ** 3 * 4 * references.IMPORT_PEAK_FACTOR          # 7.59 MiB
    spares = (16 * mib, references.LIBRARY_HEADROOM + 4 * mib, references.LIBRARY_HEADROOM + 200 * mib)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    run = subprocess.run([sys.executable, "-c", LIMITED_READS, root, str(gz), which, *map(str, spares)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stderr == "", run.stderr[-2000:]
    tight, short, enough = run.stdout.splitlines()
    assert tight.startswith("refused: big.nii.gz: only ") and "an import needs 64 MiB besides the scan" in tight, tight
    assert "under this process's memory limit (ulimit -v or -d)" in tight
    assert short.startswith(f"refused: big.nii.gz: a 96 x 96 x 96 volume needs about {need / mib:.3g} MiB of "
                            "memory to import, only "), short
    assert short.endswith("is available under this process's memory limit (ulimit -v or -d)"), short
    assert enough == f"imported (96, 96, 96) {float(values.max())}", enough


@pytest.mark.parametrize("dtype, word", [(np.complex64, "complex"), (None, "colour")])
def test_nifti_voxel_types_refused(tmp_path, dtype, word):
    if dtype is None:       # RGB: nibabel's structured type
        values = np.zeros((6, 5, 4), dtype=[("R", "u1"), ("G", "u1"), ("B", "u1")])
        os.makedirs(tmp_path / "scan")
        img = nib.Nifti1Image(values, np.eye(4))
        img.header["descrip"] = DESCRIP.encode()
        path = tmp_path / "scan" / "a.nii"
        nib.save(img, str(path))
    else:
        path = _nifti(tmp_path, dtype=dtype)
    refused(run_import(path, tmp_path / "out"), tmp_path / "out", "a.nii", word)


def test_nifti_negative_pixdim_reported(tmp_path):
    path = patch_nifti(_nifti(tmp_path, qform_only=True), pixdim=[1, 0.8, -0.9, 2, 1, 1, 1, 1])
    job = run_import(path, tmp_path / "out")
    imported(job, tmp_path / "out", "a.nii: pixdim[1:4] [0.8, -0.9, 2]", "negative", "absolute value")
    assert np.allclose(job.result.spacing, (0.8, 0.9, 2.0))


def test_nifti_library_log_becomes_a_prefixed_warning(tmp_path, capfd):
    """With an sform the zero pixdim is unused; nibabel's log line about it is the scan's own."""
    path = patch_nifti(_nifti(tmp_path), pixdim=[1, 0, 0.9, 2, 1, 1, 1, 1])
    job = run_import(path, tmp_path / "out")
    lines = imported(job, tmp_path / "out", "pixdim[1,2,3] should be non-zero")
    assert lines == ["a.nii: pixdim[1,2,3] should be non-zero; setting 0 dims to 1"]
    assert "pixdim" not in capfd.readouterr().err


def test_nifti_nan_voxels_warned(tmp_path):
    values = np.arange(6 * 5 * 4, dtype=np.float32).reshape(6, 5, 4)
    values[1, 2, 3] = np.nan
    job = run_import(_nifti(tmp_path, values=values, dtype=np.float32), tmp_path / "out")
    imported(job, tmp_path / "out", "1 voxels were NaN or infinite")


def test_nifti_infinite_slope_warned(tmp_path):
    path = patch_nifti(_nifti(tmp_path), scl_slope=np.inf)
    imported(run_import(path, tmp_path / "out"), tmp_path / "out", "scl_slope", "infinite", "unscaled")


def test_nifti_header_bit_flips_never_leak(tmp_path):
    rng = np.random.default_rng(5)
    for trial in range(12):
        path = _nifti(tmp_path, f"f{trial}.nii")
        flip_bits(path, rng, 4, 0, 348)
        refused_or_clean(path, tmp_path / f"out{trial}")
