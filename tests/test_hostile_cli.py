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


PRESETS = "CT Bone, CT Lung, CT Skin, CT Soft Tissue, CT Vessels (Contrast), MR Brain, MR Head"


@pytest.mark.parametrize("args, message", [
    (["--preset", "CT Nope"], f"argument --preset: no window preset named 'CT Nope': use one of {PRESETS}"),
    (["--inside-preset", ""], "argument --inside-preset: no window preset named ''"),
    (["--render-samples", "0"], "argument --render-samples: must be from 1 to 4096, got 0"),
    (["--render-samples", "5000"], "argument --render-samples: must be from 1 to 4096, got 5000"),
    (["--render-samples", "2.5"], "argument --render-samples: expected a whole number, got '2.5'"),
    (["--shade", "maybe"], "argument --shade: invalid choice: 'maybe' (choose from 'on', 'off')"),
    (["--light", "sun"], "argument --light: invalid choice: 'sun' (choose from 'headlight', 'scene')"),
    (["--mode", "iso", "--shade", "on"], "--shade changes nothing: the outside region of in renders in Isosurface "
     "mode, which does not use it as the region is set up (modes that can: MIDA, DVR (1D TF), DVR (2D TF), "
     "Label Colours; --mode sets the mode)"),
    (["--mode", "cinematic", "--inside-shade", "off"], "--inside-shade changes nothing: the inside region of in "
     "renders in Cinematic mode"),
    (["--light", "scene"], "--light changes nothing: the outside region of in is not shaded (--shade on shades it)"),
    (["--shade", "on", "--light", "scene"], "--light scene changes nothing: the scene has no lights"),
    (["--inside-mode", "labels"], "--inside-mode labels: in has no labels to draw (give --labels FILE)"),
    (["--cut", "sphere", "1", "2", "3", "4"], "argument --cut: unknown shape 'sphere': use one of plane, box, crop"),
    (["--cut", "plane", "1", "0", "0"], "argument --cut: plane takes 4 numbers (NX NY NZ D), got 3"),
    (["--cut", "box", "0", "0", "0", "1", "1"], "argument --cut: box takes 6 numbers (X0 Y0 Z0 X1 Y1 Z1), got 5"),
    (["--cut", "plane", "0", "0", "0", "1"], "argument --cut: plane's normal 0 0 0 has no direction"),
    (["--cut", "plane", "1e200", "1e200", "0", "1"], "argument --cut: plane's normal 1e200 1e200 0 has no direction"),
    (["--cut", "box", "0", "0", "0", "1", "nan", "1"], "argument --cut: expected a finite number, got 'nan'"),
    (["--cut", "crop", "0", "0", "0", "1", "x", "1"], "argument --cut: expected a number, got 'x'"),
    (["--cut", "box", "5", "0", "0", "1", "1", "1"], "argument --cut: box's X0 must be below X1, got 5 1"),
    (["--cut", "plane", "1", "0", "0", "-1e6"], None),      # keeps everything: renders
    (["--cut", "plane", "1", "0", "0", "11"], "--cut plane 1 0 0 11 hides the whole of in (its box: x -0.35 to "
     "10.85, y -0.35 to 10.85, z -0.75 to 23.25)"),
    (["--cut", "box", "-1", "-1", "-1", "11", "11", "24"], "--cut box -1 -1 -1 11 11 24 hides the whole of in"),
    (["--cut", "crop", "11", "0", "0", "12", "1", "1"], "--cut crop 11 0 0 12 1 1 hides the whole of in"),
    (["--cut", "plane", "1", "0", "0", "1"] * 9, "argument --cut: at most 8 cutters a volume, got 9"),
    (["--cap", "grey"], "render: --cap draws the faces of --cut; give --cut too"),
    (["--cut", "plane", "1", "0", "0", "1", "--cap", "blue"], "argument --cap: invalid choice: 'blue'"),
    (["--slices", "1", "2"], "argument --slices: expected no numbers (the volume's centre) or X Y Z, got 2"),
    (["--slices", "1", "inf", "2"], "argument --slices: expected a finite number, got 'inf'"),
    (["--slices", "11", "0", "0"], "--slices 11 0 0 lies outside in (its box: x -0.35 to 10.85"),
    (["--labels", "{tmp}/missing.nii"], "--labels: file not found: {tmp}/missing.nii"),
    (["--labels", "{tmp}"], "--labels: not a regular file: {tmp}"),
    (["--labels", "{plain}"], "--labels: plain.vdb is not a MIDA label map (no 'labels' grid with its label table)"),
    (["--labels", "{shifted}"], "shifted.nii.gz does not fit in.vdb: its voxels lie"),
    (["--labels", "{seg}", "--save-blend", "{tmp}/x.blend"], "--labels seg.nii.gz is imported for this run only"),
    (["--labels", "{seg}", "-o", "{seg}"], "is an input of this run"),
])
def test_render_look_options_are_checked_with_one_line(capsys, tmp_path, volume, args, message):
    """--preset, --render-samples, --shade, --light, --cut, --cap, --slices, --labels (issue 20.5): one line,
    exit 1, nothing left behind (the run's own import of a segmentation included)."""
    import tempfile
    from test_label_import import write_nifti_labels
    from mida_paint.operators import cli
    grid = cli.loaded_volume(cli.new_volume_scene(volume)).grid
    labels = np.zeros(grid.shape, np.uint8)
    labels[2:6, 2:6, 2:6] = 4
    shifted = grid.index_to_object.copy()
    shifted[0, 3] += 0.3
    files = {"tmp": str(tmp_path), "seg": write_nifti_labels(tmp_path / "seg.nii.gz", labels, grid.index_to_object),
             "shifted": write_nifti_labels(tmp_path / "shifted.nii.gz", labels, shifted),
             "plain": str(helpers.write_vdb(tmp_path / "plain.vdb", np.ones((4, 4, 4), np.float32)))}
    args = [a.format(**files) for a in args]
    before, temporary = tree(tmp_path), set(os.listdir(tempfile.gettempdir()))
    code, out, err = run_main(capsys, "render", volume, "-o", tmp_path / "out.png", "--size", "8", "8", *args)
    if message is None:
        assert code == 0, err
        os.remove(tmp_path / "out.png")
    else:
        assert_one_error(code, err, message.format(**files))
    assert tree(tmp_path) == before and set(os.listdir(tempfile.gettempdir())) == temporary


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


def sequence_scene(tmp_path, output, label=True):
    """A .blend whose volume is the sequence vol_0001..3.vdb (with a label mask), rendering to the
    scene's own output path `output` (a name relative to the .blend's folder)."""
    import bpy
    from mida_paint.operators import cli
    for n in (1, 2, 3):
        helpers.write_vdb(tmp_path / f"vol_{n:04d}.vdb", smooth_random((12, 10, 8), n) * 1000.0)
    helpers.write_vdb(tmp_path / "mask_0001.vdb", np.ones((12, 10, 8), np.float32))
    obj = cli.new_volume_scene(str(tmp_path / "vol_0001.vdb"))
    obj.data.is_sequence, obj.data.frame_start, obj.data.frame_duration = True, 1, 3
    if label:
        mask = obj.data.mida.labels.add()
        mask.name, mask.filepath = "mask", str(tmp_path / "mask_0001.vdb")
    scene = bpy.context.scene
    scene.render.filepath, scene.render.use_file_extension = "//" + output, False
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.render.resolution_percentage = 100
    scene.frame_start, scene.frame_end = 2, 3       # frame 1 is the current one, the only input once
    cli.place_orbit_camera(obj, 30, 15)
    blend = tmp_path / "seq.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_homefile(use_empty=True)
    return blend


@pytest.mark.parametrize("output, args, victim", [
    ("vol_####.vdb", ["--frames", 2, 3], "vol_0002.vdb"),      # the current frame 1 reads vol_0001; 2 and 3 are inputs too
    ("vol_####.vdb", ["-a"], "vol_0002.vdb"),
    ("mask_####.vdb", [], "mask_0001.vdb"),                      # a label's mask is read by the render too
])
def test_the_scene_output_never_overwrites_a_sequence_frame_or_a_label(capsys, tmp_path, empty_scene, output, args,
                                                                      victim):
    blend = sequence_scene(tmp_path, output)
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", blend, *args)
    assert_one_error(code, err, f"the output {tmp_path / victim} is an input of this run; choose another name")
    assert tree(tmp_path) == before


def test_a_sequence_renders_its_frames_to_other_names(capsys, tmp_path, empty_scene):
    blend = sequence_scene(tmp_path, "frame_####.png", label=False)
    code, out, err = run_main(capsys, "render", blend, "-a")
    assert code == 0, err
    assert sorted(p for p in os.listdir(tmp_path) if p.startswith("frame_")) == ["frame_0002.png", "frame_0003.png"]


@pytest.mark.parametrize("which", ["file", "sequence_frame"])
def test_a_blend_whose_volume_file_is_a_fifo_is_refused_without_blocking(tmp_path, empty_scene, which):
    """Blender opens a .blend's volume files as it reads the .blend; a fifo blocked open_mainfile for good."""
    blend = sequence_scene(tmp_path, "frame_####.png", label=False)
    if which == "file":
        import bpy
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
        bpy.data.volumes[0].is_sequence = False
        bpy.ops.wm.save_mainfile()
        bpy.ops.wm.read_homefile(use_empty=True)
    fifo = tmp_path / ("vol_0001.vdb" if which == "file" else "vol_0003.vdb")
    os.remove(fifo)
    os.mkfifo(fifo)
    proc = run_cli(tmp_path, "render", blend, "-o", tmp_path / "x.png")
    try:
        code = proc.wait(60)
    finally:
        proc.kill()
    text = proc.stdout.read()
    assert code == 1 and text.strip() == f"mida_paint: error: vol_0001: its volume file {fifo} is not a regular file"
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGINT", "SIGHUP"])
def test_a_signal_during_an_import_leaves_nothing(tmp_path, empty_scene, signal_name):
    """Signalled while its .vdb is being written: the temporary file, the folder the import made
    and Blender's session folder are removed (SIGTERM killed the process on the spot). The
    signal goes to ./mida's filtering process, as a terminal's Ctrl-C or a `kill` would."""
    import signal
    import time
    values = (np.random.default_rng(1).random((256, 256, 192)) * 3000).astype(np.int16)   # a write of ~50 MB: a window the signal meets on a loaded machine too
    source = scan_files.write_nifti(tmp_path / "big.nii", values, np.eye(4))
    out = tmp_path / "new" / "deep"
    proc = run_cli(tmp_path, "import", source, "-o", out / "big.vdb")
    deadline = time.monotonic() + 120
    while not (out.is_dir() and any(name.endswith(".part") for name in os.listdir(out))):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read()
        time.sleep(0.002)
    proc.send_signal(getattr(signal, signal_name))
    code, text = proc.wait(120), proc.stdout.read()
    assert code == 1 and text.splitlines()[-1] == "mida_paint: interrupted; nothing was written", text
    assert "Traceback" not in text
    assert not (tmp_path / "new").exists()
    assert os.listdir(tmp_path / "tmpdir") == []


def degenerate_vdb(path, case):
    values = smooth_random((16, 14, 12), 5)
    ovdb = helpers.openvdb()
    grid = ovdb.FloatGrid()
    if case == "constant":
        grid.copyFromArray(np.full((16, 16, 16), 5.0, np.float32))      # whole leaves: every voxel 5
    elif case == "all_inf":
        grid.copyFromArray(np.full((16, 14, 12), np.inf, np.float32))
    elif case == "far":
        grid.copyFromArray((values * 1000).astype(np.float32))
        grid.transform = ovdb.createLinearTransform([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1e15, 0, 0, 1]])
    else:
        grid.copyFromArray((values * {"3e38": 3e38, "1e30": 1e30}[case]).astype(np.float32))
    grid.name = "density"
    ovdb.write(str(path), grids=[grid])
    return str(path)


@pytest.mark.parametrize("case, args, message", [
    ("constant", [], "every voxel holds 5, which neither region's style draws; give --range LO HI with LO below 5 "
                     "and HI at least 5"),
    ("all_inf", [], "grid 'density' holds no finite values other than its background 0"),
    ("3e38", [], "values or ranges up to 3e+38 are beyond the renderer's 32-bit arithmetic (at most 1e+37); "
                 "rescale the data"),
    ("3e38", ["--precision", "R16F"], "values up to 3e+38 do not fit the R16F texture format (at most 65504); "
                                      "use --precision R32F"),
    ("1e30", ["--precision", "R16F"], "values up to 1e+30 do not fit the R16F texture format"),
    ("far", [], "lies 1e+15 units from the origin, 6.25e+13 times its size: too far for Blender's 32-bit positions"),
])
def test_a_volume_that_would_render_black_is_exit_1_with_the_reason(capsys, tmp_path, empty_scene, case, args,
                                                                     message):
    path = degenerate_vdb(tmp_path / "in.vdb", case)
    before = tree(tmp_path)
    code, out, err = run_main(capsys, "render", path, "-o", tmp_path / "x.png", "--size", 16, 16, *args)
    assert_one_error(code, err, message)
    assert "Warning" not in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("case, args", [("constant", ["--range", 0, 10]), ("1e30", [])])
def test_extreme_but_drawable_volumes_render_what_is_there(capsys, tmp_path, empty_scene, case, args):
    path = degenerate_vdb(tmp_path / "in.vdb", case)
    code, out, err = run_main(capsys, "render", path, "-o", tmp_path / "x.png", "--size", 24, 24, *args)
    assert code == 0, err
    from test_cli import png_pixels
    lit = png_pixels(tmp_path / "x.png")[..., :3].max(axis=-1) > 0.05
    assert 0.1 < lit.mean() < 0.9


def test_an_integer_grid_renders_as_the_float_grid_of_its_values(capsys, tmp_path, empty_scene):
    ovdb = helpers.openvdb()
    values = (smooth_random((16, 14, 12), 5) * 1000).astype(np.int32)
    for name, kind, data in (("int", ovdb.Int32Grid, values), ("float", ovdb.FloatGrid, values.astype(np.float32))):
        grid = kind()
        grid.copyFromArray(data)
        grid.name = "density"
        ovdb.write(str(tmp_path / f"{name}.vdb"), grids=[grid])
        code, out, err = run_main(capsys, "render", tmp_path / f"{name}.vdb", "-o", tmp_path / f"{name}.png",
                                  "--size", 24, 24)
        assert code == 0, err
    from test_cli import png_pixels
    ints, floats = png_pixels(tmp_path / "int.png"), png_pixels(tmp_path / "float.png")
    assert np.array_equal(ints, floats) and (ints[..., :3].max(axis=-1) > 0.05).mean() > 0.1


@pytest.mark.parametrize("ext, size, fill_kb", [("jpg", 512, 14), ("tif", 512, 14), ("exr", 256, 0)])
def test_full_disk_images_blame_the_disk_and_name_the_real_file(capfd, tmp_path, volume, ext, size, fill_kb):
    """Blender blamed 'Operation not permitted' (JPEG) or '(Success)' (TIFF) on /proc/self/fd/3, and
    reading back the cut EXR printed a line a chunk."""
    tiny = mount_tmpfs(tmp_path / "tiny", "size=16k")
    try:
        with open(tiny / "fill", "wb") as f:
            f.write(b"\0" * fill_kb * 1024)
        from mida_paint.operators import cli
        code = cli.main(["render", volume, "-o", str(tiny / f"x.{ext}"), "--size", str(size), str(size)])
        out, err = capfd.readouterr()
        assert_one_error(code, err, f"cannot write {tiny / f'x.{ext}'}: no space left on device")
        assert "/proc/self/fd" not in err.splitlines()[-1] and "EXR_ERR" not in err and ".part" not in err, err
        assert os.listdir(tiny) == ["fill"]
    finally:
        subprocess.run(["umount", str(tiny)], check=True)
