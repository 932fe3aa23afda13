"""DICOM reader (volume/importers/dicom.py): bpy-free, data written with pydicom itself."""

import os
import shutil

import numpy as np
import pytest

pydicom = pytest.importorskip("pydicom")
from pydicom.data import get_testdata_file  # noqa: E402
from pydicom.dataset import Dataset  # noqa: E402
from pydicom.sequence import Sequence  # noqa: E402
from pydicom.uid import (DeflatedExplicitVRLittleEndian, EnhancedCTImageStorage,  # noqa: E402
                         RLELossless, generate_uid)

from mida_paint.volume.importers import ImportCancelled, ReadOptions, ScanImportError, dicom  # noqa: E402
from scan_files import dicom_dataset as base_dataset  # noqa: E402

SHAPE = (32, 24, 20)                 # (columns, rows, slices) = (i, j, k)
PIXEL_SPACING = (0.7, 0.9)           # DICOM order: (between rows = along j, between columns = along i)
SLICE_SPACING = 1.25
SLOPE, INTERCEPT = 2.0, -1024.0
MARKS = {(3, 5, 2): 3000, (30, 1, 17): 2500, (10, 20, 9): 2000}   # (i, j, k) -> stored value


def rotation(a=0.35, b=-0.5, c=0.2):
    """An oblique orthonormal frame (columns: row direction, column direction, normal)."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rx = np.array([[1, 0, 0], [0, cc, -sc], [0, sc, cc]])
    return rz @ ry @ rx


def stored_volume(shape=SHAPE, seed=0):
    """int16 stored values [i, j, k]: noise plus the marked voxels (the only ones above 1500)."""
    rng = np.random.default_rng(seed)
    vol = rng.integers(0, 1000, size=shape).astype(np.int16)
    for ijk, value in MARKS.items():
        if all(a < n for a, n in zip(ijk, shape)):
            vol[ijk] = value
    return vol


def write_series(folder, vol=None, frame=None, origin=(-12.0, 30.0, 100.0), pixel_spacing=PIXEL_SPACING,
                 spacing=SLICE_SPACING, slope=SLOPE, intercept=INTERCEPT, series_uid=None,
                 description="Oblique CT", drop=(), seed=1, tweak=None, compress=None, deflate=False,
                 positions=None):
    """Write vol [i, j, k] as one file per slice: shuffled file names and InstanceNumbers.

    Returns {k: (path, ImagePositionPatient)} of the written slices."""
    vol = stored_volume() if vol is None else vol
    frame = rotation() if frame is None else frame
    series_uid = series_uid or generate_uid()
    os.makedirs(folder, exist_ok=True)
    ni, nj, nk = vol.shape
    rng = np.random.default_rng(seed)
    names = rng.permutation(nk)
    numbers = rng.permutation(nk) + 1
    written = {}
    for k in range(nk):
        if k in drop:
            continue
        ds = base_dataset(nj, ni, series_uid)
        ds.SeriesDescription = description
        ds.SOPInstanceUID = generate_uid()
        ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        ds.InstanceNumber = int(numbers[k])
        ipp = np.asarray(origin) + (k * spacing * frame[:, 2] if positions is None else positions[k])
        ds.ImagePositionPatient = [f"{x:.6f}" for x in ipp]
        ds.ImageOrientationPatient = [f"{x:.8f}" for x in np.concatenate([frame[:, 0], frame[:, 1]])]
        ds.PixelSpacing = list(pixel_spacing)
        ds.SliceThickness = 5.0            # deliberately not the spacing
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
        pixels = np.ascontiguousarray(vol[:, :, k].T)
        ds.PixelData = pixels.tobytes()
        if tweak:
            tweak(k, ds)
        if compress:
            ds.compress(compress, pixels)
            ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        if deflate:
            ds.file_meta.TransferSyntaxUID = DeflatedExplicitVRLittleEndian
        path = os.path.join(folder, f"img{names[k]:04d}")
        ds.save_as(path, enforce_file_format=True)
        written[k] = (path, ipp)
    return written


def patient_of(path, i, j):
    """Patient position of pixel (column i, row j) of a file, from its own tags (DICOM PS3.3 C.7.6.2.1.1)."""
    ds = pydicom.dcmread(path)
    ipp = np.array([float(x) for x in ds.ImagePositionPatient])
    iop = np.array([float(x) for x in ds.ImageOrientationPatient])
    dr, dc = float(ds.PixelSpacing[0]), float(ds.PixelSpacing[1])
    return ipp + iop[:3] * dc * i + iop[3:] * dr * j


def patient_from_scan(scan, ijk):
    return (scan.index_to_patient @ np.array([*ijk, 1.0]))[:3]


def check_marks(scan, written, slope=SLOPE, intercept=INTERCEPT):
    """Each marked voxel: the right value, and the scan puts it where the DICOM tags say it is."""
    for (i, j, k), stored in MARKS.items():
        expected = stored * slope + intercept
        found = np.argwhere(scan.values == np.float32(expected))
        assert len(found) == 1, (expected, found)
        fi, fj, fk = found[0]
        assert np.allclose(patient_from_scan(scan, found[0]), patient_of(written[k][0], i, j), atol=1e-3)
        assert (fi, fj) == (i, j)


@pytest.fixture(scope="module")
def ct_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ct")
    written = write_series(str(folder / "series"))
    return folder, written


# ---------------------------------------------------------------------------
# the good cases

def test_oblique_ct_series(ct_folder):
    folder, written = ct_folder
    calls = []
    scan = dicom.read(str(folder), ReadOptions(), lambda done, total: calls.append((done, total)))
    assert scan.values.dtype == np.float32 and scan.shape == SHAPE
    assert np.allclose(scan.spacing, (PIXEL_SPACING[1], PIXEL_SPACING[0], SLICE_SPACING), atol=1e-5)
    assert scan.modality == "CT" and scan.units == "HU"
    assert scan.description == "Oblique CT" and scan.source == str(folder)
    assert scan.warnings == []
    assert np.array_equal(scan.values, stored_volume().astype(np.float32) * SLOPE + INTERCEPT)
    check_marks(scan, written)
    # axes: the row direction, the column direction, the normal (right-handed)
    frame = rotation()
    m = scan.index_to_patient[:3, :3] / np.array(scan.spacing)
    assert np.allclose(m, frame, atol=1e-6)
    assert np.allclose(scan.index_to_patient[:3, 3], written[0][1], atol=1e-4)
    # progress: monotone, per file and per slice, ends complete
    dones = [d for d, _ in calls]
    assert dones == sorted(dones) and calls[-1][0] == calls[-1][1] and len(calls) >= 2 * SHAPE[2]


def test_file_in_folder_and_reversed_normal(tmp_path):
    # IOP whose normal points against the file order: sorting is by position, not by name or number
    frame = rotation(1.1, 0.2, -0.4) @ np.diag([1.0, -1.0, -1.0])
    written = write_series(str(tmp_path), frame=frame)
    scan = dicom.read(written[5][0])
    assert scan.shape == SHAPE
    check_marks(scan, written)
    assert np.linalg.det(scan.index_to_patient[:3, :3]) > 0


def test_progress_cancel(ct_folder):
    def cancel(done, total):
        if done > 25:
            raise ImportCancelled()
    with pytest.raises(ImportCancelled):
        dicom.read(str(ct_folder[0]), ReadOptions(), cancel)


def test_slice_major_volume_and_per_slice_rescale(tmp_path):
    """The [i, j, k] values are a view of a slice-major buffer (each slice one contiguous
    write), with one rescale for all slices and with a rescale per slice; a cancel near
    the end propagates."""
    written = write_series(str(tmp_path / "same"))
    scan = dicom.read(str(tmp_path / "same"))
    assert scan.values.transpose(2, 1, 0).flags.c_contiguous        # (k, j, i) in memory
    assert np.array_equal(scan.values, stored_volume().astype(np.float32) * SLOPE + INTERCEPT)
    check_marks(scan, written)
    slopes = {k: 1.0 + 0.25 * (k % 4) for k in range(SHAPE[2])}
    write_series(str(tmp_path / "varying"), tweak=lambda k, ds: setattr(ds, "RescaleSlope", slopes[k]))
    scan = dicom.read(str(tmp_path / "varying"))
    expected = stored_volume().astype(np.float32) * np.array([slopes[k] for k in range(SHAPE[2])],
                                                             dtype=np.float32) + np.float32(INTERCEPT)
    assert np.array_equal(scan.values, expected)

    def cancel(done, total):
        if done > total - 5:
            raise ImportCancelled()
    with pytest.raises(ImportCancelled):
        dicom.read(str(tmp_path / "same"), ReadOptions(), cancel)


@pytest.mark.parametrize("signed, syntax", [(1, "explicit"), (0, "explicit"), (1, "implicit")])
def test_plain_pixels_match_pydicom_with_unused_high_bits(tmp_path, signed, syntax):
    """Uncompressed slices are read without pydicom's decoder: the values are the ones
    pydicom's pixel_array gives, also with 12 of 16 bits stored and junk in the unused bits."""
    from pydicom.uid import ImplicitVRLittleEndian
    vol = np.clip(stored_volume(shape=(12, 10, 4)) - (500 if signed else 0), -2048 if signed else 0,
                  2047 if signed else 4095).astype(np.int16)          # what 12 bits hold
    junk = np.random.default_rng(3).integers(0, 16, size=vol.shape).astype(np.uint16) << 12

    def tweak(k, ds):
        ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 12, 11, signed
        raw = np.ascontiguousarray(vol[:, :, k].T).view(np.uint16) & 0x0FFF | junk[:, :, k].T
        ds.PixelData = raw.astype("<u2").tobytes()
        if syntax == "implicit":
            ds.file_meta.TransferSyntaxUID = ImplicitVRLittleEndian
    written = write_series(str(tmp_path), vol=vol, tweak=tweak, slope=1.0, intercept=0.0)
    scan = dicom.read(str(tmp_path))
    for k, (path, _) in written.items():
        expected = pydicom.dcmread(path).pixel_array.astype(np.float32).T
        np.testing.assert_array_equal(scan.values[:, :, k], expected)
    np.testing.assert_array_equal(scan.values, vol.astype(np.float32))


def test_files_without_preamble(tmp_path):
    """Old files with no 128-byte preamble or file meta (implicit VR) are found and read."""
    vol = stored_volume()
    written = write_series(str(tmp_path / "src"), vol=vol)
    for k, (path, _) in written.items():
        ds = pydicom.dcmread(path)
        del ds.file_meta
        ds.preamble = None
        ds.save_as(str(tmp_path / f"old{k:03d}"), implicit_vr=True, little_endian=True)
    shutil.rmtree(tmp_path / "src")
    assert not dicom.is_dicom_file(str(tmp_path / "old000"))     # format detection wants the preamble
    scan = dicom.read(str(tmp_path))
    assert np.array_equal(scan.values, vol.astype(np.float32) * SLOPE + INTERCEPT)


def test_is_dicom_file(ct_folder, tmp_path):
    folder, written = ct_folder
    assert dicom.is_dicom_file(written[0][0])
    (tmp_path / "notes.txt").write_text("x" * 200)
    assert not dicom.is_dicom_file(str(tmp_path / "notes.txt"))
    assert not dicom.is_dicom_file(str(folder))


def test_mixed_series_pick_largest_and_by_uid(tmp_path):
    big = write_series(str(tmp_path / "a"), series_uid="1.2.3.100", description="big")
    small_vol = stored_volume((32, 24, 6), seed=3)
    small = write_series(str(tmp_path / "b"), vol=small_vol, series_uid="1.2.3.200", description="small")
    infos = dicom.list_series(str(tmp_path))
    assert [(s.uid, s.slice_count, s.rows, s.columns) for s in infos] == [
        ("1.2.3.100", 20, 24, 32), ("1.2.3.200", 6, 24, 32)]
    assert infos[0].description == "big" and infos[0].modality == "CT"
    scan = dicom.read(str(tmp_path))
    assert scan.shape == SHAPE and scan.description == "big"
    assert any("2 series" in w and "1.2.3.200" in w and "small" in w for w in scan.warnings)
    check_marks(scan, big)
    scan = dicom.read(str(tmp_path), ReadOptions(series_uid="1.2.3.200"))
    assert scan.shape == (32, 24, 6)
    # a file of the small series picks the small series
    scan = dicom.read(small[2][0])
    assert scan.shape == (32, 24, 6)
    with pytest.raises(ScanImportError, match="no series with UID 9.9"):
        dicom.read(str(tmp_path), ReadOptions(series_uid="9.9"))


def test_rle_and_deflated_series(tmp_path, ct_folder):
    reference = dicom.read(str(ct_folder[0]))
    rle = write_series(str(tmp_path / "rle"), compress=RLELossless)
    assert pydicom.dcmread(rle[0][0]).file_meta.TransferSyntaxUID == RLELossless
    scan = dicom.read(str(tmp_path / "rle"))
    assert np.array_equal(scan.values, reference.values)
    check_marks(scan, rle)
    write_series(str(tmp_path / "dfl"), deflate=True)
    scan = dicom.read(str(tmp_path / "dfl"))
    assert np.array_equal(scan.values, reference.values)


def test_enhanced_multiframe(tmp_path):
    vol = stored_volume()
    frame = rotation(-0.3, 0.6, 0.1)
    origin = np.array([5.0, -40.0, 12.0])
    ni, nj, nk = vol.shape
    ds = base_dataset(nj, ni, generate_uid(), sop_class=EnhancedCTImageStorage)
    ds.SOPInstanceUID = generate_uid()
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
    ds.SeriesDescription = "enhanced"
    ds.NumberOfFrames = nk
    measures, orient = Dataset(), Dataset()
    measures.PixelSpacing = list(PIXEL_SPACING)
    measures.SliceThickness = 9.0
    orient.ImageOrientationPatient = [float(x) for x in np.concatenate([frame[:, 0], frame[:, 1]])]
    shared = Dataset()
    shared.PixelMeasuresSequence = Sequence([measures])
    shared.PlaneOrientationSequence = Sequence([orient])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    order = np.random.default_rng(5).permutation(nk)          # frame f holds slice order[f]
    slopes = 1.0 + 0.5 * (order % 3)                           # per-frame rescale
    per, pixels = [], []
    for f, k in enumerate(order):
        item, pos, pvt = Dataset(), Dataset(), Dataset()
        pos.ImagePositionPatient = [float(x) for x in origin + k * SLICE_SPACING * frame[:, 2]]
        pvt.RescaleSlope, pvt.RescaleIntercept, pvt.RescaleType = float(slopes[f]), -1000.0, "HU"
        item.PlanePositionSequence = Sequence([pos])
        item.PixelValueTransformationSequence = Sequence([pvt])
        per.append(item)
        pixels.append(vol[:, :, k].T)
    ds.PerFrameFunctionalGroupsSequence = Sequence(per)
    ds.PixelData = np.ascontiguousarray(np.stack(pixels)).tobytes()
    path = str(tmp_path / "enhanced.dcm")
    ds.save_as(path, enforce_file_format=True)
    assert [s.slice_count for s in dicom.list_series(path)] == [nk]
    scan = dicom.read(path)
    assert scan.shape == SHAPE and scan.units == "HU"
    expected = vol.astype(np.float32) * slopes[np.argsort(order)][None, None, :].astype(np.float32) - 1000.0
    assert np.array_equal(scan.values, expected)
    assert np.allclose(scan.spacing, (PIXEL_SPACING[1], PIXEL_SPACING[0], SLICE_SPACING), atol=1e-5)
    for (i, j, k) in MARKS:
        want = origin + k * SLICE_SPACING * frame[:, 2] + i * PIXEL_SPACING[1] * frame[:, 0] \
            + j * PIXEL_SPACING[0] * frame[:, 1]
        assert np.allclose(patient_from_scan(scan, (i, j, k)), want, atol=1e-4)


def test_dicomdir(tmp_path):
    from pydicom.fileset import FileSet
    src = tmp_path / "src"
    written = write_series(str(src))
    fs = FileSet()
    for path, _ in written.values():
        fs.add(path)
    out = tmp_path / "media"
    fs.write(str(out))
    dicomdir = out / "DICOMDIR"
    assert dicomdir.is_file() and dicom.is_dicom_file(str(dicomdir))
    shutil.rmtree(src)
    infos = dicom.list_series(str(dicomdir))
    assert [s.slice_count for s in infos] == [SHAPE[2]]
    scan = dicom.read(str(dicomdir))
    assert scan.shape == SHAPE
    assert np.array_equal(scan.values, stored_volume().astype(np.float32) * SLOPE + INTERCEPT)


def test_several_volumes_per_position(tmp_path):
    uid = generate_uid()
    a = stored_volume((32, 24, 5), seed=7)
    b = stored_volume((32, 24, 5), seed=8)
    write_series(str(tmp_path / "e1"), vol=a, series_uid=uid, tweak=lambda k, ds: setattr(ds, "EchoNumbers", 1))
    write_series(str(tmp_path / "e2"), vol=b, series_uid=uid, seed=4,
                 tweak=lambda k, ds: setattr(ds, "EchoNumbers", 2))
    scan = dicom.read(str(tmp_path), ReadOptions(time_index=1))
    assert np.array_equal(scan.values, b * np.float32(SLOPE) + np.float32(INTERCEPT))
    assert any("2 images at each slice position" in w for w in scan.warnings)
    with pytest.raises(ScanImportError, match="time point 2 does not exist; the series holds 2 volumes"):
        dicom.read(str(tmp_path), ReadOptions(time_index=2))


def test_gantry_tilt_keeps_shear(tmp_path):
    frame = np.eye(3)
    tilt = np.radians(15)
    positions = {k: k * SLICE_SPACING * np.array([0.0, np.tan(tilt), 1.0]) for k in range(SHAPE[2])}
    written = write_series(str(tmp_path), frame=frame, positions=positions)
    scan = dicom.read(str(tmp_path))
    assert any("15.0 degrees" in w for w in scan.warnings)
    check_marks(scan, written)


def test_rtdose_sample(tmp_path):
    # pydicom's multi-frame RT Dose: frames placed by GridFrameOffsetVector, scaled by DoseGridScaling
    path = str(tmp_path / "rtdose.dcm")
    shutil.copy(get_testdata_file("rtdose.dcm"), path)
    ds = pydicom.dcmread(path)
    scan = dicom.read(path)
    assert scan.shape == (ds.Columns, ds.Rows, ds.NumberOfFrames)
    assert scan.modality == "RTDOSE" and scan.units == ""       # DoseUnits RELATIVE
    assert np.allclose(scan.values, ds.pixel_array.transpose(2, 1, 0) * float(ds.DoseGridScaling), rtol=1e-6)


# ---------------------------------------------------------------------------
# bad input

def test_missing_slices_warn_and_interpolate(tmp_path):
    written = write_series(str(tmp_path), drop=(7, 8))
    scan = dicom.read(str(tmp_path))
    assert scan.shape == SHAPE
    gap = [w for w in scan.warnings if "missing 2 slice(s)" in w]
    assert len(gap) == 1
    z6, z9 = (float(written[k][1] @ rotation()[:, 2]) for k in (6, 9))
    assert f"{z6:.2f}" in gap[0] and f"{z9:.2f}" in gap[0] and "slices 6 and 9" in gap[0]
    full = stored_volume().astype(np.float32) * SLOPE + INTERCEPT
    keep = [k for k in range(SHAPE[2]) if k not in (7, 8)]
    assert np.array_equal(scan.values[:, :, keep], full[:, :, keep])
    for k, t in ((7, 1 / 3), (8, 2 / 3)):
        assert np.allclose(scan.values[:, :, k], (1 - t) * full[:, :, 6] + t * full[:, :, 9], atol=1e-3)
    check_marks(scan, written)      # the geometry stays true across the gap


def test_irregular_positions_fail(tmp_path):
    positions = {k: (k * SLICE_SPACING + (0.5 * SLICE_SPACING if k > 10 else 0.0)) * rotation()[:, 2]
                 for k in range(SHAPE[2])}
    write_series(str(tmp_path), positions=positions)
    with pytest.raises(ScanImportError, match="not on a regular grid"):
        dicom.read(str(tmp_path))


def test_folder_without_dicom(tmp_path):
    (tmp_path / "readme.txt").write_text("not an image")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "data.bin").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ScanImportError, match="no DICOM files found"):
        dicom.read(str(tmp_path))
    with pytest.raises(ScanImportError, match="no DICOM files found"):
        dicom.list_series(str(tmp_path))


def test_folder_without_images(tmp_path):
    shutil.copy(get_testdata_file("rtplan.dcm"), tmp_path / "plan.dcm")
    with pytest.raises(ScanImportError, match=r"no DICOM images found.*without pixel data \(1 RTPLAN\)"):
        dicom.read(str(tmp_path))


def test_missing_path():
    with pytest.raises(ScanImportError, match="not found"):
        dicom.read("/nonexistent/dicom/folder")


def test_truncated_pixel_data(tmp_path):
    written = write_series(str(tmp_path))
    path = written[4][0]
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size - 500)
    with pytest.raises(ScanImportError, match=f"{os.path.basename(path)}: the file is truncated or corrupt"):
        dicom.read(str(tmp_path))


def test_corrupt_header_is_skipped_with_warning(tmp_path):
    written = write_series(str(tmp_path))
    path = written[19][0]
    with open(path, "r+b") as f:        # keep the preamble, destroy the rest
        f.seek(132)
        f.write(b"\xff" * 64)
        f.truncate(300)
    scan = dicom.read(str(tmp_path))
    assert scan.shape == (32, 24, 19)
    assert any("could not be read" in w and os.path.basename(path) in w for w in scan.warnings)


def test_pydicom_truncated_sample(tmp_path):
    shutil.copy(get_testdata_file("MR_truncated.dcm"), tmp_path / "a.dcm")
    ds = pydicom.dcmread(tmp_path / "a.dcm")
    ds.SOPInstanceUID = generate_uid()
    ds.ImagePositionPatient = [float(x) + 5.0 * float(n) for x, n in
                               zip(ds.ImagePositionPatient, np.cross(*np.reshape(
                                   [float(v) for v in ds.ImageOrientationPatient], (2, 3))))]
    ds.save_as(tmp_path / "b.dcm")
    with pytest.raises(ScanImportError, match="truncated or corrupt"):
        dicom.read(str(tmp_path))


@pytest.mark.parametrize("tag, value, message", [
    ("PixelSpacing", [0.7, 0.95], "inconsistent pixel spacing"),
    ("ImageOrientationPatient", [1, 0, 0, 0, 0.8, 0.6], "mixes image orientations"),
])
def test_inconsistent_series(tmp_path, tag, value, message):
    write_series(str(tmp_path), tweak=lambda k, ds: setattr(ds, tag, value) if k == 11 else None)
    with pytest.raises(ScanImportError, match=message):
        dicom.read(str(tmp_path))


def test_inconsistent_size(tmp_path):
    def smaller(k, ds):
        if k == 3:
            ds.Rows = 12
            ds.PixelData = np.zeros((12, 32), np.int16).tobytes()
    write_series(str(tmp_path), tweak=smaller)
    with pytest.raises(ScanImportError, match=r"mixes image sizes.*19 image\(s\) of 24x32.*1 image\(s\) of 12x32"):
        dicom.read(str(tmp_path))


def test_rgb_series(tmp_path):
    def rgb(k, ds):
        ds.SamplesPerPixel, ds.PhotometricInterpretation, ds.PlanarConfiguration = 3, "RGB", 0
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 8, 8, 7, 0
        ds.PixelData = np.zeros((24, 32, 3), np.uint8).tobytes()
    write_series(str(tmp_path), tweak=rgb)
    with pytest.raises(ScanImportError, match="colour images"):
        dicom.read(str(tmp_path))


def test_single_image(tmp_path):
    shutil.copy(get_testdata_file("CT_small.dcm"), tmp_path / "ct.dcm")
    with pytest.raises(ScanImportError, match="a single image is not a volume"):
        dicom.read(str(tmp_path / "ct.dcm"))
    assert [s.slice_count for s in dicom.list_series(str(tmp_path))] == [1]


def sample_series(tmp_path, name, n=3):
    """n copies of a pydicom sample slice, stacked along its normal: a small compressed series."""
    src = get_testdata_file(name)
    for k in range(n):
        ds = pydicom.dcmread(src)
        iop = np.array([float(v) for v in ds.ImageOrientationPatient])
        ipp = np.array([float(v) for v in ds.ImagePositionPatient]) + 2.0 * k * np.cross(iop[:3], iop[3:])
        ds.ImagePositionPatient = [f"{x:.4f}" for x in ipp]
        ds.SOPInstanceUID = generate_uid()
        ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        ds.save_as(tmp_path / f"s{k}.dcm")
    return pydicom.dcmread(src)


def test_jpeg_ls_missing_codec(tmp_path):
    from pydicom.pixels.decoders.base import get_decoder
    sample_series(tmp_path, "MR_small_jpeg_ls_lossless.dcm")
    if get_decoder(pydicom.uid.JPEGLSLossless).is_available:
        pytest.skip("a JPEG-LS decoder is installed here")
    with pytest.raises(ScanImportError, match=r"JPEG-LS Lossless.*no decoder.*pylibjpeg-libjpeg"):
        dicom.read(str(tmp_path))


def test_jpeg2000(tmp_path):
    from pydicom.pixels.decoders.base import get_decoder
    ds = sample_series(tmp_path, "MR_small_jp2klossless.dcm")
    if not get_decoder(pydicom.uid.JPEG2000Lossless).is_available:
        with pytest.raises(ScanImportError, match=r"JPEG 2000.*pylibjpeg-openjpeg"):
            dicom.read(str(tmp_path))
        return
    scan = dicom.read(str(tmp_path))      # decoded by the installed plugin (pillow here)
    reference = pydicom.dcmread(get_testdata_file("MR_small.dcm")).pixel_array.T
    slope, intercept = float(ds.get("RescaleSlope", 1)), float(ds.get("RescaleIntercept", 0))
    assert scan.shape == reference.shape + (3,)
    assert np.array_equal(scan.values[:, :, 1], reference * np.float32(slope) + np.float32(intercept))


def test_missing_codec_message_from_pydicom(tmp_path, monkeypatch):
    """Where no plugin is installed (Blender's Python has no pillow), the message names what pydicom asks for."""
    import pydicom.pixels.decoders.base as base

    class Unavailable:
        is_available = False
        missing_dependencies = ["gdcm - requires gdcm>=3.0.10",
                                "pylibjpeg - requires pylibjpeg>=2.0 and pylibjpeg-openjpeg>=2.0"]

    sample_series(tmp_path, "MR_small_jp2klossless.dcm")
    monkeypatch.setattr(base, "get_decoder", lambda uid: Unavailable())
    with pytest.raises(ScanImportError) as err:
        dicom.read(str(tmp_path))
    message = str(err.value)
    assert "JPEG 2000 Image Compression (Lossless Only)" in message and "pylibjpeg-openjpeg" in message
    assert "gdcmconv" in message
