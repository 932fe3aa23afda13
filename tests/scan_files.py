"""Scan files written by the real libraries (pydicom, nibabel, pynrrd) from one volume in
patient LPS space, for end-to-end import tests.

A volume is `values[i, j, k]` with `lps_affine` mapping voxel index (i, j, k, 1) to LPS millimetres.
"""

import os

import numpy as np


def phantom(shape=(20, 18, 12), seed=3):
    """A CT-like head: air at -1000 HU, an ellipsoid of soft tissue with noise, a bone shell."""
    rng = np.random.default_rng(seed)
    idx = np.indices(shape, dtype=np.float64)
    centre = (np.array(shape, dtype=np.float64) - 1) / 2
    r = np.sqrt(sum(((idx[a] - centre[a]) / (0.45 * shape[a])) ** 2 for a in range(3)))
    values = np.full(shape, -1000.0)
    values[r < 1.0] = 40.0 + rng.normal(0.0, 10.0, int((r < 1.0).sum()))
    values[(r > 0.8) & (r < 1.0)] = 900.0
    return np.round(values).astype(np.int16)


def oblique_affine(spacing=(0.8, 0.9, 2.5), degrees=20.0, origin=(-12.0, 30.0, -250.0)):
    """LPS affine of a stack tilted about the patient's z axis."""
    t = np.radians(degrees)
    rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
    m = np.eye(4)
    m[:3, :3] = rot * np.asarray(spacing)[None, :]
    m[:3, 3] = origin
    return m


def dicom_dataset(rows, cols, series_uid, modality="CT", sop_class=None):
    """The header of one grey-scale 16-bit signed image, Explicit VR Little Endian, without
    geometry or pixels (the writers add those)."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian
    sop_class = sop_class or CTImageStorage
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.PatientID = "MIDA-TEST"
    ds.PatientName = "Test^Phantom"
    ds.StudyInstanceUID = "1.2.826.0.1.3680043.8.498.1"
    ds.StudyID = "1"
    ds.StudyDate, ds.StudyTime = "20250101", "120000"
    ds.SeriesInstanceUID = series_uid
    ds.SeriesNumber = 3
    ds.Modality = modality
    ds.FrameOfReferenceUID = "1.2.826.0.1.3680043.8.498.2"
    ds.Rows, ds.Columns = rows, cols
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    return ds


def write_dicom_series(folder, values, lps_affine, slope=1.0, intercept=-1024.0, modality="CT", seed=0):
    """One file per slice k, in shuffled order with shuffled names; stored = (HU - intercept) / slope."""
    from pydicom.uid import generate_uid
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(seed)
    ni, nj, nk = values.shape
    col_dir = lps_affine[:3, 0] / np.linalg.norm(lps_affine[:3, 0])    # along i (image columns)
    row_dir = lps_affine[:3, 1] / np.linalg.norm(lps_affine[:3, 1])    # along j (image rows)
    si, sj = np.linalg.norm(lps_affine[:3, 0]), np.linalg.norm(lps_affine[:3, 1])
    series = generate_uid()
    stored = np.round((values.astype(np.float64) - intercept) / slope).astype(np.int16)
    order = rng.permutation(nk)
    for n, k in enumerate(order):
        ds = dicom_dataset(nj, ni, series, modality)
        ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = generate_uid()
        ds.SeriesDescription = "phantom"
        ds.InstanceNumber = int(rng.integers(1, 1000))     # deliberately meaningless
        ds.ImageOrientationPatient = [float(x) for x in (*col_dir, *row_dir)]
        ds.ImagePositionPatient = [float(x) for x in lps_affine[:3, :3] @ (0, 0, k) + lps_affine[:3, 3]]
        ds.PixelSpacing = [float(sj), float(si)]        # row spacing (between rows = along j), column spacing
        ds.SliceThickness = 99.0                         # deliberately wrong: spacing comes from positions
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
        ds.PixelData = np.ascontiguousarray(stored[:, :, k].T).tobytes()
        ds.save_as(os.path.join(folder, f"IM{n:04d}_{rng.integers(1e6)}"), enforce_file_format=True)
    return folder


LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def write_nifti(path, values, lps_affine):
    """NIfTI stores RAS; the same voxels written with the x axis of the array reversed, to
    exercise the importer's axis handling."""
    import nibabel as nib
    flipped = values[::-1]
    flip = np.eye(4)
    flip[0, 0], flip[0, 3] = -1.0, values.shape[0] - 1
    img = nib.Nifti1Image(flipped.astype(np.int16), LPS_TO_RAS @ lps_affine @ flip)
    img.set_qform(img.affine, code=1)
    img.set_sform(img.affine, code=1)
    nib.save(img, str(path))
    return path


def write_nrrd(path, values, lps_affine, detached=True):
    import nrrd
    header = {"space": "left-posterior-superior",
              "space directions": lps_affine[:3, :3].T.tolist(),
              "space origin": lps_affine[:3, 3].tolist(), "encoding": "gzip"}
    nrrd.write(str(path), values, header, detached_header=detached)
    return path
