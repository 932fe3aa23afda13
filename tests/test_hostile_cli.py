"""The command line under hostile arguments and faults: one line and exit 1 for every failure,
nothing left behind, no input and no existing file touched. Mostly through cli.main in this
process; a few real runs of tools/mida_cli.py for exit codes, os._exit and two racing imports."""

import os
import subprocess
import sys

import numpy as np
import pytest

import helpers
import scan_files
from conftest import ROOT
from test_gpu_vs_reference import smooth_random

PYTHON = os.path.join(ROOT, ".venv", "bin", "python")
CLI = os.path.join(ROOT, "tools", "mida_cli.py")


def tree(folder):
    """Every path under folder with its bytes (None for folders): what must not change."""
    found = {}
    for base, dirs, files in os.walk(folder):
        for name in dirs:
            found[os.path.relpath(os.path.join(base, name), folder)] = None
        for name in files:
            path = os.path.join(base, name)
            found[os.path.relpath(path, folder)] = (os.readlink(path) if os.path.islink(path)
                                                    else open(path, "rb").read())
    return found


def run_main(capsys, *args):
    from mida_paint.operators import cli
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_error(code, err, expected):
    lines = [line for line in err.splitlines() if line.startswith("mida_paint: error")]
    assert code == 1, err
    assert len(lines) == 1 and expected in lines[0], err
    assert "Traceback" not in err


@pytest.fixture
def volume(tmp_path, empty_scene):
    return str(helpers.write_vdb(tmp_path / "in.vdb", smooth_random((16, 14, 12), 5) * 1000.0,
                                 voxel_size=(0.7, 0.7, 1.5)))


@pytest.fixture
def nifti(tmp_path, empty_scene):
    return str(scan_files.write_nifti(tmp_path / "head.nii", scan_files.phantom((16, 14, 10)),
                                      scan_files.oblique_affine()))


def mount_tmpfs(folder, options):
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    return folder


@pytest.mark.parametrize("args, message", [
    (["--size", "70000", "4"], "argument --size: must be from 1 to 16384, got 70000"),
    (["--size", "20000", "20000"], "argument --size: must be from 1 to 16384, got 20000"),
    (["--size", "0", "4"], "argument --size: must be from 1 to 16384, got 0"),
    (["--size", "2.5", "4"], "argument --size: expected a whole number, got '2.5'"),
    (["--samples-per-voxel", "nan"], "argument --samples-per-voxel: expected a finite number, got 'nan'"),
    (["--samples-per-voxel", "0"], "argument --samples-per-voxel: must be from 0.1 to 16, got 0"),
    (["--range", "5", "5"], "argument --range: LO must be below HI, got 5 5"),
    (["--range", "nan", "5"], "argument --range: expected a finite number, got 'nan'"),
    (["--gamma", "2"], "argument --gamma: must be from -1 to 1, got 2"),
    (["--gamma", "nan"], "argument --gamma: expected a finite number"),
    (["--opacity", "-1"], "argument --opacity: must be from 0 to 1, got -1"),
    (["--base-color", "1", "inf", "0"], "argument --base-color: expected a finite number, got 'inf'"),
    (["--base-color", "-1", "0", "0"], "argument --base-color: must be at least 0, got -1"),
    (["--frames", "3", "1"], "argument --frames: END is before START, got 3 1"),
    (["--orbit", "nan", "0"], "argument --orbit: expected a finite number"),
    (["--precision", "R8"], "argument --precision: invalid choice: 'R8'"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_render_numbers_are_checked_by_the_parser(capsys, tmp_path, volume, args, message):
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", volume, "-o", tmp_path / "out.png", *args)
    assert_one_error(code, err, message)
    assert tree(tmp_path) == before


@pytest.mark.parametrize("args, message", [
    (["--scale", "0"], "argument --scale: must be from 1e-06 to 1000000, got 0"),
    (["--scale", "nan"], "argument --scale: expected a finite number, got 'nan'"),
    (["--scale", "-1"], "argument --scale: must be from 1e-06 to 1000000, got -1"),
    (["--scale", "1e300"], "argument --scale: must be from 1e-06 to 1000000, got 1e300"),     # a NaN camera
    (["--raw-shape", "0", "4", "4"], "argument --raw-shape: must be at least 1, got 0"),
    (["--raw-spacing", "1", "0", "1"], "argument --raw-spacing: must be above 0, got 0"),
    (["--raw-spacing", "1", "1e999", "1"], "argument --raw-spacing: expected a finite number"),
    (["--raw-header", "-1"], "argument --raw-header: must be at least 0, got -1"),
    (["--time", "-1"], "argument --time: must be at least 0, got -1"),
])
def test_import_numbers_are_checked_by_the_parser(capsys, tmp_path, nifti, args, message):
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "import", nifti, "-o", tmp_path / "out.vdb", *args)
    assert_one_error(code, err, message)
    assert tree(tmp_path) == before


def test_help_exits_0(capsys, addon):
    code, out, err = run_main(capsys, "render", "--help")
    assert code == 0 and "--no-overwrite" in out and "replaced" in out


@pytest.mark.parametrize("case", ["same_name", "symlink_alias", "save_blend_over_input"])
def test_render_never_replaces_its_input(capsys, tmp_path, volume, case):
    if case == "symlink_alias":
        os.symlink(volume, tmp_path / "alias.png")
    args = {"same_name": ["-o", volume],
            "symlink_alias": ["-o", tmp_path / "alias.png"],
            "save_blend_over_input": ["-o", tmp_path / "x.png", "--save-blend", tmp_path / "in.blend"]}[case]
    if case == "save_blend_over_input":
        # a .blend input saved over itself
        assert run_main(capsys, "render", volume, "-o", tmp_path / "a.png", "--size", 8, 8,
                        "--save-blend", tmp_path / "in.blend")[0] == 0
        volume = str(tmp_path / "in.blend")
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", volume, *args)
    assert_one_error(code, err, "is an input of this run; choose another name")
    assert tree(tmp_path) == before


@pytest.mark.parametrize("case", ["below_file", "read_only", "is_folder", "no_overwrite"])
def test_render_output_folder_problems(capsys, tmp_path, volume, case):
    (tmp_path / "file").write_bytes(b"f")
    (tmp_path / "old.png").write_bytes(b"old image")
    target = {"below_file": tmp_path / "file" / "x.png", "is_folder": tmp_path,
              "no_overwrite": tmp_path / "old.png"}.get(case)
    if case == "read_only":
        target = mount_tmpfs(tmp_path / "ro", "ro,size=64k") / "x.png"
    message = {"below_file": "file is not a folder", "read_only": "ro is not writable",
               "is_folder": "is a folder", "no_overwrite": "old.png exists"}[case]
    before = tree(tmp_path)
    try:
        for option in ("-o", "--save-blend"):
            if case in ("is_folder", "no_overwrite") and option == "--save-blend":
                continue
            target_blend = str(target).replace(".png", ".blend")
            args = ["-o", target] if option == "-o" else ["-o", tmp_path / "ok.png", "--save-blend", target_blend]
            code, out, err = run_main(capsys, "render", volume, *args, "--size", 8, 8,
                                      *(["--no-overwrite"] if case == "no_overwrite" else []))
            assert_one_error(code, err, message)
            assert tree(tmp_path) == before
    finally:
        if case == "read_only":
            subprocess.run(["umount", str(tmp_path / "ro")], check=True)


def test_failed_render_removes_the_folders_it_created(capsys, tmp_path, volume):
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", volume, "-o", tmp_path / "new" / "deep" / "x.png",
                              "--save-blend", tmp_path / "farm" / "x.blend", "--grid", "nope")
    assert_one_error(code, err, "no grid named 'nope'")
    assert tree(tmp_path) == before


@pytest.mark.parametrize("case", ["missing", "garbage", "non_finite_transform"])
def test_blend_whose_volume_cannot_load_is_exit_1(capsys, tmp_path, volume, case):
    blend = tmp_path / "scene.blend"
    assert run_main(capsys, "render", volume, "-o", tmp_path / "a.png", "--size", 8, 8,
                    "--save-blend", blend)[0] == 0
    os.remove(tmp_path / "a.png")
    if case == "missing":
        os.remove(volume)
        message = f"volume file not found: {volume}"
    elif case == "garbage":
        with open(volume, "wb") as f:
            f.write(b"\0garbage" * 64)
        message = f"cannot read VDB file {volume!r}"
    else:
        ovdb = helpers.openvdb()
        grid = ovdb.FloatGrid()
        grid.copyFromArray(np.ones((8, 8, 8), np.float32))
        grid.name = "density"
        grid.transform = ovdb.createLinearTransform(voxelSize=float("nan"))
        ovdb.write(volume, grids=[grid])
        message = "non-finite transform"
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", blend, "-o", tmp_path / "b.png", "--size", 8, 8)
    assert_one_error(code, err, message)
    assert tree(tmp_path) == before


def test_vdb_with_non_finite_transform_is_refused_and_the_engine_does_not_raise(capsys, tmp_path, empty_scene):
    from mida_paint.engine import volume_cache
    ovdb = helpers.openvdb()
    grid = ovdb.FloatGrid()
    grid.copyFromArray(np.ones((8, 8, 8), np.float32))
    grid.name = "density"
    grid.transform = ovdb.createLinearTransform(voxelSize=float("nan"))
    path = str(tmp_path / "nan.vdb")
    ovdb.write(path, grids=[grid])
    entry = volume_cache.get(path)
    assert entry.grid is None and "non-finite transform" in entry.error
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", path, "-o", tmp_path / "x.png")
    assert_one_error(code, err, "non-finite transform")
    assert tree(tmp_path) == before


def test_blend_with_an_oversized_resolution_is_refused(capsys, tmp_path, volume):
    import bpy
    from mida_paint.operators import cli
    cli.new_volume_scene(volume)
    bpy.context.scene.render.resolution_x = 20000
    bpy.context.scene.render.resolution_percentage = 100
    cli.place_orbit_camera(bpy.context.scene.objects[0], 30, 15)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "huge.blend"))
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", tmp_path / "huge.blend", "-o", tmp_path / "x.png")
    assert_one_error(code, err, "the image would be 20000 x 1080 pixels; at most 16384 a side")
    assert tree(tmp_path) == before


def test_render_to_a_full_disk_is_exit_1_and_leaves_nothing(capsys, tmp_path, volume):
    tiny = mount_tmpfs(tmp_path / "tiny", "size=16k")
    try:
        code, out, err = run_main(capsys, "render", volume, "-o", tiny / "x.png", "--size", 512, 512)
        assert_one_error(code, err, f"cannot write {tiny / 'x.png'}: no space left on device")
        assert "wrote" not in out
        assert os.listdir(tiny) == []
        before = tree(tmp_path)
        code, out, err = run_main(capsys, "render", volume, "-o", tmp_path / "ok.png", "--size", 8, 8,
                                  "--save-blend", tiny / "x.blend")
        assert_one_error(code, err, "x.blend")
        assert "wrote" not in out and "saved" not in out
        assert tree(tmp_path) == before and os.listdir(tiny) == []
    finally:
        subprocess.run(["umount", str(tiny)], check=True)


def test_import_to_a_full_disk_is_exit_1_and_leaves_nothing(capsys, tmp_path, empty_scene):
    values = (np.random.default_rng(1).random((40, 40, 40)) * 3000).astype(np.int16)   # incompressible
    source = scan_files.write_nifti(tmp_path / "noise.nii", values, np.eye(4))
    tiny = mount_tmpfs(tmp_path / "tiny", "size=32k")
    try:
        code, out, err = run_main(capsys, "import", source, "-o", tiny / "sub" / "x.vdb")
        assert_one_error(code, err, "no space left on device")
        assert "wrote" not in out
        assert os.listdir(tiny) == []       # no temporary file, no created folder
    finally:
        subprocess.run(["umount", str(tiny)], check=True)


def test_failing_import_leaves_no_folder_it_created(capsys, tmp_path, nifti):
    with open(nifti, "r+b") as f:
        f.truncate(400)
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "import", nifti, "-o", tmp_path / "new" / "deep" / "x.vdb",
                              "--save-blend", tmp_path / "farm" / "x.blend")
    assert code == 1 and "Traceback" not in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("case", ["symlink_to_source", "file_of_dicom_folder"])
def test_import_never_replaces_its_source(capsys, tmp_path, empty_scene, case):
    if case == "symlink_to_source":
        source = scan_files.write_nifti(tmp_path / "head.nii", scan_files.phantom((8, 8, 6)), np.eye(4))
        os.symlink(source, tmp_path / "alias.vdb")
        out = tmp_path / "alias.vdb"
    else:
        source = scan_files.write_dicom_series(tmp_path / "ct", scan_files.phantom((8, 8, 6)), np.eye(4))
        first = sorted(os.listdir(source))[0]
        os.rename(os.path.join(source, first), os.path.join(source, "slice.vdb"))
        out = os.path.join(source, "slice.vdb")
    before = tree(tmp_path)
    code, out_text, err = run_main(capsys, "import", source, "-o", out, "--overwrite")
    assert_one_error(code, err, "is an input of this run; choose another name")
    assert tree(tmp_path) == before


def test_failing_save_blend_removes_the_vdb_it_wrote(capsys, tmp_path, nifti, monkeypatch):
    from mida_paint.operators import cli
    from mida_paint.volume import safe_write

    def broken(scene):
        def verify(path):
            raise safe_write.WriteError("the saved .blend lacks 1 of its objects")
        return verify
    monkeypatch.setattr(cli, "_blend_check", broken)
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "import", nifti, "-o", tmp_path / "vdb" / "head.vdb",
                              "--save-blend", tmp_path / "farm" / "head.blend")
    assert_one_error(code, err, "lacks 1 of its objects")
    assert tree(tmp_path) == before


def test_import_progress_reaches_100_and_the_blend_renders_without_orbit(capsys, tmp_path, nifti):
    import bpy
    code, out, err = run_main(capsys, "import", nifti, "-o", tmp_path / "head.vdb",
                              "--save-blend", tmp_path / "head.blend")
    assert code == 0, err
    steps = [line for line in err.splitlines() if line.endswith("%")]
    assert steps[-1] == "mida_paint: 100%" and len(steps) == len(set(steps))
    wrote = next(line for line in out.splitlines() if "wrote" in line)
    assert wrote.endswith("values -1000 to 900)") and "16 x 14 x 10 voxels" in wrote
    code, out, err = run_main(capsys, "render", tmp_path / "head.blend", "-o", tmp_path / "x.png", "--size", 40, 30)
    assert code == 0, err
    from mida_paint.volume import safe_write
    assert safe_write.png_size(str(tmp_path / "x.png")) == (40, 30)
    from test_cli import png_pixels
    lit = png_pixels(tmp_path / "x.png")[..., :3].max(axis=-1) > 0.05
    assert 0.05 < lit.mean() < 0.95     # the camera frames the volume
    assert bpy.context.scene.camera.name == "MIDA Orbit Camera"


def test_no_trailing_space_without_units(capsys, tmp_path, empty_scene):
    import nibabel as nib
    path = tmp_path / "plain.nii"
    nib.save(nib.Nifti1Image(np.arange(512, dtype=np.float32).reshape(8, 8, 8), np.eye(4)), str(path))
    code, out, err = run_main(capsys, "import", path, "-o", tmp_path / "plain.vdb")
    assert code == 0, err
    wrote = next(line for line in out.splitlines() if "wrote" in line)
    assert wrote.endswith("values 0 to 511)"), wrote


@pytest.mark.parametrize("error, message", [(MemoryError(), "mida_paint: error: not enough memory"),
                                            (KeyError("x"), "mida_paint: error: KeyError: 'x'")])
def test_unexpected_errors_are_one_line(capsys, tmp_path, nifti, monkeypatch, error, message):
    from mida_paint.volume import importing

    def fail(self):
        raise error
    monkeypatch.setattr(importing.ImportJob, "run", fail)
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "import", nifti, "-o", tmp_path / "new" / "x.vdb")
    assert_one_error(code, err, message)
    assert tree(tmp_path) == before


def run_cli(tmp_path, *args):
    """tools/mida_cli.py in a process of its own, with a private TMPDIR to see what it leaves there."""
    tmp = tmp_path / "tmpdir"
    tmp.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmp))
    return subprocess.Popen([PYTHON, CLI, *map(str, args)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_process_exit_codes_and_no_blender_temp_folder(tmp_path, volume):
    bad = run_cli(tmp_path, "render", volume, "-o", tmp_path / "x.png", "--size", 70000, 4)
    good = run_cli(tmp_path, "render", volume, "-o", tmp_path / "y.png", "--size", 16, 12)
    (code_bad, text_bad), (code_good, text_good) = [(p.wait(300), p.stdout.read()) for p in (bad, good)]
    assert code_bad == 1 and "argument --size: must be from 1 to 16384" in text_bad
    assert "Traceback" not in text_bad and not (tmp_path / "x.png").exists()
    assert code_good == 0 and "mida_paint: wrote" in text_good, text_good
    assert os.listdir(tmp_path / "tmpdir") == []      # Blender's blender_XXXXXX session folder removed


def test_two_processes_importing_to_one_name_exactly_one_wins(tmp_path, empty_scene):
    values = scan_files.phantom((48, 48, 40))
    source = scan_files.write_nifti(tmp_path / "head.nii", values, scan_files.oblique_affine())
    out = tmp_path / "out" / "head.vdb"
    procs = [run_cli(tmp_path, "import", source, "-o", out) for _ in range(2)]
    results = sorted((p.wait(300), p.stdout.read()) for p in procs)
    (win_code, win_text), (lose_code, lose_text) = results
    assert win_code == 0 and "mida_paint: wrote" in win_text, win_text
    assert lose_code == 1 and "head.vdb exists" in lose_text and "Traceback" not in lose_text, lose_text
    errors = [line for line in lose_text.splitlines() if line.startswith("mida_paint: error")]
    assert len(errors) == 1
    assert sorted(os.listdir(out.parent)) == ["head.vdb"]
    from mida_paint.volume import vdb
    dense = vdb.read_dense(helpers.openvdb(), str(out))
    assert sorted(dense.full_shape) == sorted(values.shape) or dense.values.size >= values.size
    assert os.listdir(tmp_path / "tmpdir") == []


def test_two_ui_jobs_given_the_same_numbered_name_write_two_files(tmp_path, nifti):
    """The import dialog's 'Keep Both': two jobs prepared before either finished were both told
    head_001.vdb; the name is taken when each file is finished, so the second gets head_002."""
    from mida_paint.volume import importing
    out = tmp_path / "vdb"
    out.mkdir()
    (out / "head.vdb").write_bytes(b"existing")
    jobs = [importing.ImportJob(helpers.openvdb(), nifti, importing.output_path(str(out), "head", "RENAME"))
            for _ in range(2)]
    assert [os.path.basename(j.out_path) for j in jobs] == ["head_001.vdb", "head_001.vdb"]
    results = [job.run() for job in jobs]
    assert [os.path.basename(r.vdb_path) for r in results] == ["head_001.vdb", "head_002.vdb"]
    assert sorted(os.listdir(out)) == ["head.vdb", "head_001.vdb", "head_002.vdb"]
    assert (out / "head.vdb").read_bytes() == b"existing"
    from mida_paint.volume import vdb
    for r in results:
        assert vdb.read_dense(helpers.openvdb(), r.vdb_path).full_shape is not None


def test_import_job_removes_the_folders_it_created_when_it_fails_or_is_cancelled(tmp_path, nifti):
    from mida_paint.volume import importing
    from mida_paint.volume.importers import ImportCancelled
    before = tree(tmp_path)
    job = importing.ImportJob(helpers.openvdb(), nifti, str(tmp_path / "a" / "b" / "x.vdb"),
                              on_progress=lambda fraction: job.cancel())
    with pytest.raises(ImportCancelled):
        job.run()
    assert tree(tmp_path) == before
    job = importing.ImportJob(helpers.openvdb(), nifti, str(tmp_path / "head.nii" / "x.vdb"))
    job.run_and_record()
    assert job.error == f"cannot create the folder {tmp_path / 'head.nii'}: {tmp_path / 'head.nii'} is not a folder"
    assert tree(tmp_path) == before
