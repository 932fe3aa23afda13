"""The placement rules (volume/orientation.py) and the checks every scan passes (detect.py), bpy-free."""

import itertools

import numpy as np
import pytest

from mida_paint.volume import orientation
from mida_paint.volume.importers import Scan, ScanImportError, detect


def rotation(rng, max_degrees):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    t = np.radians(rng.uniform(-max_degrees, max_degrees))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


@pytest.mark.parametrize("perm, flips", [(p, f) for p in itertools.permutations(range(3))
                                          for f in ((0, 0, 0), (1, 0, 1), (1, 1, 1))])
def test_reorient_keeps_every_voxel_in_place_and_aligns_axes(perm, flips):
    rng = np.random.default_rng(hash((perm, flips)) % 2**32)
    values = rng.random((5, 6, 7)).astype(np.float32)       # all distinct: each voxel identifiable
    axes = np.eye(3)[:, perm] * np.where(flips, -1.0, 1.0)
    affine = np.eye(4)
    affine[:3, :3] = rotation(rng, 30.0) @ axes @ np.diag(rng.uniform(0.5, 3.0, 3))
    affine[:3, 3] = rng.uniform(-200, 200, 3)
    view, new_affine = orientation.reorient(values, affine)
    assert np.shares_memory(view, values)                   # a view, no copy
    # the voxel with a given value is at the same patient position before and after
    for index in itertools.product(*(range(n) for n in view.shape)):
        old = np.argwhere(values == view[index])[0]
        np.testing.assert_allclose(new_affine @ np.array([*index, 1.0]), affine @ np.array([*old, 1.0]),
                                   atol=1e-9)
    # new axis a points along +a (within the 30 degree tilt)
    directions = new_affine[:3, :3] / np.linalg.norm(new_affine[:3, :3], axis=0)
    assert np.all(np.diag(directions) > np.cos(np.radians(31.0)))
    assert np.linalg.det(new_affine[:3, :3]) > 0


def test_object_matrix_centres_on_the_target_or_keeps_the_scanner_position():
    affine = np.diag([0.5, 0.5, 2.0, 1.0])
    affine[:3, 3] = (-100.0, 40.0, -900.0)
    shape = (11, 21, 31)
    centre = orientation.patient_centre(affine, shape)
    np.testing.assert_allclose(centre, (-97.5, 45.0, -870.0))
    m = orientation.object_matrix(affine, shape, 0.01, keep_position=False, target=(1.0, 2.0, 3.0))
    np.testing.assert_allclose(m @ np.append(centre, 1.0), (1.0, 2.0, 3.0, 1.0))
    m = orientation.object_matrix(affine, shape, 0.001, keep_position=True)
    np.testing.assert_allclose(m @ np.array([10.0, -20.0, 30.0, 1.0]), (0.01, -0.02, 0.03, 1.0))


def test_format_detection(tmp_path):
    for name, fmt in (("a.nii.gz", detect.NIFTI), ("a.NII", detect.NIFTI), ("b.nhdr", detect.NRRD),
                      ("c.mha", detect.METAIMAGE), ("d.tif", detect.TIFF), ("e.raw", detect.RAW)):
        (tmp_path / name).write_bytes(b"\0" * 200)
        assert detect.detect_format(str(tmp_path / name)) == fmt, name
    dicom = tmp_path / "IM0001"
    dicom.write_bytes(b"\0" * 128 + b"DICM" + b"\0" * 100)
    assert detect.detect_format(str(dicom)) == detect.DICOM
    (tmp_path / "scan.xyz").write_bytes(b"x")
    with pytest.raises(ScanImportError, match="unknown format"):
        detect.detect_format(str(tmp_path / "scan.xyz"))
    with pytest.raises(ScanImportError, match="no such file"):
        detect.detect_format(str(tmp_path / "missing.nii"))


def test_checks_repair_a_few_nans_and_refuse_what_is_not_a_volume():
    values = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4) + 5.0
    values[1, 2, 3] = np.nan
    values[0, 0, 1] = np.inf
    scan = Scan(values, np.eye(4))
    detect.check_scan(scan)
    assert values[1, 2, 3] == 5.0 and values[0, 0, 1] == 5.0 and np.isfinite(values).all()
    assert "2 voxels" in scan.warnings[0]
    with pytest.raises(ScanImportError, match="no finite values"):
        detect.check_scan(Scan(np.full((3, 3, 3), np.nan, np.float32), np.eye(4)))
    with pytest.raises(ScanImportError, match="single image is not a volume"):
        detect.check_scan(Scan(np.zeros((8, 8, 1), np.float32), np.eye(4)))
    with pytest.raises(ScanImportError, match="degenerate"):
        detect.check_scan(Scan(np.zeros((4, 4, 4), np.float32), np.diag([1.0, 1.0, 0.0, 1.0])))
