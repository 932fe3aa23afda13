"""Import end to end through Blender: File > Import's operator, the window presets, the
command line, the documented placement rules, and bad input that must change nothing."""

import os
import subprocess
import sys

import numpy as np
import pytest

import helpers
import scan_files
from conftest import ROOT


def import_scan(path, **props):
    import bpy
    return bpy.ops.mida.import_volume(filepath=str(path), **props)


def imported_grid(obj):
    """(values, index -> world matrix) of an imported volume, read back with openvdb."""
    import bpy
    from mida_paint.volume import vdb
    grid = vdb.read_dense(helpers.openvdb(), bpy.path.abspath(obj.data.filepath), obj.data.mida.grid_name)
    return grid.values, np.array(obj.matrix_world) @ grid.index_to_object


def world_of_max(obj):
    values, index_to_world = imported_grid(obj)
    index = np.unravel_index(np.argmax(values), values.shape)
    return (index_to_world @ np.array([*index, 1.0]))[:3]


@pytest.fixture
def saved_blend(empty_scene, tmp_path):
    import bpy
    path = tmp_path / "project" / "scene.blend"
    path.parent.mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_same_scan_from_dicom_nifti_nrrd_lands_in_the_same_place(saved_blend, tmp_path):
    """The marked voxel (the 'nose', anterior = -y in LPS) is at the same world position whatever
    the format, and where the documented rule puts it: world = cursor + scale * (LPS - centre)."""
    import bpy
    values = scan_files.phantom()
    nose = (10, 2, 6)                       # small j: anterior along the tilted row direction
    values[nose] = 3000
    affine = scan_files.oblique_affine()
    sources = {
        "dicom": scan_files.write_dicom_series(tmp_path / "dicom" / "series", values, affine),
        "nifti": scan_files.write_nifti(tmp_path / "head.nii.gz", values, affine),
        "nrrd": scan_files.write_nrrd(tmp_path / "head.nhdr", values, affine),
    }
    bpy.context.scene.cursor.location = (1.0, 2.0, 3.0)
    scale = 0.01
    centre = (affine @ np.append((np.array(values.shape) - 1) / 2.0, 1.0))[:3]
    expected = np.array([1.0, 2.0, 3.0]) + scale * ((affine @ np.array([*nose, 1.0]))[:3] - centre)
    for name, source in sources.items():
        assert import_scan(source, units_per_mm=scale) == {'FINISHED'}, name
        obj = bpy.context.active_object
        assert obj.type == 'VOLUME' and obj.data.filepath.startswith("//"), (name, obj.data.filepath)
        np.testing.assert_allclose(world_of_max(obj), expected, atol=1e-6, err_msg=name)
        assert world_of_max(obj)[1] < 2.0 - 0.01, "the nose points towards -Y (the volume's centre is at the cursor)"


def test_dicom_values_are_hounsfield_units_everywhere(saved_blend, tmp_path):
    import bpy
    values = scan_files.phantom(seed=5)
    affine = scan_files.oblique_affine(degrees=-35.0)
    folder = scan_files.write_dicom_series(tmp_path / "ct", values, affine, slope=2.0, intercept=-1024.0)
    values = np.round((values.astype(np.float64) + 1024.0) / 2.0) * 2.0 - 1024.0   # what slope 2 can store
    assert import_scan(folder) == {'FINISHED'}
    obj = bpy.context.active_object
    assert obj.data.mida.modality == "CT" and obj.data.mida.units == "HU"
    imported, index_to_world = imported_grid(obj)
    # map every imported voxel back to the source index through patient space
    world_to_patient = np.linalg.inv(np.array(obj.matrix_world))
    index = np.indices(imported.shape).reshape(3, -1)
    patient = (world_to_patient @ index_to_world @ np.vstack([index, np.ones(index.shape[1])]))
    source_index = np.rint(np.linalg.solve(affine, patient)[:3]).astype(int)
    # the VDB transform maps to patient space exactly (matrix_world only scales and shifts)
    np.testing.assert_allclose(affine @ np.vstack([source_index, np.ones(index.shape[1])]), patient, atol=1e-6)
    inside = np.all((source_index >= 0) & (source_index < np.array(values.shape)[:, None]), axis=0)
    assert inside.sum() == values.size                  # every source voxel is in the VDB's box
    np.testing.assert_array_equal(imported.reshape(-1)[inside], values[tuple(source_index[:, inside])])
    # VDB's leaf padding around the scan reads as the darkest value, not as 0 HU (soft tissue)
    assert np.all(imported.reshape(-1)[~inside] == values.min())


def test_ct_gets_window_presets_and_mr_gets_percentiles(saved_blend, tmp_path):
    import bpy
    values = scan_files.phantom()
    folder = scan_files.write_dicom_series(tmp_path / "ct", values, scan_files.oblique_affine())
    assert import_scan(folder) == {'FINISHED'}
    settings = bpy.context.active_object.data.mida
    assert (settings.outside.range_low, settings.outside.range_high) == (-400.0, 200.0)   # CT Skin
    assert (settings.inside.range_low, settings.inside.range_high) == (250.0, 2000.0)     # CT Bone
    assert settings.ranges_initialized

    rng = np.random.default_rng(1)
    mr = rng.gamma(2.0, 100.0, (16, 14, 12)).astype(np.float32)
    import nibabel as nib
    nib.save(nib.Nifti1Image(mr, np.diag([1.2, 1.2, 2.0, 1.0])), str(tmp_path / "t1.nii"))
    assert import_scan(tmp_path / "t1.nii") == {'FINISHED'}
    settings = bpy.context.active_object.data.mida
    lo, hi = np.percentile(mr, (2.0, 99.5))
    assert settings.outside.range_low == pytest.approx(lo, rel=1e-4)
    assert settings.outside.range_high == pytest.approx(hi, rel=1e-4)


def test_window_preset_menu_operator_sets_the_style(empty_scene):
    import bpy
    from mida_paint.operators import window_presets
    volume = bpy.data.volumes.new("V")
    names = window_presets.preset_names()
    assert {"CT Skin", "CT Soft Tissue", "CT Bone", "CT Vessels (Contrast)", "CT Lung"} <= set(names)
    path = window_presets.preset_path("CT Soft Tissue")
    with bpy.context.temp_override(mida_style=volume.mida.inside):
        assert bpy.ops.script.execute_preset(filepath=path, menu_idname="MIDA_MT_window_presets") == {'FINISHED'}
    assert (volume.mida.inside.range_low, volume.mida.inside.range_high) == (-160.0, 240.0)
    assert volume.mida.outside.range_low != -160.0


def test_existing_vdb_is_never_overwritten_without_asking(saved_blend, tmp_path):
    import bpy
    rng = np.random.default_rng(2)
    import nibabel as nib
    nib.save(nib.Nifti1Image(rng.random((8, 8, 8)).astype(np.float32), np.eye(4)), str(tmp_path / "a.nii"))
    existing = saved_blend.parent / "a.vdb"
    existing.write_bytes(b"precious")
    with pytest.raises(RuntimeError, match="exists"):
        import_scan(tmp_path / "a.nii", if_exists='ERROR')
    assert existing.read_bytes() == b"precious"
    assert import_scan(tmp_path / "a.nii") == {'FINISHED'}                 # default: keep both
    assert existing.read_bytes() == b"precious"
    assert bpy.context.active_object.data.filepath == "//a_001.vdb"
    assert import_scan(tmp_path / "a.nii", if_exists='OVERWRITE') == {'FINISHED'}
    assert existing.read_bytes() != b"precious"
    assert import_scan(tmp_path / "a.nii", vdb_name="my scan/1") == {'FINISHED'}
    assert bpy.context.active_object.data.filepath == "//my_scan_1.vdb"


def test_unsaved_blend_writes_next_to_the_scan(empty_scene, tmp_path):
    import bpy
    import nibabel as nib
    nib.save(nib.Nifti1Image(np.random.default_rng(0).random((6, 7, 8)).astype(np.float32), np.eye(4)),
             str(tmp_path / "b.nii.gz"))
    assert import_scan(tmp_path / "b.nii.gz") == {'FINISHED'}
    assert bpy.context.active_object.data.filepath == str(tmp_path / "b.vdb")


def _scene_state():
    import bpy
    return (sorted(o.name for o in bpy.data.objects), sorted(v.name for v in bpy.data.volumes))


@pytest.mark.parametrize("case", ["corrupt_nifti", "empty_folder", "single_image", "missing_data_file",
                                  "nan_nifti", "unknown_format"])
def test_bad_input_reports_and_changes_nothing(saved_blend, tmp_path, case):
    import nibabel as nib
    src = tmp_path / "src"
    src.mkdir()
    if case == "corrupt_nifti":
        good = src / "good.nii"
        nib.save(nib.Nifti1Image(np.ones((8, 8, 8), np.float32), np.eye(4)), str(good))
        path = src / "bad.nii"
        path.write_bytes(good.read_bytes()[:400])
    elif case == "empty_folder":
        path = src / "nothing"
        path.mkdir()
        (path / "notes.txt").write_text("no images here")
    elif case == "single_image":
        values = scan_files.phantom(shape=(8, 8, 1))
        path = scan_files.write_dicom_series(src / "one", values, scan_files.oblique_affine())
    elif case == "missing_data_file":
        path = scan_files.write_nrrd(src / "gone.nhdr", np.ones((4, 4, 4), np.int16), np.eye(4))
        os.remove(src / "gone.raw.gz")
    elif case == "nan_nifti":
        path = src / "nan.nii"
        nib.save(nib.Nifti1Image(np.full((8, 8, 8), np.nan, np.float32), np.eye(4)), str(path))
    else:
        path = src / "scan.xyz"
        path.write_bytes(b"\0" * 100)
    before = _scene_state()
    blend_dir_before = sorted(os.listdir(saved_blend.parent))
    with pytest.raises(RuntimeError) as info:
        import_scan(path)
    assert "Traceback" not in str(info.value) and len(str(info.value)) > 10, str(info.value)
    assert _scene_state() == before
    assert sorted(os.listdir(saved_blend.parent)) == blend_dir_before      # no .vdb, no .part


def test_cancelled_job_writes_nothing(addon, tmp_path):
    import nibabel as nib
    from mida_paint.volume import importing
    nib.save(nib.Nifti1Image(np.ones((8, 8, 40), np.float32), np.eye(4)), str(tmp_path / "c.nii"))
    out = tmp_path / "out" / "c.vdb"
    out.parent.mkdir()
    job = importing.ImportJob(helpers.openvdb(), str(tmp_path / "c.nii"), str(out),
                              on_progress=lambda fraction: job.cancel())
    job.start()
    job._thread.join(30)
    assert job.done and job.cancelled and job.result is None and not job.error
    assert os.listdir(out.parent) == []


def test_command_line_import_and_blend(tmp_path):
    values = scan_files.phantom()
    folder = scan_files.write_dicom_series(tmp_path / "ct", values, scan_files.oblique_affine())
    out, blend = tmp_path / "vdb" / "ct.vdb", tmp_path / "farm" / "ct.blend"

    def run(*args):
        proc = subprocess.run([os.path.join(ROOT, "mida"), "import", *map(str, args)],
                              capture_output=True, text=True, timeout=300)
        return proc.returncode, proc.stdout + proc.stderr

    code, text = run(folder, "-o", out, "--save-blend", blend)
    assert code == 0, text
    assert out.is_file() and blend.is_file() and "20 x 18 x 12 voxels" in text, text
    code, text = run(folder, "-o", out)
    assert code != 0 and "exists" in text and "Traceback" not in text, text
    code, text = run(tmp_path / "nope", "-o", tmp_path / "x.vdb")
    assert code != 0 and "no such file" in text and not (tmp_path / "x.vdb").exists(), text
    code, text = run(folder, "--list-series")
    assert code == 0 and "CT" in text and "20 x 18 x 12" in text, text   # the import's [i, j, k] order


def test_blend_from_command_line_refers_to_the_vdb_relatively(empty_scene, tmp_path):
    import bpy
    values = scan_files.phantom()
    path = scan_files.write_nifti(tmp_path / "head.nii.gz", values, scan_files.oblique_affine())
    blend = tmp_path / "farm" / "head.blend"
    proc = subprocess.run([os.path.join(ROOT, "mida"), "import", str(path), "-o", str(tmp_path / "farm" / "head.vdb"),
                           "--save-blend", str(blend)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    volumes = [o for o in bpy.data.objects if o.type == 'VOLUME']
    assert len(volumes) == 1 and volumes[0].data.filepath == "//head.vdb"


def test_raw_import_through_the_dialog_properties(saved_blend, tmp_path):
    import bpy
    rng = np.random.default_rng(4)
    values = rng.integers(0, 4000, (9, 7, 5)).astype(np.uint16)
    path = tmp_path / "stack.raw"
    # i varies fastest in the file: Fortran order of [i, j, k]
    path.write_bytes(b"HEADER" + values.astype(">u2").tobytes(order="F"))
    assert import_scan(path, raw_shape=(9, 7, 5), raw_dtype='uint16', raw_byte_order='big',
                       raw_spacing=(0.5, 0.25, 2.0), raw_header_bytes=6) == {'FINISHED'}
    obj = bpy.context.active_object
    imported, index_to_world = imported_grid(obj)
    # no orientation in a raw file: voxel (i, j, k) sits at diag(spacing) @ (i, j, k) mm in patient space
    index = np.indices(imported.shape).reshape(3, -1)
    patient = np.linalg.inv(np.array(obj.matrix_world)) @ index_to_world @ np.vstack([index, np.ones(index.shape[1])])
    raw_index = np.rint(patient[:3] / np.array([[0.5], [0.25], [2.0]])).astype(int)
    inside = np.all((raw_index >= 0) & (raw_index < np.array(values.shape)[:, None]), axis=0)
    assert inside.sum() == values.size
    np.testing.assert_array_equal(imported.reshape(-1)[inside], values[tuple(raw_index[:, inside])])
    with pytest.raises(RuntimeError, match="bytes"):
        import_scan(path, raw_shape=(9, 7, 6), raw_dtype='uint16', raw_header_bytes=6)


def test_series_picker_lists_the_folders_series_and_imports_the_chosen_one(saved_blend, tmp_path):
    import bpy
    from mida_paint.operators import import_ops
    big, small = scan_files.phantom(shape=(12, 10, 9)), scan_files.phantom(shape=(8, 8, 5), seed=9)
    scan_files.write_dicom_series(tmp_path / "study" / "a", big, scan_files.oblique_affine(), seed=1)
    scan_files.write_dicom_series(tmp_path / "study" / "b", small, np.eye(4), seed=2)

    class Props:            # what the file browser's sidebar hands the items callback
        filepath, directory, files, allow_external_files = str(tmp_path / "study"), "", (), False
    items = import_ops._series_items(Props(), bpy.context)
    assert [i[0] for i in items][0] == import_ops.DEFAULT_SERIES
    assert [i[1] for i in items[1:]] == ["CT phantom (12 x 10 x 9)", "CT phantom (8 x 8 x 5)"]   # columns x rows x slices
    assert import_scan(tmp_path / "study") == {'FINISHED'}                  # default: the largest
    assert imported_grid(bpy.context.active_object)[0].max() == big.max()
    assert import_scan(tmp_path / "study", series=items[2][0]) == {'FINISHED'}
    values, index_to_world = imported_grid(bpy.context.active_object)
    np.testing.assert_allclose(np.linalg.norm(index_to_world[:3, :3], axis=0), 0.001)   # the 1 mm series


def test_files_chosen_in_the_file_browser(saved_blend, tmp_path):
    """The file browser sends `directory` and the chosen `files`, with no `filepath` in a script: one
    chosen file is that file (not the folder read as DICOM); several slices of a DICOM series are that
    series; several scans are refused with the reason, changing nothing."""
    import bpy
    affine = scan_files.oblique_affine()
    folder = tmp_path / "scans"
    folder.mkdir()
    head = scan_files.phantom()
    head[10, 2, 6] = 3000
    scan_files.write_nifti(folder / "head.nii.gz", head, affine)
    scan_files.write_nifti(folder / "other.nii.gz", scan_files.phantom(seed=5), affine)
    assert bpy.ops.mida.import_volume(directory=str(folder), files=[{"name": "head.nii.gz"}]) == {'FINISHED'}
    obj = bpy.context.active_object
    values, _ = imported_grid(obj)
    assert values.max() == 3000 and obj.data.mida.source.endswith("head.nii.gz")     # not other.nii.gz

    series = scan_files.write_dicom_series(tmp_path / "dicom" / "series", head, affine)
    slices = sorted(os.listdir(series))
    assert len(slices) == head.shape[2]
    assert bpy.ops.mida.import_volume(directory=str(series), files=[{"name": n} for n in slices[:3]]) == {'FINISHED'}
    dicom = bpy.context.active_object
    assert imported_grid(dicom)[0].max() == 3000 and dicom.data.mida.source == str(series / slices[0])   # its series
    assert np.allclose(world_of_max(dicom), world_of_max(obj), atol=1e-6)      # all its slices, in place

    before = _scene_state()
    listing = sorted(os.listdir(saved_blend.parent))
    with pytest.raises(RuntimeError) as info:
        bpy.ops.mida.import_volume(directory=str(folder), files=[{"name": "head.nii.gz"}, {"name": "other.nii.gz"}])
    assert "2 files are chosen" in str(info.value) and "one scan at a time" in str(info.value)
    assert _scene_state() == before and sorted(os.listdir(saved_blend.parent)) == listing


def test_an_import_into_a_scene_of_another_engine_says_how_to_see_it(saved_blend, tmp_path, capfd):
    """A new user's scene renders with EEVEE: the import says to set the Render Engine to MIDA; with MIDA
    set it says nothing of it."""
    import bpy
    path = scan_files.write_nifti(tmp_path / "head.nii.gz", scan_files.phantom(), scan_files.oblique_affine())
    bpy.context.scene.render.engine = 'BLENDER_EEVEE'
    capfd.readouterr()
    assert import_scan(path) == {'FINISHED'}
    out = capfd.readouterr()
    assert "set Properties > Render > Render Engine to MIDA" in out.out + out.err
    assert "Eevee" in out.out + out.err
    bpy.context.scene.render.engine = 'MIDA'
    assert import_scan(path, if_exists='RENAME') == {'FINISHED'}
    out = capfd.readouterr()
    assert "Render Engine to MIDA" not in out.out + out.err
