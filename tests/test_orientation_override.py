"""The orientation override (volume/orientation.py parse_override/apply_override, applied by
detect.read_scan for every format), the import dialog's Orientation and Allow External Files
options, and the Series menu on hostile folders.

Truth is independent of the code under test: files are written by pynrrd, nibabel, pydicom,
tifffile and numpy, and where a marked voxel must land is computed from the letters' meaning
(L = +x, P = +y, S = +z in LPS) and the file's own geometry."""

import itertools
import os
import subprocess
import time
import types

import numpy as np
import pytest

import helpers
import scan_files
from conftest import ROOT
from mida_paint.volume import orientation, vdb
from mida_paint.volume.importers import RawLayout, ReadOptions, ScanImportError, detect

LPS_OF = {"L": (1, 0, 0), "R": (-1, 0, 0), "P": (0, 1, 0), "A": (0, -1, 0), "S": (0, 0, 1), "I": (0, 0, -1)}
ALL_CODES = ["".join(c) for pairs in itertools.permutations(("LR", "PA", "SI"))
             for c in itertools.product(*pairs)]


def patient(matrix, index):
    return (np.asarray(matrix) @ np.array([*index, 1.0]))[:3]


def marked(shape=(6, 5, 4), mark=(4, 1, 3)):
    """int16 voxels with one bright voxel at `mark`, the rest distinct low values."""
    values = (np.arange(np.prod(shape)).reshape(shape) % 97).astype(np.int16)
    values[mark] = 3000
    return values, mark


def brightest(scan):
    return tuple(int(n) for n in np.unravel_index(np.argmax(scan.values), scan.shape))


def write_plain_nrrd(path, values, space, directions, origin):
    import nrrd
    nrrd.write(str(path), values, {"space": space, "space directions": np.asarray(directions).T.tolist(),
                                   "space origin": list(origin), "encoding": "raw"})
    return str(path)


# -- the spec -------------------------------------------------------------------

def test_every_valid_spec_parses_to_one_axis_each():
    assert len(ALL_CODES) == 48
    for code in ALL_CODES:
        for spelled in (code, code.lower(), f"  {code}\n"):
            axes = orientation.parse_override(spelled)
            assert [tuple(s * np.eye(3, dtype=int)[a]) for a, s in axes] == [LPS_OF[c] for c in code], spelled
    assert orientation.parse_override("") is None and orientation.parse_override("  ") is None
    assert orientation.parse_override(None) is None


@pytest.mark.parametrize("spec", ["LP", "LPSI", "LLS", "LRS", "PAS", "SIL", "XYZ", "L P S", "L,P,S", "+x+y+z",
                                  "flip-k", "\x00PS", "\uff2c\uff30\uff33", "A" * 5000, 3, b"LPS"])
def test_malformed_spec_is_one_line_that_echoes_nothing_long(spec):
    with pytest.raises(ScanImportError) as info:
        orientation.parse_override(spec)
    message = str(info.value)
    assert message.startswith("orientation override") and "\n" not in message
    assert "one each of L/R, P/A and S/I" in message
    assert len(message) < 200 and "\x00" not in message and "AAAAAAAA" not in message


def test_malformed_spec_is_refused_before_any_file_is_read(tmp_path, monkeypatch):
    opened = []
    monkeypatch.setattr(detect, "reader", lambda fmt: opened.append(fmt))
    with pytest.raises(ScanImportError, match="orientation override 'LPX'"):
        detect.read_scan(str(tmp_path / "missing.nrrd"), ReadOptions(orientation="LPX"))
    assert opened == []


# -- closed forms ---------------------------------------------------------------

@pytest.fixture(scope="module")
def scanner_nrrd(tmp_path_factory):
    """An axis-aligned NRRD in a non-anatomical space (taken as LPS), anisotropic, off-origin."""
    values, mark = marked()
    spacing, origin = np.array([0.7, 1.3, 2.5]), np.array([-40.0, 12.0, 300.0])
    path = write_plain_nrrd(tmp_path_factory.mktemp("scanner") / "s.nrrd", values, "scanner-xyz",
                            np.diag(spacing), origin)
    return path, values.shape, mark, spacing, origin


@pytest.mark.parametrize("code", ALL_CODES)
def test_each_override_puts_the_marked_voxel_where_the_letters_say(scanner_nrrd, code):
    """Flips (LPI, RPS), permutations (SLP, PLS) and declaring the space (RAS for a file whose
    x, y, z are RAS) alike: index axis a points to letter a, with the file's spacing, about
    the volume's centre."""
    path, shape, mark, spacing, origin = scanner_nrrd
    centre = origin + spacing * (np.array(shape) - 1) / 2
    scan = detect.read_scan(path, ReadOptions(orientation=code))
    assert brightest(scan) == mark, "the voxels are not moved, only their geometry"
    np.testing.assert_allclose(patient(scan.index_to_patient, mark),
                               letters_position(code, spacing, centre, shape, mark), atol=1e-9)
    np.testing.assert_allclose(scan.spacing, spacing)
    np.testing.assert_allclose(orientation.patient_centre(scan.index_to_patient, shape), centre, atol=1e-9)
    note = [w for w in scan.warnings if w.startswith("orientation override")]
    assert len(note) == 1 and code in note[0]
    if code == "LPS":
        assert "nothing was changed" in note[0]
    else:
        assert "(the file had LPS: left, posterior, superior)" in note[0]


@pytest.mark.parametrize("code, mirror", [
    ("LPI", np.diag([1.0, 1.0, -1.0])),                             # flip k: mirror superior-inferior
    ("RAS", np.diag([-1.0, -1.0, 1.0])),                            # declare RAS: mirror x and y
    ("PLS", np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, 1]])),         # swap i and j: swap x and y
    ("SPL", np.array([[0.0, 0, 1], [0, 1, 0], [1, 0, 0]])),         # swap i and k
])
def test_override_of_a_tilted_scan_keeps_the_tilt(tmp_path, code, mirror):
    """A 20-degree oblique LPS stack (pynrrd): the override is a swap/mirror of patient axes about
    the centre, so the tilt and spacing are kept and the nearest axis codes become the spec."""
    values, mark = marked()
    affine = scan_files.oblique_affine()
    path = scan_files.write_nrrd(tmp_path / "tilted.nhdr", values, affine)
    plain = detect.read_scan(str(path))
    scan = detect.read_scan(str(path), ReadOptions(orientation=code))
    centre = orientation.patient_centre(affine, values.shape)
    np.testing.assert_allclose(patient(plain.index_to_patient, mark), patient(affine, mark), atol=1e-6)
    np.testing.assert_allclose(patient(scan.index_to_patient, mark),
                               centre + mirror @ (patient(affine, mark) - centre), atol=1e-6)
    assert orientation.axis_codes(scan.index_to_patient) == code
    np.testing.assert_allclose(scan.spacing, plain.spacing, rtol=1e-9)


def letters_position(code, spacing, centre, shape, index):
    """Where `code` puts voxel `index` of an axis-aligned volume: index axis a along letter a."""
    return centre + sum(np.array(LPS_OF[c]) * spacing[a] * (index[a] - (shape[a] - 1) / 2)
                        for a, c in enumerate(code))


def test_override_applies_to_every_format(tmp_path):
    """DICOM, NIfTI (stored with i reversed), NRRD, MetaImage, TIFF and raw: with the override
    LPI the marked voxel lands where the letters put it about the file's centre, whatever the
    reader and whatever the file's own axes were (spacing: the file's, 1 mm for this TIFF)."""
    import tifffile
    values, mark = marked()
    spacing = np.array([0.8, 0.9, 2.0])
    affine = np.diag([*spacing, 1.0])
    (tmp_path / "stack.raw").write_bytes(np.asfortranarray(values).tobytes(order="F"))
    tifffile.imwrite(tmp_path / "stack.tif", np.ascontiguousarray(values.transpose(2, 1, 0)), photometric="minisblack")
    (tmp_path / "m.mhd").write_text(f"NDims = 3\nDimSize = {' '.join(map(str, values.shape))}\n"
                                    "ElementType = MET_SHORT\nElementSpacing = 0.8 0.9 2\n"
                                    "ElementDataFile = stack.raw\n")
    sources = {
        "dicom": (str(scan_files.write_dicom_series(tmp_path / "dicom", values, affine)), {}),
        "nifti": (str(scan_files.write_nifti(tmp_path / "a.nii.gz", values, affine)), {}),
        "nrrd": (str(scan_files.write_nrrd(tmp_path / "a.nhdr", values, affine)), {}),
        "metaimage": (str(tmp_path / "m.mhd"), {}),
        "tiff": (str(tmp_path / "stack.tif"), {}),
        "raw": (str(tmp_path / "stack.raw"), {"raw": RawLayout(values.shape, "int16", "little", tuple(spacing))}),
    }
    for name, (path, extra) in sources.items():
        plain = detect.read_scan(path, ReadOptions(**extra))
        scan = detect.read_scan(path, ReadOptions(orientation="lpi", **extra))
        at = brightest(plain)
        assert brightest(scan) == at, name
        centre = orientation.patient_centre(plain.index_to_patient, plain.shape)
        np.testing.assert_allclose(patient(scan.index_to_patient, at),
                                   letters_position("LPI", plain.spacing, centre, plain.shape, at), atol=1e-5,
                                   err_msg=name)
        assert any(w.startswith("orientation override LPI") for w in scan.warnings), name


# -- the VTK head CT case ---------------------------------------------------------

def vtk_like_head(folder):
    """An NRRD like VTK's head CT: space 3D-left-handed, positive directions, and slices stored
    head first, so read as written the crown lands at the bottom (k = 0 at the lowest z)."""
    values = scan_files.phantom(shape=(10, 12, 14))
    crown, chin = (5, 6, 1), (5, 3, 12)     # top of the head in the first slices, the chin in the last
    values[crown], values[chin] = 3000, 2000
    path = write_plain_nrrd(folder / "headsq.nrrd", values, "3D-left-handed", np.diag([0.9, 0.9, 2.0]),
                            (0.0, 0.0, 0.0))
    return path, crown, chin


def test_vtk_like_head_is_upright_with_the_override_and_its_vdb_agrees(tmp_path, addon):
    path, crown, chin = vtk_like_head(tmp_path)
    plain = detect.read_scan(path)
    assert patient(plain.index_to_patient, crown)[2] < patient(plain.index_to_patient, chin)[2], "the bug"
    assert any("3d-left-handed" in w.lower() for w in plain.warnings)
    scan = detect.read_scan(path, ReadOptions(orientation="LPI"))
    top, bottom = patient(scan.index_to_patient, crown), patient(scan.index_to_patient, chin)
    assert top[2] - bottom[2] == pytest.approx(2.0 * (chin[2] - crown[2])), "superior is +Z"
    np.testing.assert_allclose(top[:2] - bottom[:2], patient(plain.index_to_patient, crown)[:2]
                               - patient(plain.index_to_patient, chin)[:2], atol=1e-9)
    assert np.linalg.det(scan.index_to_patient[:3, :3]) < 0, "the override made the matrix left-handed"
    # the VDB is still right-handed (grid_axes reverses a slab order) and puts each voxel where the scan does
    out = tmp_path / "head.vdb"
    vdb.write_scan(helpers.openvdb(), str(out), scan, "ct")
    grid = vdb.read_dense(helpers.openvdb(), str(out), "ct")
    assert np.linalg.det(grid.index_to_object[:3, :3]) > 0
    for value, where in ((3000, top), (2000, bottom)):
        index = np.argwhere(grid.values == value)[0]
        np.testing.assert_allclose(patient(grid.index_to_object, index), where, atol=1e-6)


# -- the import dialog -------------------------------------------------------------

def scene_state():
    import bpy
    return sorted(o.name for o in bpy.data.objects), sorted(v.name for v in bpy.data.volumes)


def world_of(obj, value):
    import bpy
    grid = vdb.read_dense(helpers.openvdb(), bpy.path.abspath(obj.data.filepath), obj.data.mida.grid_name)
    index = np.argwhere(grid.values == value)[0]
    return (np.array(obj.matrix_world) @ grid.index_to_object @ np.array([*index, 1.0]))[:3]


def test_operator_imports_with_the_override_and_passes_both_options(empty_scene, tmp_path, monkeypatch):
    import bpy
    from mida_paint.volume import importing
    path, crown, chin = vtk_like_head(tmp_path)
    seen = []

    class Recorded(importing.ImportJob):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            seen.append(self.options)
    monkeypatch.setattr(importing, "ImportJob", Recorded)
    assert bpy.ops.mida.import_volume(filepath=path, output_dir=str(tmp_path / "out")) == {'FINISHED'}
    upside_down = bpy.context.active_object
    assert world_of(upside_down, 3000)[2] < world_of(upside_down, 2000)[2]
    assert bpy.ops.mida.import_volume(filepath=path, output_dir=str(tmp_path / "out"), orientation="LPI",
                                      allow_external_files=True) == {'FINISHED'}
    upright = bpy.context.active_object
    assert upright != upside_down and upright.data.filepath.endswith("headsq_001.vdb")
    assert world_of(upright, 3000)[2] - world_of(upright, 2000)[2] == pytest.approx(0.001 * 2.0 * 11)
    assert [(o.orientation, o.allow_external_files) for o in seen] == [("", False), ("LPI", True)]


@pytest.mark.parametrize("if_exists", ['RENAME', 'ERROR'])
def test_a_name_taken_while_the_dialog_job_runs_is_never_replaced(empty_scene, tmp_path, monkeypatch, if_exists):
    """Two UI import jobs given the same numbered name: the other job's file appears after this
    one was prepared; the mode reaches the job, which then takes the next free number or fails."""
    import bpy
    from mida_paint.volume import importing
    path, _crown, _chin = vtk_like_head(tmp_path)
    out = tmp_path / "out"
    planted = []

    class OtherJobFinishesFirst(importing.ImportJob):
        def run(self):
            planted.append((str(self.out_path), self.if_exists))
            os.makedirs(os.path.dirname(self.out_path), exist_ok=True)   # the other job made the folder
            with open(self.out_path, "xb") as other:
                other.write(b"the other job's scan")
            return super().run()
    monkeypatch.setattr(importing, "ImportJob", OtherJobFinishesFirst)
    if if_exists == 'RENAME':
        assert bpy.ops.mida.import_volume(filepath=path, output_dir=str(out), if_exists=if_exists) == {'FINISHED'}
        assert bpy.path.abspath(bpy.context.active_object.data.filepath) == str(out / "headsq_001.vdb")
    else:
        before = scene_state()
        with pytest.raises(RuntimeError, match="exists"):
            bpy.ops.mida.import_volume(filepath=path, output_dir=str(out), if_exists=if_exists)
        assert scene_state() == before
    assert planted == [(str(out / "headsq.vdb"), if_exists)]
    assert (out / "headsq.vdb").read_bytes() == b"the other job's scan"
    assert sorted(os.listdir(out)) == ["headsq.vdb"] + (["headsq_001.vdb"] if if_exists == 'RENAME' else [])


def test_allow_external_files_lets_a_header_reach_a_sibling_folder(empty_scene, tmp_path):
    import bpy
    values, mark = marked()
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "v.raw").write_bytes(np.asfortranarray(values).tobytes(order="F"))
    (tmp_path / "headers").mkdir()
    header = tmp_path / "headers" / "v.nhdr"
    header.write_text(f"NRRD0004\ntype: int16\ndimension: 3\nsizes: {' '.join(map(str, values.shape))}\n"
                      "endian: little\nencoding: raw\nspace: left-posterior-superior\n"
                      "space directions: (1,0,0) (0,1,0) (0,0,1)\ndata file: ../data/v.raw\n")
    assert bpy.ops.mida.import_volume(filepath=str(header), output_dir=str(tmp_path / "out"),
                                      allow_external_files=True) == {'FINISHED'}
    assert bpy.context.active_object.type == 'VOLUME'


@pytest.mark.parametrize("spec", ["LPX", "LLS", "A" * 300])
def test_malformed_override_changes_nothing_and_says_one_line(empty_scene, tmp_path, spec):
    import bpy
    path, _crown, _chin = vtk_like_head(tmp_path)
    before, files = scene_state(), sorted(os.listdir(tmp_path))
    with pytest.raises(RuntimeError) as info:
        bpy.ops.mida.import_volume(filepath=path, output_dir=str(tmp_path / "new" / "vdbs"), orientation=spec)
    message = str(info.value).strip()
    assert "orientation override" in message and "Traceback" not in message
    assert message.count("\n") == 0 and "A" * 20 not in message, message
    assert scene_state() == before
    assert sorted(os.listdir(tmp_path)) == files, "the VDB folder was not created"


def test_command_line_refuses_a_malformed_override_with_one_line(tmp_path):
    path, _crown, _chin = vtk_like_head(tmp_path)
    files = sorted(os.listdir(tmp_path))
    proc = subprocess.run([os.path.join(ROOT, "mida"), "import", path, "-o", str(tmp_path / "h.vdb"),
                           "--orientation", "UP"], capture_output=True, text=True, timeout=300)
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert [line for line in lines if "orientation override" in line] == lines[-1:], lines
    assert sorted(os.listdir(tmp_path)) == files


# -- the Series menu --------------------------------------------------------------

def series_menu(path):
    from mida_paint.operators import import_ops
    import_ops._series_menu["key"] = None
    folder = str(path) if os.path.isdir(path) else ""
    return import_ops._series_items(types.SimpleNamespace(filepath=str(path), directory=folder, files=(), allow_external_files=False), None)


def test_series_menu_lists_a_dicom_folder(addon, tmp_path):
    folder = scan_files.write_dicom_series(tmp_path / "series", scan_files.phantom((6, 5, 4)), np.eye(4))
    items = series_menu(folder)
    assert [i[0] for i in items][:1] == ["DEFAULT"] and len(items) == 2
    assert "(6 x 5 x 4)" in items[1][1]      # columns x rows x slices, the import's [i, j, k]


@pytest.mark.parametrize("case", ["garbage_dicom", "frames_2_31", "missing", "nul_in_path", "huge_folder", "slow",
                                  "raises", "hostile_description"])
def test_series_menu_never_raises_and_stays_quick(addon, tmp_path, monkeypatch, case):
    from mida_paint.operators import import_ops
    from mida_paint.volume.importers import dicom
    path = tmp_path / "scan"
    if case == "garbage_dicom":
        path.mkdir()
        (path / "IM1").write_bytes(b"\0" * 128 + b"DICM" + os.urandom(3000))
        (path / "IM2").write_bytes(b"\0" * 128 + b"DICM" + b"\xff" * 64)
    elif case == "frames_2_31":     # a header asking for a 2^31-frame (128 GiB) volume
        from pydicom.uid import generate_uid
        path.mkdir()
        ds = scan_files.dicom_dataset(8, 8, generate_uid())
        ds.SOPInstanceUID = ds.file_meta.MediaStorageSOPInstanceUID = generate_uid()
        ds.NumberOfFrames = 2**31 - 1
        ds.ImageOrientationPatient, ds.ImagePositionPatient, ds.PixelSpacing = [1, 0, 0, 0, 1, 0], [0, 0, 0], [1, 1]
        ds.PixelData = b"\0" * 128
        ds.save_as(path / "IM1", enforce_file_format=True)
    elif case == "nul_in_path":
        path = tmp_path / "sc\0an"
    elif case == "huge_folder":
        path.mkdir()
        for n in range(import_ops.SERIES_FILE_LIMIT + 1):
            (path / f"f{n}").touch()
    elif case in ("slow", "raises", "hostile_description"):
        scan_files.write_dicom_series(path, scan_files.phantom((6, 5, 4)), np.eye(4))
        if case == "slow":
            monkeypatch.setattr(import_ops, "SERIES_SECONDS", 0.0)
        elif case == "raises":
            def broken(*args, **kwargs):
                raise MemoryError()
            monkeypatch.setattr(dicom, "list_series", broken)
        else:
            real = dicom.list_series
            monkeypatch.setattr(dicom, "list_series", lambda *a: [
                s.__class__(**{**s.__dict__, "description": "x\x00\x1b[2J" * 50}) for s in real(*a)] + [
                s.__class__(**{**s.__dict__, "uid": "DEFAULT"}) for s in real(*a)])
    start = time.monotonic()
    items = series_menu(path)
    assert time.monotonic() - start < 5.0
    assert items[0][0] == "DEFAULT" and len({i[0] for i in items}) == len(items)
    if case == "hostile_description":
        assert len(items) == 2 and items[1][1].isprintable() and len(items[1][1]) <= 80
    else:
        assert len(items) == 1
    if case in ("huge_folder", "slow"):
        assert "too big to list" in items[0][2]
