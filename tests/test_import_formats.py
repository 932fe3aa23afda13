"""The bpy-free readers of NIfTI, NRRD, MetaImage, raw and TIFF stacks.

Data are written with the real libraries (nibabel, pynrrd, tifffile) or, for
MetaImage and the multi-file NRRD forms, by hand. Slab and chunk sizes are made
tiny so that small volumes still go through many slabs and compressed chunks.
Patient positions of marked voxels are computed independently of the readers:
from nibabel's affine with the RAS -> LPS flip, from the NRRD header vectors,
from the MetaImage fields.
"""

import gzip
import os
import random
import tracemalloc
import zlib

import nibabel as nib
import nrrd as pynrrd
import numpy as np
import pytest
import tifffile

from mida_paint.volume.importers import (ImportCancelled, RAS_TO_LPS, RawLayout, ReadOptions, ScanImportError,
                                         metaimage, nifti, raw, streams, tiff)
from mida_paint.volume.importers import nrrd as nrrd_reader


@pytest.fixture(autouse=True)
def tiny_slabs(monkeypatch):
    monkeypatch.setattr(streams, "SLAB_BYTES", 256)
    monkeypatch.setattr(streams, "CHUNK_BYTES", 97)


def volume(shape, dtype=np.int16, seed=0):
    """Random voxels with a few marked voxels at known places (file order: [i, j, k])."""
    rng = np.random.default_rng(seed)
    data = rng.integers(0, 1000, size=shape).astype(dtype)
    return data


MARKS = [(0, 0, 0), (1, 2, 3), (4, 1, 2)]


def patient(scan, ijk):
    return (scan.index_to_patient @ np.r_[np.asarray(ijk, float), 1.0])[:3]


def rotation(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def oblique_affine(spacing=(0.7, 1.3, 2.5), offset=(-40.0, 12.5, 88.0)):
    m = np.eye(4)
    m[:3, :3] = rotation(0.3, -0.2, 0.5) * np.asarray(spacing)
    m[:3, 3] = offset
    return m


class Recorder:
    def __init__(self):
        self.calls = []

    def __call__(self, done, total):
        assert 1 <= done <= total
        self.calls.append((done, total))


def cancel_at_second(done, total):
    if done >= 2:
        raise ImportCancelled()


def noise(count, seed=7):
    """Reproducible junk bytes."""
    return np.random.default_rng(seed).integers(0, 256, count, dtype=np.uint8).tobytes()


def refuses(read, path, match, options=None):
    """`read` stops with a ScanImportError whose message matches."""
    with pytest.raises(ScanImportError, match=match):
        read(str(path), options or ReadOptions())


def cut(path, keep):
    data = open(path, "rb").read()
    with open(path, "wb") as f:
        f.write(data[:keep] if keep >= 0 else data[:len(data) + keep])


# ---------------------------------------------------------------- NIfTI

def test_nifti_affine_scaling_and_marked_voxels(tmp_path):
    data = volume((9, 7, 6))
    affine = oblique_affine()
    img = nib.Nifti1Image(data, affine)
    img.header.set_slope_inter(0.5, -100.0)
    path = str(tmp_path / "ct.nii.gz")
    nib.save(img, path)
    progress = Recorder()
    scan = nifti.read(path, ReadOptions(), progress)
    loaded = nib.load(path)
    assert scan.values.dtype == np.float32 and scan.shape == (9, 7, 6)
    np.testing.assert_allclose(scan.values, data * 0.5 - 100.0)
    np.testing.assert_allclose(scan.spacing, (0.7, 1.3, 2.5), rtol=1e-6)
    assert len(progress.calls) > 1 and progress.calls[-1][0] == progress.calls[-1][1]
    for ijk in MARKS:
        x, y, z = nib.affines.apply_affine(loaded.affine, ijk)
        np.testing.assert_allclose(patient(scan, ijk), (-x, -y, z), atol=1e-4)
        assert scan.values[ijk] == pytest.approx(data[ijk] * 0.5 - 100.0)
    assert scan.modality == "" and scan.units == "" and scan.warnings == []


def test_nifti_sform_wins_over_qform_and_qform_alone(tmp_path):
    data = volume((5, 6, 7), np.uint8)
    sform = oblique_affine((1.0, 2.0, 3.0), (5.0, 6.0, 7.0))
    qform = np.diag([2.0, 2.0, 2.0, 1.0])
    img = nib.Nifti1Image(data, None)
    img.set_sform(sform, code=2)
    img.set_qform(qform, code=1)
    path = str(tmp_path / "both.nii")
    nib.save(img, path)
    np.testing.assert_allclose(nifti.read(path).index_to_patient, RAS_TO_LPS @ sform, atol=1e-5)

    img = nib.Nifti1Image(data, None)
    img.set_sform(sform, code=0)
    img.set_qform(qform, code=1)
    nib.save(img, path)
    scan = nifti.read(path)
    np.testing.assert_allclose(scan.index_to_patient, RAS_TO_LPS @ qform, atol=1e-5)
    assert scan.warnings == []


def test_nifti_4d_time_index(tmp_path):
    data = volume((6, 5, 4, 3), np.float32)
    path = str(tmp_path / "fmri.nii.gz")
    nib.save(nib.Nifti1Image(data, np.diag([2.0, 2.0, 3.0, 1.0])), path)
    for t in range(3):
        np.testing.assert_array_equal(nifti.read(path, ReadOptions(time_index=t)).values, data[..., t])
    with pytest.raises(ScanImportError, match=r"fmri.nii.gz: time point 3 does not exist; the file has 3 time"):
        nifti.read(path, ReadOptions(time_index=3))
    refuses(nifti.read, path, "time point -1", ReadOptions(time_index=-1))


def test_nifti_nan_filled_and_partly_nan(tmp_path):
    path = str(tmp_path / "nan.nii")
    nib.save(nib.Nifti1Image(np.full((4, 5, 6), np.nan, np.float32), np.eye(4)), path)
    refuses(nifti.read, path, "nan.nii: .*contains no finite values")
    data = volume((4, 5, 6), np.float32) + 10
    data[1, 2, 3] = np.nan
    data[2, 2, 2] = np.inf
    nib.save(nib.Nifti1Image(data, np.eye(4)), path)
    scan = nifti.read(path)
    assert np.all(np.isfinite(scan.values))
    lowest = np.nanmin(data[np.isfinite(data)])
    assert scan.values[1, 2, 3] == lowest and scan.values[2, 2, 2] == lowest
    assert any("NaN" in w for w in scan.warnings)


@pytest.mark.parametrize("shape", [(64, 64, 1), (64, 64), (1, 8, 8), (8, 8, 1, 5)])
def test_nifti_2d_image_is_refused(tmp_path, shape):
    path = str(tmp_path / "flat.nii")
    nib.save(nib.Nifti1Image(np.zeros(shape, np.int16), np.eye(4)), path)
    refuses(nifti.read, path, "flat.nii: a single image is not a volume")


def test_nifti_truncated_and_corrupt(tmp_path):
    data = volume((20, 20, 20))
    gz = str(tmp_path / "cut.nii.gz")
    nib.save(nib.Nifti1Image(data, np.eye(4)), gz)
    cut(gz, os.path.getsize(gz) // 2)
    refuses(nifti.read, gz, "cut.nii.gz")
    plain = str(tmp_path / "cut.nii")
    nib.save(nib.Nifti1Image(data, np.eye(4)), plain)
    cut(plain, 352 + 1000)
    refuses(nifti.read, plain, "cut.nii")
    junk = tmp_path / "junk.nii"
    junk.write_bytes(noise(2000))
    refuses(nifti.read, junk, "junk.nii")
    refuses(nifti.read, tmp_path / "absent.nii", "absent.nii")


def test_nifti_sample_files_of_nibabel():
    from nibabel.testing import data_path
    names = ["anatomical.nii", "example4d.nii.gz", "example_nifti2.nii.gz", "functional.nii", "standard.nii.gz"]
    found = [n for n in names if os.path.exists(os.path.join(data_path, n))]
    if not found:
        pytest.skip("nibabel ships no sample files here")
    for n in found:
        path = os.path.join(data_path, n)
        img = nib.load(path)
        expected = np.asanyarray(img.dataobj)
        if expected.ndim > 3:
            expected = expected[..., 0]
        scan = nifti.read(path, ReadOptions(time_index=0))
        np.testing.assert_allclose(scan.values, expected, rtol=1e-6, err_msg=n)
        np.testing.assert_allclose(scan.index_to_patient, RAS_TO_LPS @ img.affine, atol=1e-6, err_msg=n)


def test_nifti_cancel_propagates(tmp_path):
    path = str(tmp_path / "c.nii.gz")
    nib.save(nib.Nifti1Image(volume((8, 8, 8)), np.eye(4)), path)
    with pytest.raises(ImportCancelled):
        nifti.read(path, ReadOptions(), cancel_at_second)


# ---------------------------------------------------------------- NRRD

def nrrd_geometry(directions, origin):
    m = np.eye(4)
    m[:3, :3] = np.asarray(directions, float).T
    m[:3, 3] = origin
    return m


def test_nrrd_attached_raw_lps_oblique(tmp_path):
    data = volume((7, 6, 5))
    directions = (rotation(0.2, 0.4, -0.3) * [0.8, 0.9, 2.0]).T      # one row per axis
    origin = [-12.0, 30.5, 7.25]
    path = str(tmp_path / "ct.nrrd")
    pynrrd.write(path, data, {"space": "left-posterior-superior", "space directions": directions,
                              "space origin": origin, "encoding": "raw"})
    progress = Recorder()
    scan = nrrd_reader.read(path, ReadOptions(), progress)
    np.testing.assert_array_equal(scan.values, data)
    assert len(progress.calls) > 1
    for ijk in MARKS:
        np.testing.assert_allclose(patient(scan, ijk), origin + np.asarray(ijk) @ directions, atol=1e-9)
    np.testing.assert_allclose(scan.spacing, (0.8, 0.9, 2.0))
    assert scan.warnings == []


def test_nrrd_detached_gzip_ras_is_flipped_to_lps(tmp_path):
    data = volume((6, 7, 8), np.float32)
    directions = np.diag([0.5, 0.75, 1.5])
    origin = [10.0, -20.0, 30.0]
    path = str(tmp_path / "mr.nhdr")
    pynrrd.write(path, data, {"space": "right-anterior-superior", "space directions": directions,
                              "space origin": origin, "encoding": "gzip"}, detached_header=True)
    assert os.path.exists(tmp_path / "mr.raw.gz")
    scan = nrrd_reader.read(path)
    np.testing.assert_array_equal(scan.values, data)
    for ijk in MARKS:
        x, y, z = origin + np.asarray(ijk) @ directions
        np.testing.assert_allclose(patient(scan, ijk), (-x, -y, z))


def test_nrrd_big_endian_detached_raw(tmp_path):
    data = volume((5, 6, 7)).astype(">i2")
    path = str(tmp_path / "be.nhdr")
    pynrrd.write(path, data, {"encoding": "raw", "space": "LPS", "space directions": np.eye(3)},
                 detached_header=True)
    assert "endian: big" in open(path).read()
    np.testing.assert_array_equal(nrrd_reader.read(path).values, data.astype(np.int16))


def test_nrrd_bzip2_and_ascii(tmp_path):
    data = volume((4, 5, 6), np.uint16)
    for encoding in ("bzip2", "ascii"):
        path = str(tmp_path / f"{encoding}.nrrd")
        pynrrd.write(path, data, {"encoding": encoding, "spacings": [1.0, 2.0, 3.0]})
        scan = nrrd_reader.read(path)
        np.testing.assert_array_equal(scan.values, data)
        np.testing.assert_allclose(scan.index_to_patient, np.diag([1.0, 2.0, 3.0, 1.0]))


def write_slices(folder, data, names, encoding="raw", endian="<", skip=0):
    """One file per k slice of data (file order i fastest), optionally with junk bytes before."""
    for k, n in enumerate(names):
        payload = b"J" * skip + np.ascontiguousarray(data[:, :, k].T).astype(data.dtype.newbyteorder(endian)).tobytes()
        if encoding == "gzip":
            payload = gzip.compress(payload)
        (folder / n).write_bytes(payload)


NHDR = """NRRD0004
# hand-written multi-file header
type: {type}
dimension: 3
sizes: {sizes}
endian: {endian}
encoding: {encoding}
space: left-posterior-superior
space directions: (0.5,0,0) (0,0.5,0) (0,0,2)
space origin: (1,2,3)
{extra}data file: {datafile}
"""


def test_nrrd_multi_file_pattern_raw_and_gzip(tmp_path):
    data = volume((6, 5, 4))
    for encoding in ("raw", "gzip"):
        names = [f"{encoding}.{n:03d}.dat" for n in range(1, 5)]
        write_slices(tmp_path, data, names, encoding, ">")
        path = tmp_path / f"{encoding}.nhdr"
        path.write_text(NHDR.format(type="short", sizes="6 5 4", endian="big", encoding=encoding, extra="",
                                    datafile=f"{encoding}.%03d.dat 1 4 1 2"))
        scan = nrrd_reader.read(str(path))
        np.testing.assert_array_equal(scan.values, data)
        np.testing.assert_allclose(patient(scan, (1, 2, 3)), (1.5, 3.0, 9.0))


def test_nrrd_multi_file_descending_pattern_and_list(tmp_path):
    data = volume((4, 3, 5), np.uint8)
    # descending pattern: file 5 holds k = 0
    write_slices(tmp_path, data, [f"d{n}.raw" for n in range(5, 0, -1)])
    path = tmp_path / "desc.nhdr"
    path.write_text(NHDR.format(type="uchar", sizes="4 3 5", endian="little", encoding="raw", extra="",
                                datafile="d%d.raw 5 1 -1"))
    np.testing.assert_array_equal(nrrd_reader.read(str(path)).values, data)
    # LIST, with a byte skip applied to each file
    names = ["first.bin", "second.bin", "third.bin", "fourth.bin", "fifth.bin"]
    write_slices(tmp_path, data, names, skip=3)
    path = tmp_path / "list.nhdr"
    path.write_text(NHDR.format(type="uchar", sizes="4 3 5", endian="little", encoding="raw",
                                extra="byte skip: 3\n", datafile="LIST 2") + "\n".join(names) + "\n")
    np.testing.assert_array_equal(nrrd_reader.read(str(path)).values, data)


def test_nrrd_missing_data_file_is_named(tmp_path):
    data = volume((4, 4, 4))
    path = str(tmp_path / "gone.nhdr")
    pynrrd.write(path, data, {"encoding": "raw"}, detached_header=True)
    os.remove(tmp_path / "gone.raw")
    refuses(nrrd_reader.read, path, r"gone.nhdr: its data file gone.raw is missing")
    write_slices(tmp_path, data, ["s1.raw", "s2.raw", "s4.raw"])
    multi = tmp_path / "multi.nhdr"
    multi.write_text(NHDR.format(type="short", sizes="4 4 4", endian="little", encoding="raw", extra="",
                                 datafile="s%d.raw 1 4 1"))
    refuses(nrrd_reader.read, multi, "its data file s3.raw is missing")


def test_nrrd_truncated_and_corrupt(tmp_path, monkeypatch):
    data = volume((10, 10, 10))
    attached = str(tmp_path / "cut.nrrd")
    pynrrd.write(attached, data, {"encoding": "raw"})
    cut(attached, -100)
    refuses(nrrd_reader.read, attached, r"cut.nrrd is truncated: 2000 bytes of voxel data expected")
    gz = str(tmp_path / "cutgz.nhdr")
    pynrrd.write(gz, data, {"encoding": "gzip"}, detached_header=True)
    cut(str(tmp_path / "cutgz.raw.gz"), os.path.getsize(tmp_path / "cutgz.raw.gz") // 2)
    refuses(nrrd_reader.read, gz, r"cutgz.nhdr: data file cutgz.raw.gz is truncated")
    # corrupt data, and a wrong checksum only: the voxels decode but the gzip trailer disagrees
    for where in (slice(20, 60), slice(-8, -7)):
        pynrrd.write(gz, data, {"encoding": "gzip"}, detached_header=True)
        blob = bytearray((tmp_path / "cutgz.raw.gz").read_bytes())
        # read the file in two pieces, the second the 8-byte trailer: the voxels are complete
        # before it, so only the reader's check of the stream's end sees a wrong checksum
        monkeypatch.setattr(streams, "CHUNK_BYTES", len(blob) - 8)
        blob[where] = bytes(b ^ 0x5A for b in blob[where])
        (tmp_path / "cutgz.raw.gz").write_bytes(bytes(blob))
        refuses(nrrd_reader.read, gz, r"cutgz.nhdr: data file cutgz.raw.gz: the compressed voxel data is corrupt")
    junk = tmp_path / "junk.nrrd"
    junk.write_bytes(b"PK\x03\x04" + noise(500))
    refuses(nrrd_reader.read, junk, "junk.nrrd: not a NRRD file")
    bad = tmp_path / "bad.nrrd"
    bad.write_bytes(b"NRRD0004\ntype: short\ndimension: three\nsizes: 2 2 2\n\n" + bytes(16))
    refuses(nrrd_reader.read, bad, "bad.nrrd: the NRRD header is not valid")


def test_nrrd_4d_list_axis_first_and_time_last(tmp_path):
    data = volume((3, 5, 4, 6))       # a list axis (e.g. gradient directions) varies fastest
    directions = np.array([[np.nan] * 3, [1.0, 0, 0], [0, 1.0, 0], [0, 0, 2.0]])
    path = str(tmp_path / "dwi.nrrd")
    pynrrd.write(path, data, {"kinds": ["list", "space", "space", "space"], "space": "LPS",
                              "space directions": directions, "encoding": "gzip"})
    for t in range(3):
        scan = nrrd_reader.read(path, ReadOptions(time_index=t))
        np.testing.assert_array_equal(scan.values, data[t])
    np.testing.assert_allclose(scan.spacing, (1.0, 1.0, 2.0))
    refuses(nrrd_reader.read, path, "dwi.nrrd: time point 3 does not exist", ReadOptions(time_index=3))
    series = volume((5, 4, 6, 2), np.float32)
    path = str(tmp_path / "series.nrrd")
    pynrrd.write(path, series, {"kinds": ["space", "space", "space", "time"], "encoding": "raw"})
    np.testing.assert_array_equal(nrrd_reader.read(path, ReadOptions(time_index=1)).values, series[..., 1])


def test_nrrd_scanner_xyz_is_taken_as_lps_with_a_warning(tmp_path):
    path = str(tmp_path / "scanner.nrrd")
    directions = np.diag([1.0, 2.0, 3.0])
    pynrrd.write(path, volume((3, 4, 5)), {"space": "scanner-xyz", "space directions": directions,
                                           "space origin": [4.0, 5.0, 6.0]})
    scan = nrrd_reader.read(path)
    np.testing.assert_allclose(scan.index_to_patient, nrrd_geometry(directions, [4, 5, 6]))
    assert any("scanner-xyz" in w and "LPS" in w for w in scan.warnings)


@pytest.mark.parametrize("data", [np.zeros((5, 6), np.int16), np.zeros((5, 6, 1), np.int16)])
def test_nrrd_2d_image_is_refused(tmp_path, data):
    path = str(tmp_path / "slice.nrrd")
    pynrrd.write(path, data)
    refuses(nrrd_reader.read, path, "slice.nrrd: a single image is not a volume")


def test_nrrd_colour_and_nan(tmp_path):
    path = str(tmp_path / "rgb.nrrd")
    pynrrd.write(path, np.zeros((3, 4, 4, 4), np.uint8), {"kinds": ["RGB-color", "space", "space", "space"]})
    refuses(nrrd_reader.read, path, "rgb.nrrd: colour")
    data = volume((4, 4, 4), np.float32)
    data[0, 0, 0] = np.nan
    path = str(tmp_path / "nan.nrrd")
    pynrrd.write(path, data)
    scan = nrrd_reader.read(path)
    assert scan.values[0, 0, 0] == np.nanmin(data) and scan.warnings


# ---------------------------------------------------------------- MetaImage

def mha_header(sizes, element="MET_SHORT", data_file="LOCAL", **fields):
    """A MetaImage header as ITK writes it; ElementDataFile must come last."""
    lines = ["ObjectType = Image", f"NDims = {len(sizes)}", "BinaryData = True"]
    lines += [f"{k} = {v}" for k, v in fields.items()]
    lines += [f"DimSize = {' '.join(map(str, sizes))}", f"ElementType = {element}",
              f"ElementDataFile = {data_file}"]
    return ("\n".join(lines) + "\n").encode()


def file_order(data, dtype):
    """The bytes of data[i, j, k] with i varying fastest, as MetaImage and NRRD store them."""
    return np.asarray(data).astype(dtype).tobytes(order="F")


def test_metaimage_local_oblique_ct(tmp_path):
    data = volume((6, 5, 9)) - 500
    directions = rotation(-0.3, 0.25, 0.6)          # columns: patient directions of i, j, k
    spacing = [0.6, 0.8, 1.25]
    offset = [-100.0, 50.0, 12.5]
    tm = " ".join(f"{v:.17g}" for v in directions.T.ravel())      # row a = direction of axis a
    path = tmp_path / "ct.mha"
    path.write_bytes(mha_header(data.shape, TransformMatrix=tm, Offset=" ".join(map(str, offset)),
                                AnatomicalOrientation="RAI", ElementSpacing=" ".join(map(str, spacing)),
                                BinaryDataByteOrderMSB="False", Modality="MET_MOD_CT")
                     + file_order(data, "<i2"))
    progress = Recorder()
    scan = metaimage.read(str(path), ReadOptions(), progress)
    np.testing.assert_array_equal(scan.values, data)
    assert scan.modality == "CT" and scan.units == "HU"
    assert len(progress.calls) > 1
    np.testing.assert_allclose(scan.spacing, spacing)
    for ijk in MARKS:
        expected = np.asarray(offset) + sum(ijk[a] * spacing[a] * directions[:, a] for a in range(3))
        np.testing.assert_allclose(patient(scan, ijk), expected, atol=1e-9)


def test_metaimage_transform_matrix_order_is_per_axis(tmp_path):
    """A 90 degree turn: axis i runs along +y, axis j along -x (TransformMatrix = 0 1 0 -1 0 0 0 0 1)."""
    path = tmp_path / "turn.mha"
    data = volume((3, 4, 5), np.uint8)
    path.write_bytes(mha_header(data.shape, "MET_UCHAR", TransformMatrix="0 1 0 -1 0 0 0 0 1",
                                ElementSpacing="2 3 4") + file_order(data, "u1"))
    scan = metaimage.read(str(path))
    np.testing.assert_allclose(patient(scan, (1, 0, 0)), (0, 2, 0), atol=1e-12)
    np.testing.assert_allclose(patient(scan, (0, 1, 0)), (-3, 0, 0), atol=1e-12)
    assert scan.modality == "" and scan.units == ""


ITK_MHD = """ObjectType = Image
NDims = 3
BinaryData = True
BinaryDataByteOrderMSB = False
CompressedData = False
TransformMatrix = 0.9210609940028851 0.38941834230865052 0 -0.37202555194225961 0.87992317628125705 0.29552020666133955 0.11508098899676866 -0.2721921352954314 0.95533648912560598
Offset = -30 20 55
CenterOfRotation = 0 0 0
AnatomicalOrientation = RAI
ElementSpacing = 0.69999999999999996 1.1000000000000001 2.2999999999999998
DimSize = 6 7 9
ElementType = MET_SHORT
ElementDataFile = itk.raw
"""
# TransformIndexToPhysicalPoint of the image SimpleITK 2.5.8 (ITK 5.4) wrote with the header above
ITK_POINTS = {(0, 0, 0): (-30.0, 20.0, 55.0), (1, 2, 3): (-29.379654694393246, 20.330298093896346, 62.24196622962163),
              (5, 3, 1): (-27.73928456770679, 23.640668768628935, 58.172490606971316),
              (6, 6, 8): (-26.469422270466254, 22.434714711716694, 74.528624763876)}


def test_metaimage_header_written_by_itk_lands_where_itk_puts_it(tmp_path):
    data = volume((6, 7, 9))
    (tmp_path / "itk.raw").write_bytes(file_order(data, "<i2"))
    (tmp_path / "itk.mhd").write_text(ITK_MHD)
    scan = metaimage.read(str(tmp_path / "itk.mhd"))
    np.testing.assert_array_equal(scan.values, data)
    for ijk, point in ITK_POINTS.items():
        np.testing.assert_allclose(patient(scan, ijk), point, atol=1e-9)


def test_metaimage_mhd_raw_big_endian_with_header_size(tmp_path):
    data = volume((5, 6, 7), np.uint16)
    (tmp_path / "mr.raw").write_bytes(b"\xff" * 40 + file_order(data, ">u2"))
    (tmp_path / "mr.mhd").write_bytes(mha_header(data.shape, "MET_USHORT", "mr.raw", HeaderSize=40,
                                                 BinaryDataByteOrderMSB="True", Modality="MET_MOD_MR"))
    scan = metaimage.read(str(tmp_path / "mr.mhd"))
    np.testing.assert_array_equal(scan.values, data)
    assert scan.modality == "MR" and scan.units == ""
    (tmp_path / "end.raw").write_bytes(b"junk" * 9 + file_order(data, ">u2"))
    (tmp_path / "end.mhd").write_bytes(mha_header(data.shape, "MET_USHORT", "end.raw", HeaderSize=-1,
                                                  ElementByteOrderMSB="True"))
    np.testing.assert_array_equal(metaimage.read(str(tmp_path / "end.mhd")).values, data)


def test_metaimage_zraw_float_and_4d(tmp_path):
    data = volume((6, 5, 4), np.float32) / 7
    (tmp_path / "f.zraw").write_bytes(zlib.compress(file_order(data, "<f4")))
    (tmp_path / "f.mhd").write_bytes(mha_header(data.shape, "MET_FLOAT", "f.zraw", CompressedData="True",
                                                CompressedDataSize=os.path.getsize(tmp_path / "f.zraw")))
    np.testing.assert_array_equal(metaimage.read(str(tmp_path / "f.mhd")).values, data)
    series = volume((4, 3, 5, 3), np.uint8)
    (tmp_path / "t.mha").write_bytes(mha_header(series.shape, "MET_UCHAR", CompressedData="True")
                                     + zlib.compress(file_order(series, "u1")))
    for t in range(3):
        np.testing.assert_array_equal(metaimage.read(str(tmp_path / "t.mha"), ReadOptions(time_index=t)).values,
                                      series[..., t])
    with pytest.raises(ScanImportError, match="t.mha: time point 5 does not exist; the file has 3"):
        metaimage.read(str(tmp_path / "t.mha"), ReadOptions(time_index=5))


@pytest.mark.parametrize("element,dtype", [("MET_CHAR", "i1"), ("MET_SHORT", "<i2"), ("MET_UINT", "<u4"),
                                           ("MET_INT", "<i4"), ("MET_DOUBLE", "<f8")])
def test_metaimage_element_types(tmp_path, element, dtype):
    data = volume((3, 4, 5)) % 128
    path = tmp_path / "e.mha"
    path.write_bytes(mha_header(data.shape, element) + file_order(data, dtype))
    np.testing.assert_array_equal(metaimage.read(str(path)).values, data)


def test_metaimage_list_of_slice_files(tmp_path):
    data = volume((4, 3, 3))
    names = ["a.raw", "b.raw", "c.raw"]
    write_slices(tmp_path, data, names)
    (tmp_path / "l.mhd").write_bytes(mha_header(data.shape, data_file="LIST 2") + "\n".join(names).encode())
    np.testing.assert_array_equal(metaimage.read(str(tmp_path / "l.mhd")).values, data)
    write_slices(tmp_path, data, [f"s{n:02d}.raw" for n in (1, 2, 3)])
    (tmp_path / "p.mhd").write_bytes(mha_header(data.shape, data_file="s%02d.raw 1 3 1"))
    np.testing.assert_array_equal(metaimage.read(str(tmp_path / "p.mhd")).values, data)


def test_metaimage_bad_inputs(tmp_path):
    data = volume((6, 6, 6))
    (tmp_path / "lost.mhd").write_bytes(mha_header(data.shape, data_file="lost.raw"))
    refuses(metaimage.read, tmp_path / "lost.mhd", "lost.mhd: its data file lost.raw is missing")
    (tmp_path / "short.mha").write_bytes(mha_header(data.shape) + file_order(data, "<i2")[:-10])
    refuses(metaimage.read, tmp_path / "short.mha", r"short.mha is truncated: 432 bytes of voxel data expected")
    packed = zlib.compress(file_order(data, "<i2"))
    (tmp_path / "cut.mha").write_bytes(mha_header(data.shape, CompressedData="True") + packed[:len(packed) // 2])
    refuses(metaimage.read, tmp_path / "cut.mha", "cut.mha is truncated")
    (tmp_path / "bad.mha").write_bytes(mha_header(data.shape, CompressedData="True") + b"\x78\x9c" + noise(80))
    refuses(metaimage.read, tmp_path / "bad.mha", "bad.mha")
    (tmp_path / "rgb.mha").write_bytes(mha_header(data.shape, "MET_UCHAR_ARRAY", ElementNumberOfChannels=3))
    refuses(metaimage.read, tmp_path / "rgb.mha", "rgb.mha: 3 values per voxel")
    (tmp_path / "flat.mha").write_bytes(mha_header((8, 8)) + bytes(128))
    refuses(metaimage.read, tmp_path / "flat.mha", "flat.mha: a single image is not a volume")
    (tmp_path / "one.mha").write_bytes(mha_header((8, 8, 1)) + bytes(128))
    refuses(metaimage.read, tmp_path / "one.mha", "one.mha: a single image is not a volume")
    (tmp_path / "noise.mha").write_bytes(noise(300))
    refuses(metaimage.read, tmp_path / "noise.mha", "noise.mha")
    (tmp_path / "type.mha").write_bytes(mha_header(data.shape, "MET_STRANGE"))
    refuses(metaimage.read, tmp_path / "type.mha", "type.mha: its ElementType is not supported")


# ---------------------------------------------------------------- raw

def test_raw_big_endian_with_header(tmp_path):
    data = volume((7, 5, 6))
    path = tmp_path / "scan.raw"
    path.write_bytes(b"H" * 24 + file_order(data, ">i2"))
    layout = RawLayout(shape=(7, 5, 6), dtype="int16", byte_order="big", spacing=(0.5, 0.6, 2.0), header_bytes=24)
    progress = Recorder()
    scan = raw.read(str(path), ReadOptions(raw=layout), progress)
    np.testing.assert_array_equal(scan.values, data)
    np.testing.assert_allclose(scan.index_to_patient, np.diag([0.5, 0.6, 2.0, 1.0]))
    assert len(progress.calls) > 1 and scan.warnings == []


def test_raw_float_with_trailing_bytes_warns(tmp_path):
    data = volume((4, 4, 4), np.float32)
    path = tmp_path / "f.bin"
    path.write_bytes(file_order(data, "<f4") + b"tail")
    scan = raw.read(str(path), ReadOptions(raw=RawLayout(shape=(4, 4, 4), dtype="float32")))
    np.testing.assert_array_equal(scan.values, data)
    assert any("4 bytes after the voxels" in w for w in scan.warnings)


def test_raw_file_too_small_and_bad_layouts(tmp_path):
    path = tmp_path / "small.raw"
    path.write_bytes(bytes(1000))
    layout = RawLayout(shape=(10, 10, 10), dtype="uint16", header_bytes=8)
    with pytest.raises(ScanImportError, match=r"small.raw is too small.*need 2008 bytes, the file has 1000 bytes"):
        raw.read(str(path), ReadOptions(raw=layout))
    for bad, message in ((RawLayout(shape=(0, 0, 0)), "dimensions"), (RawLayout(shape=(10, 10, 1)), "not a volume"),
                         (RawLayout(shape=(5, 5, 5), dtype="complex64"), "unsupported raw voxel type"),
                         (RawLayout(shape=(5, 5, 5), byte_order="middle"), "byte order"),
                         (RawLayout(shape=(5, 5, 5), dtype="uint8", spacing=(1, 0, 1)), "spacing")):
        with pytest.raises(ScanImportError, match=message):
            raw.read(str(path), ReadOptions(raw=bad))


# ---------------------------------------------------------------- TIFF

def test_tiff_imagej_stack_with_spacing(tmp_path):
    stack = volume((5, 6, 7), np.uint16)        # (pages, rows, columns)
    path = str(tmp_path / "stack.tif")
    tifffile.imwrite(path, stack, imagej=True, resolution=(1 / 0.5, 1 / 0.25),
                     metadata={"spacing": 2.0, "unit": "mm", "axes": "ZYX"})
    progress = Recorder()
    scan = tiff.read(path, ReadOptions(), progress)
    assert scan.shape == (7, 6, 5)
    np.testing.assert_array_equal(scan.values, stack.transpose(2, 1, 0))     # values[c, r, k] = page k [r, c]
    np.testing.assert_allclose(scan.index_to_patient, np.diag([0.5, 0.25, 2.0, 1.0]))
    assert scan.warnings == [] and progress.calls[-1] == (5, 5)
    # identity LPS: column c -> +x (left), row r -> +y (posterior), page k -> +z (superior)
    np.testing.assert_allclose(patient(scan, (3, 2, 1)), (1.5, 0.5, 2.0))


def test_tiff_imagej_micron_and_resolution_tags(tmp_path):
    stack = volume((3, 4, 5), np.uint8)
    path = str(tmp_path / "um.tif")
    tifffile.imwrite(path, stack, imagej=True, resolution=(0.01, 0.01), metadata={"spacing": 500, "unit": "um", "axes": "ZYX"})
    np.testing.assert_allclose(tiff.read(path).spacing, (0.1, 0.1, 0.5))
    path = str(tmp_path / "cm.tif")
    tifffile.imwrite(path, stack, photometric="minisblack", resolution=(20.0, 40.0), resolutionunit="CENTIMETER")
    scan = tiff.read(path)
    np.testing.assert_allclose(scan.spacing, (0.5, 0.25, 0.5))
    assert any("no slice spacing" in w for w in scan.warnings)
    path = str(tmp_path / "none.tif")
    tifffile.imwrite(path, stack, photometric="minisblack")
    scan = tiff.read(path)
    np.testing.assert_allclose(scan.spacing, (1.0, 1.0, 1.0))
    assert any("1 mm" in w for w in scan.warnings)


def test_tiff_folder_of_numbered_slices_written_shuffled(tmp_path):
    stack = volume((12, 4, 6), np.int16)
    folder = tmp_path / "slices"
    folder.mkdir()
    order = list(range(12))
    random.Random(3).shuffle(order)
    for k in order:         # slice_1 ... slice_12: a plain name sort would put slice_10 after slice_1
        tifffile.imwrite(str(folder / f"slice_{k + 1}.tif"), stack[k], resolution=(2.0, 2.0),
                         resolutionunit="MILLIMETER")
    tifffile.imwrite(str(folder / "overview.tif"), stack[0])
    scan = tiff.read(str(folder))
    np.testing.assert_array_equal(scan.values, stack.transpose(2, 1, 0))
    np.testing.assert_allclose(scan.spacing, (0.5, 0.5, 0.5))
    assert any("overview" not in w and "not part of the series" in w for w in scan.warnings)
    # one slice of the series chosen: the whole series is read
    one = tiff.read(str(folder / "slice_7.tif"))
    np.testing.assert_array_equal(one.values, stack.transpose(2, 1, 0))


def test_tiff_gap_in_numbers_warns(tmp_path):
    for n in (1, 2, 4, 5):
        tifffile.imwrite(str(tmp_path / f"img{n:03d}.tiff"), np.full((3, 3), n, np.uint8))
    scan = tiff.read(str(tmp_path))
    assert scan.shape == (3, 3, 4) and list(scan.values[0, 0]) == [1, 2, 4, 5]
    assert any("jump from 2 to 4" in w for w in scan.warnings)


def test_tiff_time_index_of_hyperstack(tmp_path):
    data = volume((2, 3, 4, 5), np.uint8)       # T, Z, Y, X
    path = str(tmp_path / "t.tif")
    tifffile.imwrite(path, data, imagej=True, metadata={"axes": "TZYX"})
    for t in (0, 1):
        np.testing.assert_array_equal(tiff.read(path, ReadOptions(time_index=t)).values, data[t].transpose(2, 1, 0))
    refuses(tiff.read, path, "t.tif: time point 2 does not exist", ReadOptions(time_index=2))


def test_tiff_bad_inputs(tmp_path):
    rgb = str(tmp_path / "rgb.tif")
    tifffile.imwrite(rgb, np.zeros((4, 6, 7, 3), np.uint8), photometric="rgb")
    refuses(tiff.read, rgb, "rgb.tif: colour")
    channels = str(tmp_path / "chan.tif")
    tifffile.imwrite(channels, np.zeros((3, 2, 6, 7), np.uint8), imagej=True, metadata={"axes": "ZCYX"})
    refuses(tiff.read, channels, "chan.tif: multi-channel")
    mixed = str(tmp_path / "mixed.tif")
    with tifffile.TiffWriter(mixed) as w:
        w.write(np.zeros((6, 7), np.uint8))
        w.write(np.zeros((6, 8), np.uint8))
    refuses(tiff.read, mixed, "mixed.tif: pages of different sizes")
    single = str(tmp_path / "photo.tif")
    tifffile.imwrite(single, np.zeros((6, 7), np.uint8))
    refuses(tiff.read, single, "photo.tif: a single image is not a volume")
    corrupt = tmp_path / "corrupt.tif"
    corrupt.write_bytes(b"II*\x00" + noise(200))
    refuses(tiff.read, corrupt, "corrupt.tif")
    cut_file = str(tmp_path / "cut.tif")
    tifffile.imwrite(cut_file, volume((5, 30, 30), np.uint16))
    cut(cut_file, os.path.getsize(cut_file) // 2)
    refuses(tiff.read, cut_file, "cut.tif")
    sizes = tmp_path / "sizes"
    sizes.mkdir()
    tifffile.imwrite(str(sizes / "s1.tif"), np.zeros((6, 7), np.uint8))
    tifffile.imwrite(str(sizes / "s2.tif"), np.zeros((6, 8), np.uint8))
    refuses(tiff.read, sizes, "s2.tif is 8 x 6 pixels but s1.tif is 7 x 6")
    colour = tmp_path / "colour"
    colour.mkdir()
    for n in (1, 2):
        tifffile.imwrite(str(colour / f"c{n}.tif"), np.zeros((6, 7, 3), np.uint8), photometric="rgb")
    refuses(tiff.read, colour, "colour")
    empty = tmp_path / "empty"
    empty.mkdir()
    refuses(tiff.read, empty, "no TIFF files")


def test_tiff_natural_sort_key():
    names = ["slice_10.tif", "slice_2.tif", "slice_1.tif", "Slice_3.tif"]
    assert sorted(names, key=tiff.natural_key) == ["slice_1.tif", "slice_2.tif", "Slice_3.tif", "slice_10.tif"]


# ---------------------------------------------------------------- shared behaviour

def test_cancel_propagates_from_streamed_readers(tmp_path):
    data = volume((8, 8, 8))
    nrrd_path = str(tmp_path / "c.nrrd")
    pynrrd.write(nrrd_path, data, {"encoding": "gzip"})
    mha = tmp_path / "c.mha"
    mha.write_bytes(mha_header(data.shape) + file_order(data, "<i2"))
    rawfile = tmp_path / "c.raw"
    rawfile.write_bytes(file_order(data, "<i2"))
    tif = str(tmp_path / "c.tif")
    tifffile.imwrite(tif, data)
    with pytest.raises(ImportCancelled):
        nrrd_reader.read(nrrd_path, ReadOptions(), cancel_at_second)
    with pytest.raises(ImportCancelled):
        metaimage.read(str(mha), ReadOptions(), cancel_at_second)
    with pytest.raises(ImportCancelled):
        raw.read(str(rawfile), ReadOptions(raw=RawLayout(shape=(8, 8, 8), dtype="int16")), cancel_at_second)
    with pytest.raises(ImportCancelled):
        tiff.read(tif, ReadOptions(), cancel_at_second)


def test_compressed_readers_stream_without_full_size_copies(tmp_path, monkeypatch):
    """Peak memory while reading compressed data stays near the float32 output itself."""
    monkeypatch.setattr(streams, "SLAB_BYTES", 64 << 10)
    monkeypatch.setattr(streams, "CHUNK_BYTES", 64 << 10)
    data = volume((96, 96, 96), np.float32)
    out_bytes = data.size * 4
    nrrd_path = str(tmp_path / "big.nrrd")
    pynrrd.write(nrrd_path, data, {"encoding": "gzip"})
    mha = tmp_path / "big.mha"
    mha.write_bytes(mha_header(data.shape, "MET_FLOAT", CompressedData="True") + zlib.compress(file_order(data, "<f4")))
    nii = str(tmp_path / "big.nii.gz")
    nib.save(nib.Nifti1Image(data, np.eye(4)), nii)
    for read, path in ((nrrd_reader.read, nrrd_path), (metaimage.read, str(mha)), (nifti.read, nii)):
        tracemalloc.start()
        scan = read(path)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        np.testing.assert_array_equal(scan.values, data)
        del scan
        assert peak < 1.35 * out_bytes, (path, peak / out_bytes)


# ---------------------------------------------------------------- the package's own imports

def _package_imports(folder):
    """{module: set of sibling modules it imports}, from the source (every import statement,
    those inside functions included: a deferred import is still an arrow)."""
    import ast
    names = {f[:-3] for f in os.listdir(folder) if f.endswith(".py")}
    graph = {}
    for name in names:
        tree = ast.parse(open(os.path.join(folder, name + ".py"), encoding="utf-8").read())
        arrows = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    arrows.add(node.module.split(".")[0])
                else:       # from . import a, b: the package itself, and the submodules among the names
                    arrows.add("__init__")
                    arrows.update(alias.name for alias in node.names if alias.name in names)
        graph[name] = arrows & names - {name}
    return graph


def test_importers_have_no_import_circle():
    """volume/importers imports downwards only: the package (__init__), then references, then
    streams, then the readers, then detect; no module imports one that imports it back
    (detect -> dicom -> streams -> detect was one)."""
    from mida_paint.volume import importers
    graph = _package_imports(os.path.dirname(importers.__file__))
    assert graph["dicom"] >= {"streams"} and graph["detect"] >= {"dicom", "streams"}    # the parser sees arrows
    circles = []

    def visit(module, path):
        for target in sorted(graph[module]):
            if target in path:
                circles.append(path[path.index(target):] + [target])
            elif len(path) < len(graph):
                visit(target, path + [target])
    for module in sorted(graph):
        visit(module, [module])
    assert circles == [], circles
    assert graph["__init__"] == set() and graph["references"] == {"__init__"}
    assert graph["streams"] == {"__init__", "references"}
