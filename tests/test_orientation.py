"""The placement rules (volume/orientation.py) and the checks every scan passes (detect.py), bpy-free."""

import itertools

import numpy as np
import pytest

from mida_paint.volume import orientation
from mida_paint.volume.importers import Scan, ScanImportError, detect, streams


def rotation(rng, max_degrees):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    t = np.radians(rng.uniform(-max_degrees, max_degrees))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


@pytest.mark.parametrize("perm, flips", [(p, f) for p in itertools.permutations(range(3))
                                          for f in ((0, 0, 0), (1, 0, 1), (1, 1, 1), (0, 1, 0))])
def test_memory_order_keeps_every_voxel_in_place(perm, flips):
    """A scan whose [i, j, k] array lies in memory in any axis order, any axes reversed,
    with an oblique, anisotropic geometry: memory_order gives the C-contiguous buffer
    itself (a view) and a transform that keeps every voxel at its patient position."""
    rng = np.random.default_rng(hash((perm, flips)) % 2**32)
    buffer = rng.random((5, 6, 7)).astype(np.float32)       # all distinct: each voxel identifiable
    values = np.transpose(buffer, np.argsort(perm))          # [i, j, k] axis perm[a] is buffer axis a
    values = values[tuple(slice(None, None, -1) if f else slice(None) for f in flips)]
    axes = np.eye(3)[:, perm] * np.where(flips, -1.0, 1.0)
    affine = np.eye(4)
    affine[:3, :3] = rotation(rng, 30.0) @ axes @ np.diag(rng.uniform(0.5, 3.0, 3))
    affine[:3, 3] = rng.uniform(-200, 200, 3)
    view, new_affine = orientation.memory_order(values, affine)
    assert np.shares_memory(view, buffer) and view.flags.c_contiguous
    assert np.array_equal(view, buffer)
    # the voxel with a given value is at the same patient position before and after
    for index in itertools.product(*(range(n) for n in view.shape)):
        old = np.argwhere(values == view[index])[0]
        np.testing.assert_allclose(new_affine @ np.array([*index, 1.0]), affine @ np.array([*old, 1.0]),
                                   atol=1e-9)
    # the box's centre, which object_matrix puts at the cursor, is the same point
    np.testing.assert_allclose(orientation.patient_centre(new_affine, view.shape),
                               orientation.patient_centre(affine, values.shape), atol=1e-9)


def test_memory_order_of_a_c_order_array_is_the_array_itself():
    values = np.zeros((4, 5, 6), np.float32)
    affine = np.diag([0.5, 0.7, 2.0, 1.0])
    view, new_affine = orientation.memory_order(values, affine)
    assert view.shape == values.shape and view.strides == values.strides and np.shares_memory(view, values)
    np.testing.assert_array_equal(new_affine, affine)
    # a slice-major DICOM volume: the grid's x axis is k
    view, new_affine = orientation.memory_order(np.zeros((3, 5, 4), np.float32).transpose(2, 1, 0), affine)
    assert view.shape == (3, 5, 4) and view.flags.c_contiguous
    np.testing.assert_array_equal(new_affine[:3, :3], np.diag([0.5, 0.7, 2.0])[:, ::-1])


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


def test_checks_and_statistics_work_in_place_on_any_memory_layout():
    """A slice-major [i, j, k] view (DICOM's buffer): the non-finite repair writes into the
    reader's buffer, not into a copy, and the percentiles read it without a full copy;
    a layout no flat view describes (a strided slice) is repaired plane by plane."""
    from mida_paint.volume import stats
    buffer = np.arange(3 * 4 * 5, dtype=np.float32).reshape(3, 4, 5) + 1.0
    buffer[1, 2, 3] = np.nan
    scan = Scan(buffer.transpose(2, 1, 0), np.diag([0.5, 0.5, 2.0, 1.0]))
    detect.check_scan(scan)
    assert np.isfinite(buffer).all() and buffer[1, 2, 3] == 1.0
    assert scan.warnings and "1 voxels" in scan.warnings[0]
    assert np.shares_memory(np.ravel(scan.values, order="K"), buffer)      # what both of them read
    lo, hi = stats.default_range(scan.values)
    assert (lo, hi) == pytest.approx(tuple(np.percentile(buffer, (2.0, 99.5))))

    big = np.ones((6, 8, 10), np.float32)
    strided = big[::2, :, ::3]
    strided[1, 2, 3] = np.inf
    scan = Scan(strided, np.eye(4))
    streams.replace_non_finite(scan)
    assert big[2, 2, 9] == 1.0 and np.isfinite(big).all()
