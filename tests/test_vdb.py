"""VDB reading against files written by the openvdb library itself."""

import numpy as np
import pytest

import helpers
from mida_paint.volume import vdb, stats


@pytest.fixture
def ovdb(addon):
    return helpers.openvdb()


def test_float_grid_roundtrip_with_transform(ovdb, tmp_path):
    values = np.random.default_rng(0).random((16, 24, 8)).astype(np.float32) + 0.5
    path = helpers.write_vdb(tmp_path / "a.vdb", values, voxel_size=(0.7, 0.7, 2.5), origin=(1.0, 2.0, 3.0))
    dense = vdb.read_dense(ovdb, str(path))
    assert dense.name == "density"
    assert dense.shape == values.shape
    assert np.array_equal(dense.values, values)
    assert np.allclose(dense.index_to_object[:3, :3], np.diag([0.7, 0.7, 2.5]))
    assert np.allclose(dense.index_to_object[:3, 3], (1.0, 2.0, 3.0))
    assert dense.value_min == pytest.approx(values.min()) and dense.value_max == pytest.approx(values.max())


def test_grid_written_by_openvdb_directly_with_offset_and_rotation(ovdb, tmp_path):
    """A grid whose active voxels start at a negative index, with a rotated transform."""
    grid = ovdb.FloatGrid()
    grid.name = "ct"
    values = np.arange(8 * 8 * 8, dtype=np.float32).reshape(8, 8, 8) + 1.0
    grid.copyFromArray(values, ijk=(-8, 0, 16))
    m = np.eye(4)
    c, s = np.cos(0.5), np.sin(0.5)
    m[:3, :3] = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) * 0.5   # openvdb row-vector convention
    m[3, :3] = (10.0, 0.0, -1.0)
    grid.transform = ovdb.createLinearTransform(m.tolist())
    path = str(tmp_path / "rot.vdb")
    ovdb.write(path, grids=[grid])
    dense = vdb.read_dense(ovdb, path)
    assert dense.shape == (8, 8, 8)
    assert np.array_equal(dense.values, values)
    # voxel (i, j, k) of the dense array is index (-8 + i, j, 16 + k) of the grid
    for ijk in [(0, 0, 0), (3, 5, 7)]:
        index = np.array(ijk) + (-8, 0, 16)
        world = np.array(grid.transform.indexToWorld(tuple(float(x) for x in index)))
        assert np.allclose((dense.index_to_object @ np.append(ijk, 1.0))[:3], world)


def test_half_and_double_grids(ovdb, tmp_path):
    values = (np.random.default_rng(1).random((8, 8, 8)) * 3000 - 1000).astype(np.float32)
    half = helpers.write_vdb(tmp_path / "h.vdb", values, save_as_half=True)
    dense = vdb.read_dense(ovdb, str(half))
    assert np.allclose(dense.values, values.astype(np.float16), atol=1e-6)
    grid = ovdb.DoubleGrid()
    grid.copyFromArray(values.astype(np.float64) + 0.25)
    grid.name = "dbl"
    ovdb.write(str(tmp_path / "d.vdb"), grids=[grid])
    dense = vdb.read_dense(ovdb, str(tmp_path / "d.vdb"))
    assert dense.values.dtype == np.float32
    assert np.allclose(dense.values, values + 0.25, atol=1e-3)


def test_grid_choice_by_name_and_first_scalar(ovdb, tmp_path):
    vec = ovdb.Vec3SGrid()
    vec.copyFromArray(np.ones((4, 4, 4, 3), np.float32))
    vec.name = "velocity"
    a, b = ovdb.FloatGrid(), ovdb.FloatGrid()
    a.copyFromArray(np.full((4, 4, 4), 1.0, np.float32))
    b.copyFromArray(np.full((4, 4, 4), 2.0, np.float32))
    a.name, b.name = "density", "temperature"
    path = str(tmp_path / "multi.vdb")
    ovdb.write(path, grids=[vec, a, b])
    assert vdb.read_dense(ovdb, path).name == "density"
    assert vdb.read_dense(ovdb, path, "temperature").values.max() == 2.0
    with pytest.raises(vdb.VolumeLoadError, match="'velocity' holds vec3s values; MIDA renders grids of one number a voxel"):
        vdb.read_dense(ovdb, path, "velocity")
    with pytest.raises(vdb.VolumeLoadError, match="no grid named 'pressure'"):
        vdb.read_dense(ovdb, path, "pressure")


def test_failed_write_leaves_no_file(ovdb, tmp_path):
    target = tmp_path / "missing_dir" / "out.vdb"
    with pytest.raises(Exception):
        vdb.write_dense(ovdb, str(target), np.ones((4, 4, 4), np.float32))
    assert not target.exists() and not (tmp_path / "missing_dir").exists()


def test_default_range_percentiles():
    rng = np.random.default_rng(4)
    ct = np.concatenate([rng.normal(-1000, 20, 9000), rng.normal(40, 10, 800), rng.normal(1200, 80, 200)])
    lo, hi = stats.default_range(ct.astype(np.float32))
    # the low end past the air peak (N(-1000, 20)): no haze box; soft tissue and bone stay in
    assert -1000 + 3 * 20 < lo < 40 - 3 * 10
    assert hi == pytest.approx(np.percentile(ct, 99.5), abs=1.0)
    # a background of one exact value over most of the grid (masked MR) is left out
    masked = np.concatenate([np.zeros(9000), np.linspace(50, 250, 1000)]).astype(np.float32)
    lo, hi = stats.default_range(masked)
    assert lo == pytest.approx(np.percentile(np.linspace(50, 250, 1000), 2.0), rel=1e-3)
    assert hi == pytest.approx(np.percentile(np.linspace(50, 250, 1000), 99.5), rel=1e-3)
    assert stats.default_range(np.zeros(10, np.float32)) == (0.0, 1.0)


@pytest.mark.parametrize("layout", ["slice_major", "c_order", "reversed"])
def test_write_scan_writes_memory_order_and_keeps_patient_positions(ovdb, tmp_path, monkeypatch, layout):
    """write_scan puts the VDB's index axes in the voxels' memory order: every slab openvdb
    copies from is a piece of the reader's buffer itself (no copy), and the grid transform
    maps each voxel to the patient position the scan gives it (oblique, anisotropic)."""
    from mida_paint.volume.importers import Scan
    rng = np.random.default_rng(7)
    buffer = (rng.random((12, 10, 40)) * 1000).astype(np.float32) + 1.0   # all distinct
    values = {"slice_major": buffer.transpose(2, 1, 0), "c_order": buffer,
              "reversed": buffer[::-1, :, ::-1]}[layout]                   # [i, j, k] views
    affine = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    affine[:3, :3] = np.array([[c, -s, 0.1], [s, c, 0.0], [0.0, 0.2, 1.0]]) @ np.diag([0.7, 0.8, 2.5])
    affine[:3, 3] = (-120.0, 30.0, 400.0)
    scan = Scan(values, affine, modality="CT", units="HU", source="x")
    slabs = []
    real = vdb.write_grid

    def spy(openvdb, path, vals, *args, **kwargs):
        class Grid:             # records what reaches copyFromArray, then delegates
            def __init__(self, background):
                self.grid = ovdb.FloatGrid(background)

            def copyFromArray(self, arr, **kw):
                slabs.append(np.shares_memory(arr, buffer))
                self.grid.copyFromArray(arr, **kw)

            def __getattr__(self, name):
                return getattr(self.grid, name)

            def __setitem__(self, key, value):
                self.grid[key] = value

            def __setattr__(self, name, value):
                if name == "grid":
                    object.__setattr__(self, name, value)
                else:
                    setattr(self.grid, name, value)

        class Module:
            FloatGrid = Grid
            createLinearTransform = staticmethod(ovdb.createLinearTransform)
            readAllGridMetadata = staticmethod(ovdb.readAllGridMetadata)    # the writer's read-back
            read = staticmethod(ovdb.read)

            @staticmethod
            def write(p, grids):
                ovdb.write(p, grids=[g.grid for g in grids])
        return real(Module, path, vals, *args, **kwargs)

    monkeypatch.setattr(vdb, "write_grid", spy)
    path = str(tmp_path / "scan.vdb")
    vdb.write_scan(ovdb, path, scan, background=0.0)
    from mida_paint.volume import orientation
    _, stored = orientation.memory_order(values, affine)
    # slabs are the buffer itself, unless the slowest axis is reversed to keep the grid right-handed
    assert slabs and all(slabs) == (np.linalg.det(stored[:3, :3]) > 0)
    dense = vdb.read_dense(ovdb, path)
    assert np.linalg.det(dense.index_to_object[:3, :3]) > 0
    # the grid's axes are the buffer's: its x axis is the scan's k for a slice-major buffer
    first = {"slice_major": 2, "c_order": 0, "reversed": 0}[layout]
    np.testing.assert_allclose(np.abs(dense.index_to_object[:3, 0]), np.abs(affine[:3, first]), atol=1e-6)
    index = np.indices(dense.shape).reshape(3, -1)
    patient = dense.index_to_object @ np.vstack([index, np.ones(index.shape[1])])
    source = np.rint(np.linalg.solve(affine, patient)[:3]).astype(int)
    np.testing.assert_allclose(affine @ np.vstack([source, np.ones(source.shape[1])]), patient, atol=1e-6)
    inside = np.all((source >= 0) & (source < np.array(values.shape)[:, None]), axis=0)
    assert inside.sum() == values.size
    np.testing.assert_array_equal(dense.values.reshape(-1)[inside], values[tuple(source[:, inside])])


def _two_grid_file(ovdb, path):
    rng = np.random.default_rng(7)
    grids = []
    for name, n in (("density", 20), ("mask", 9)):
        grid = ovdb.FloatGrid()
        grid.copyFromArray(rng.random((n, n, n), dtype=np.float32))
        grid.name = name
        grids.append(grid)
    ovdb.write(str(path), grids=grids, metadata={"creator": "test"})
    return path.read_bytes()


def test_check_complete_accepts_whole_files_and_refuses_every_cut(ovdb, tmp_path):
    """The grid offsets openvdb writes say where each grid ends: a file cut anywhere (as a
    full disk leaves it, with openvdb reporting nothing) is refused, without reading voxels."""
    path = tmp_path / "two.vdb"
    data = _two_grid_file(ovdb, path)
    vdb.check_complete(str(path))
    cuts = sorted({1, 11, 60, 140, len(data) // 3, len(data) // 2, len(data) - 100, len(data) - 1})
    for cut in cuts:
        path.write_bytes(data[:cut])
        with pytest.raises(vdb.VolumeLoadError):
            vdb.check_complete(str(path))
    path.write_bytes(data + b"\0" * 16)          # trailing bytes: not what openvdb wrote
    with pytest.raises(vdb.VolumeLoadError, match="the grids end at byte"):
        vdb.check_complete(str(path))
    path.write_bytes(b"NOT A VDB" + data[9:])
    with pytest.raises(vdb.VolumeLoadError, match="not a VDB"):
        vdb.check_complete(str(path))


def test_written_grid_is_verified_from_its_metadata(ovdb, tmp_path):
    """write_grid's verification compares openvdb's stored voxel count and bounding box with
    the grid written; a file whose content differs is refused and never takes the name."""
    values = np.zeros((12, 10, 8), np.float32)
    values[2:5, 3:7, 1:6] = 1.0
    path = str(tmp_path / "g.vdb")
    vdb.write_grid(ovdb, path, values, np.eye(4))
    grid = ovdb.read(path, "density")
    expected = vdb._grid_summary(grid)
    assert expected[1] == 3 * 4 * 5 and expected[2] == ((2, 3, 1), (4, 6, 5))
    vdb.verify_written(ovdb, path, expected)
    with pytest.raises(vdb.VolumeLoadError, match="active voxels"):
        vdb.verify_written(ovdb, path, (expected[0], expected[1] + 1, expected[2]))


def test_scan_metadata_carries_the_modality_and_units_of_an_import(ovdb, tmp_path):
    from mida_paint.volume.importers import Scan
    values = np.random.default_rng(2).random((8, 8, 8)).astype(np.float32) * 1000 - 500
    ct = str(tmp_path / "ct.vdb")
    vdb.write_scan(ovdb, ct, Scan(values, np.eye(4), modality="CT", units="HU", source="x"))
    assert vdb.scan_metadata(ovdb, ct) == ("CT", "HU")
    plain = str(tmp_path / "plain.vdb")
    vdb.write_scan(ovdb, plain, Scan(values, np.eye(4), source="x"))
    assert vdb.scan_metadata(ovdb, plain) == ("", "")       # written as 'unknown'
    other = str(helpers.write_vdb(tmp_path / "other.vdb", values))
    assert vdb.scan_metadata(ovdb, other) == ("", "")
    assert vdb.scan_metadata(ovdb, str(tmp_path / "missing.vdb")) == ("", "")
    grid = ovdb.FloatGrid()
    grid.copyFromArray(values)
    grid.name, grid["modality"], grid["units"] = "density", "CT\x1b[2J" * 3, "x" * 100
    ovdb.write(str(tmp_path / "odd.vdb"), grids=[grid])
    assert vdb.scan_metadata(ovdb, str(tmp_path / "odd.vdb")) == ("", "")     # not shown, nor acted on


@pytest.mark.parametrize("grid_type, dtype", [("Int32Grid", np.int32), ("Int64Grid", np.int64)])
def test_integer_grids_read_as_their_values(ovdb, tmp_path, grid_type, dtype):
    values = (np.random.default_rng(3).random((12, 10, 9)) * 4000 - 1000).astype(dtype)
    grid = getattr(ovdb, grid_type)()
    grid.copyFromArray(values)
    grid.name = "labels"
    path = str(tmp_path / "int.vdb")
    ovdb.write(path, grids=[grid])
    dense = vdb.read_dense(ovdb, path)
    box = tuple(slice(0, n) for n in values.shape)
    assert dense.name == "labels" and dense.values.dtype == np.float32
    assert np.array_equal(dense.values[box], values.astype(np.float32))
    assert (dense.value_min, dense.value_max) == (float(values.min()), float(values.max()))


def test_a_float_grid_is_chosen_before_an_integer_one(ovdb, tmp_path):
    ints, floats = ovdb.Int32Grid(), ovdb.FloatGrid()
    ints.copyFromArray(np.ones((4, 4, 4), np.int32))
    floats.copyFromArray(np.full((4, 4, 4), 2.0, np.float32))
    ints.name, floats.name = "index", "density"
    path = str(tmp_path / "two.vdb")
    ovdb.write(path, grids=[ints, floats])
    assert vdb.read_dense(ovdb, path).name == "density"
    assert vdb.read_dense(ovdb, path, "index").values.max() == 1.0


def test_grids_of_no_finite_value_and_empty_grids_say_why(ovdb, tmp_path):
    grid = ovdb.FloatGrid()
    grid.copyFromArray(np.full((12, 10, 9), np.inf, np.float32))      # the leaf padding holds 0
    grid.name = "density"
    path = str(tmp_path / "inf.vdb")
    ovdb.write(path, grids=[grid])
    with pytest.raises(vdb.VolumeLoadError, match="grid 'density' holds no finite values other than its "
                                                  "background 0$"):
        vdb.read_dense(ovdb, path)
    some = np.full((12, 10, 9), 5.0, np.float32)
    some[2, 3, 4] = np.inf
    grid = ovdb.FloatGrid()
    grid.copyFromArray(some)
    grid.name = "density"
    ovdb.write(path, grids=[grid])
    assert vdb.read_dense(ovdb, path).value_max == 5.0        # the inf voxel shown as the largest finite value
    grid = ovdb.FloatGrid(7.0)
    grid.copyFromArray(np.full((8, 8, 8), 7.0, np.float32))   # a constant scan written with its background
    grid.name = "density"
    ovdb.write(path, grids=[grid])
    with pytest.raises(vdb.VolumeLoadError, match=r"grid 'density' is empty: no active voxels \(every voxel holds "
                                                  r"its background 7\)"):
        vdb.read_dense(ovdb, path)
