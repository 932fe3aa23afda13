"""The command line: ./mida (bpy module, subprocess) and the registered `blender --command mida_paint` handler."""

import os
import subprocess
import sys

import numpy as np
import pytest

import helpers
from conftest import ROOT
from test_gpu_vs_reference import smooth_random


def run_mida(*args):
    proc = subprocess.run([os.path.join(ROOT, "mida"), *map(str, args)], capture_output=True, text=True,
                          timeout=300)
    return proc.returncode, proc.stdout + proc.stderr


def assert_own_lines_only(out):
    """./mida shows the extension's lines only: no EGL_BAD_MATCH, no 'Saved copy as', no 'Saved:'."""
    stray = [line for line in out.splitlines() if not line.startswith("mida_paint: ")]
    assert not stray, out


def png_pixels(path):
    import bpy
    image = bpy.data.images.load(str(path), check_existing=False)
    try:
        pixels = np.empty(image.size[0] * image.size[1] * image.channels, np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(image.size[1], image.size[0], image.channels)
    finally:
        bpy.data.images.remove(image)


@pytest.fixture
def volume_file(tmp_path, addon):
    return helpers.write_vdb(tmp_path / "head.vdb", smooth_random((24, 20, 16), 11) * 1000.0,
                             voxel_size=(0.7, 0.7, 1.5))


def test_render_vdb_with_options(tmp_path, volume_file):
    wide, narrow = tmp_path / "wide.png", tmp_path / "narrow.png"
    code, out = run_mida("render", volume_file, "-o", wide, "--size", 64, 48, "--orbit", 30, 20,
                         "--gamma", -0.3, "--base-color", 1.0, 0.8, 0.6)
    assert code == 0, out
    code, out = run_mida("render", volume_file, "-o", narrow, "--size", 64, 48, "--orbit", 30, 20,
                         "--range", 600, 700, "--grid", "density")
    assert code == 0, out
    assert_own_lines_only(out)
    a, b = png_pixels(wide), png_pixels(narrow)
    assert a.shape[:2] == (48, 64)
    lit = a[..., :3].max(axis=-1) > 0.05
    assert 0.1 < lit.mean() < 0.95          # the framed volume fills part of the image
    assert np.abs(a - b).mean() > 0.01      # the range changes the picture
    # warm base colour: red above blue where lit
    assert a[lit][:, 0].mean() > a[lit][:, 2].mean()


def test_render_blend_frames(tmp_path, volume_file):
    blend = tmp_path / "scene.blend"
    code, out = run_mida("render", volume_file, "-o", tmp_path / "still.png", "--size", 32, 32,
                         "--save-blend", blend)
    assert code == 0, out
    assert_own_lines_only(out)      # the .blend save's "Saved copy as" line too
    code, out = run_mida("render", blend, "-o", tmp_path / "anim_####.png", "--frames", 1, 3,
                         "--orbit", 90, 10, "--size", 32, 24)
    assert code == 0, out
    assert_own_lines_only(out)
    frames = sorted(p for p in os.listdir(tmp_path) if p.startswith("anim_"))
    assert frames == ["anim_0001.png", "anim_0002.png", "anim_0003.png"]
    assert png_pixels(tmp_path / frames[0]).shape[:2] == (24, 32)


@pytest.mark.parametrize("args, message", [
    (["render", "/nonexistent/x.vdb", "-o", "OUT"], "input not found"),
    (["render", "BAD", "-o", "OUT"], "cannot read VDB file"),
    (["render", "TXT", "-o", "OUT"], "unsupported input"),
    (["render", "GOOD", "-o", "OUT", "--grid", "nope"], "no grid named 'nope'"),
])
def test_bad_input_gives_a_message_and_no_file(tmp_path, volume_file, args, message):
    bad = tmp_path / "bad.vdb"
    bad.write_bytes(b"\0garbage" * 64)
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    out_png = tmp_path / "out.png"
    subst = {"BAD": bad, "TXT": txt, "GOOD": volume_file, "OUT": out_png}
    code, out = run_mida(*[subst.get(a, a) for a in args])
    assert code == 1
    assert message in out
    assert "Traceback" not in out
    assert not out_png.exists()


def test_registered_cli_command_renders(empty_scene, tmp_path, volume_file):
    """The function behind `blender --command mida_paint ...` (the bpy module has no --command switch)."""
    from mida_paint.operators import cli
    out_png = tmp_path / "cmd.png"
    assert cli._cli_handler(["render", str(volume_file), "-o", str(out_png), "--size", "24", "24"]) == 0
    assert png_pixels(out_png).shape[:2] == (24, 24)
    assert cli._cli_handler(["render", str(tmp_path / "missing.vdb"), "-o", str(out_png)]) == 1


def test_readme_api_example_runs(tmp_path, volume_file):
    """examples/api_example.py, the README's scripting example, on a small volume: 3 frames, 24 px."""
    proc = subprocess.run([os.path.join(ROOT, ".venv", "bin", "python"),
                           os.path.join(ROOT, "examples", "api_example.py"),
                           str(volume_file), str(tmp_path / "api"), "3", "24"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Not freed memory blocks" not in proc.stdout + proc.stderr   # GPU objects freed before Blender's check
    frames = sorted(os.listdir(tmp_path / "api"))
    assert frames == ["peel_0001.png", "peel_0002.png", "peel_0003.png"]
    blobs = {open(tmp_path / "api" / f, "rb").read() for f in frames}
    assert len(blobs) == 3


def run_main(capsys, *args):
    from mida_paint.operators import cli
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def error_line(code, err):
    lines = [line for line in err.splitlines() if line.startswith("mida_paint: error")]
    assert code == 1 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("args, message", [
    (["render", "VDB", "-o", "OUT", "--samples", "32"], "unrecognized arguments: --samples 32"),
    (["render", "VDB", "-o", "OUT", "--base", "1", "0", "0"], "unrecognized arguments: --base 1 0 0"),
    (["import", "VDB", "-o", "OUT", "--overw"], "unrecognized arguments: --overw"),
])
def test_options_are_never_abbreviated(capsys, tmp_path, volume_file, args, message):
    """argparse takes a unique prefix by default: `--samples 32` was --samples-per-voxel 32."""
    subst = {"VDB": volume_file, "OUT": tmp_path / "x.png"}
    code, out, err = run_main(capsys, *[subst.get(a, a) for a in args])
    assert message in error_line(code, err)
    assert not (tmp_path / "x.png").exists()


def test_negative_numbers_with_exponents_are_values(capsys, tmp_path, volume_file):
    from mida_paint.operators import cli
    args = cli._parser().parse_args(["render", "x.vdb", "--range", "-1e38", "1e38", "--orbit", "1e308", "-1e308",
                                     "--inside-range", "-.5E+2", "-2.5e-1", "--gamma", "-1e-1"])
    assert args.range == [-1e38, 1e38] and args.orbit == [1e308, -1e308]
    assert args.inside_range == [-50.0, -0.25] and args.gamma == -0.1
    code, out, err = run_main(capsys, "render", volume_file, "-o", tmp_path / "x.png", "--range", "-inf", "5")
    assert "argument --range: expected a finite number, got '-inf'" in error_line(code, err)
    # the same picture as the numbers written out
    for name, numbers in (("exp.png", ["-3e1", "-1.5E1", "-2e2", "8.5e2"]), ("plain.png", ["-30", "-15", "-200", "850"])):
        code, out, err = run_main(capsys, "render", volume_file, "-o", tmp_path / name, "--size", 24, 20,
                                  "--orbit", *numbers[:2], "--range", *numbers[2:])
        assert code == 0, err
    exp, plain = png_pixels(tmp_path / "exp.png"), png_pixels(tmp_path / "plain.png")
    assert np.array_equal(exp, plain) and exp[..., :3].max() > 0.2


def test_whole_number_bounds_are_printed_in_full(capsys, tmp_path, volume_file):
    code, out, err = run_main(capsys, "render", volume_file, "-o", tmp_path / "x.png", "--frames", 1, 1048575)
    assert "argument --frames: must be from -1048574 to 1048574, got 1048575" in error_line(code, err)


def saved_styles(blend):
    """{region: (range, gamma, mode)} of the first volume in a saved .blend."""
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    settings = bpy.data.volumes[0].mida
    return {region: ((round(style.range_low, 4), round(style.range_high, 4)), round(style.gamma, 4), style.mode)
            for region, style in (("outside", settings.outside), ("inside", settings.inside))}


def test_style_options_address_their_region(capsys, tmp_path, volume_file):
    """On a .blend the plain options set the outside region and leave a painted window's inside style;
    --inside-* set the inside. A .vdb's new scene starts with both regions alike."""
    import bpy
    scene = tmp_path / "scene.blend"
    assert run_main(capsys, "render", volume_file, "-o", tmp_path / "a.png", "--size", 8, 8,
                    "--range", 100, 900, "--save-blend", scene)[0] == 0
    assert saved_styles(scene) == {"outside": ((100, 900), 0.0, "mida"), "inside": ((100, 900), 0.0, "mida")}
    inside = bpy.data.volumes[0].mida.inside
    inside.range_low, inside.range_high, inside.gamma = 600.0, 700.0, 0.5       # the painted window's style
    bpy.ops.wm.save_mainfile()
    code, out, err = run_main(capsys, "render", scene, "-o", tmp_path / "b.png", "--size", 8, 8, "--range", 200, 800,
                              "--gamma", -0.5, "--save-blend", tmp_path / "outside.blend")
    assert code == 0, err
    assert saved_styles(tmp_path / "outside.blend") == {"outside": ((200, 800), -0.5, "mida"),
                                                        "inside": ((600, 700), 0.5, "mida")}
    code, out, err = run_main(capsys, "render", scene, "-o", tmp_path / "c.png", "--size", 8, 8, "--inside-range",
                              300, 400, "--inside-mode", "mip", "--save-blend", tmp_path / "inside.blend")
    assert code == 0, err
    assert saved_styles(tmp_path / "inside.blend") == {"outside": ((100, 900), 0.0, "mida"),
                                                       "inside": ((300, 400), 0.5, "mip")}
    code, out, err = run_main(capsys, "render", volume_file, "-o", tmp_path / "d.png", "--size", 8, 8, "--range",
                              100, 900, "--inside-range", 300, 400, "--save-blend", tmp_path / "vdb.blend")
    assert code == 0, err
    assert saved_styles(tmp_path / "vdb.blend") == {"outside": ((100, 900), 0.0, "mida"),
                                                    "inside": ((300, 400), 0.0, "mida")}
    code, out, err = run_main(capsys, "render", scene, "-o", tmp_path / "e.png", "--inside-range", 5, 5)
    assert "argument --inside-range: LO must be below HI, got 5 5" in error_line(code, err)


def test_an_option_that_changes_nothing_is_refused(capsys, tmp_path, volume_file):
    """A DVR style draws its colour ramp: --gamma and --base-color would change nothing there."""
    import bpy
    from mida_paint.operators import window_presets
    scene = tmp_path / "dvr.blend"
    assert run_main(capsys, "render", volume_file, "-o", tmp_path / "a.png", "--size", 8, 8,
                    "--save-blend", scene)[0] == 0
    bpy.ops.wm.open_mainfile(filepath=str(scene), load_ui=False)
    assert window_presets.apply_window_preset(bpy.data.volumes[0].mida.outside, "CT Skin")     # DVR with a ramp
    bpy.ops.wm.save_mainfile()
    os.remove(tmp_path / "a.png")
    before = sorted(os.listdir(tmp_path))
    for option, values in (("--gamma", [0.3]), ("--base-color", [1, 0, 0])):
        code, out, err = run_main(capsys, "render", scene, "-o", tmp_path / "x.png", option, *values)
        assert error_line(code, err) == (
            f"mida_paint: error: {option} changes nothing: the outside region of head renders in DVR (1D TF) mode, "
            "which does not use it as the region is set up (modes that can: "
            f"{'MIDA' if option == '--gamma' else 'MIDA, DVR (1D TF), MIP, MinIP, Isosurface, Cinematic'}; --mode sets the mode)")
        assert sorted(os.listdir(tmp_path)) == before
    code, out, err = run_main(capsys, "render", scene, "-o", tmp_path / "x.png", "--size", 8, 8, "--mode", "mida",
                              "--gamma", 0.3, "--inside-gamma", -0.2, "--save-blend", tmp_path / "mida.blend")
    assert code == 0, err
    assert saved_styles(tmp_path / "mida.blend") == {"outside": ((-400, 200), 0.3, "mida"),
                                                     "inside": (saved_styles(scene)["inside"][0], -0.2, "mida")}


def test_an_option_is_taken_where_the_registry_says_its_mode_reads_it(empty_scene):
    """Styles without a ramp: the probe of what a mode draws agrees with the properties its
    registry entry lists."""
    import bpy
    from mida_paint import modes
    from mida_paint.operators import cli
    style = bpy.data.volumes.new("v").mida.outside
    for name, mode in modes.MODES.items():
        style.mode = name
        for option, properties in cli.STYLE_OPTIONS[1:]:
            assert cli.uses_option(style, option) == set(properties).issubset(mode.properties), (name, option)


def test_a_vdb_from_an_import_renders_with_the_import_look(capsys, tmp_path, empty_scene):
    """The import's .blend gives a CT its window presets; a scene built from the .vdb it wrote gets the same."""
    import scan_files
    source = scan_files.write_dicom_series(tmp_path / "ct", scan_files.phantom((12, 10, 8)), np.eye(4))
    code, out, err = run_main(capsys, "import", source, "-o", tmp_path / "head.vdb", "--save-blend",
                              tmp_path / "import.blend")
    assert code == 0, err
    code, out, err = run_main(capsys, "render", tmp_path / "head.vdb", "-o", tmp_path / "x.png", "--size", 8, 8,
                              "--save-blend", tmp_path / "render.blend")
    assert code == 0, err

    def look(blend):
        import bpy
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
        settings = bpy.data.volumes[0].mida
        styles = [{k: v for k, v in s.values().items() if k != "ramp"} | {"ramp": s.ramp_points()}
                  for s in (settings.outside, settings.inside)]
        return settings.modality, settings.units, styles
    imported, rendered = look(tmp_path / "import.blend"), look(tmp_path / "render.blend")
    assert imported[:2] == ("CT", "HU") and imported[2][0]["mode"] == "dvr"
    assert rendered == imported


# ---------------------------------------------------------------- the looks a render can set (issue 20.5)
# Each option's frame (the engine's colour and depth, as render_engine.CAPTURE_HOOKS get them) equals the
# frame of the scene a script builds the same way through the add-on's operators and properties, and
# differs from the frame without it.

SIDE = 16


def cli_frame(capsys, tmp_path, source, *options):
    """The frame `render SOURCE -o X.png --size 16 16 OPTIONS` renders (in this process)."""
    with helpers.FrameCapture() as capture:
        code, out, err = run_main(capsys, "render", source, "-o", tmp_path / "cli.png", "--size", SIDE, SIDE,
                                  *options)
    assert code == 0, err
    assert len(capture.frames) == 1
    return capture.frames[0]


def script_scene(vdb_path):
    """The scene `render VDB` builds, by a script: the volume (cli.new_volume_scene, as the CLI's
    documented entry), the histogram's ranges, the frame size."""
    import bpy
    from mida_paint.engine.ranges import set_ranges_from_histogram
    from mida_paint.operators import cli
    obj = cli.new_volume_scene(str(vdb_path))
    assert set_ranges_from_histogram(obj.data) == ""
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = SIDE
    scene.render.resolution_percentage = 100
    return obj, scene


def script_frame(obj):
    """The script's frame through the orbit camera the CLI places for a .vdb."""
    from mida_paint.operators import cli
    cli.place_orbit_camera(obj, *cli.DEFAULT_ORBIT)
    return helpers.render_frame()


def assert_same_frame(a, b):
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def assert_other_frame(a, b):
    assert np.abs(a[0] - b[0]).max() > 0.02


def test_preset_sets_both_regions_of_a_vdb_and_inside_preset_the_inside(capsys, tmp_path, volume_file):
    from mida_paint.operators import window_presets
    plain = cli_frame(capsys, tmp_path, volume_file)
    both = cli_frame(capsys, tmp_path, volume_file, "--preset", "CT Bone")
    split = cli_frame(capsys, tmp_path, volume_file, "--preset", "CT Soft Tissue", "--inside-preset", "CT Bone",
                      "--shade", "off")
    obj, _scene = script_scene(volume_file)
    for region in (obj.data.mida.outside, obj.data.mida.inside):
        assert window_presets.apply_window_preset(region, "CT Bone")
    assert_same_frame(both, script_frame(obj))
    obj, _scene = script_scene(volume_file)
    assert window_presets.apply_window_preset(obj.data.mida.outside, "CT Soft Tissue")
    assert window_presets.apply_window_preset(obj.data.mida.inside, "CT Bone")
    assert obj.data.mida.outside.shade and obj.data.mida.inside.shade
    obj.data.mida.outside.shade = obj.data.mida.inside.shade = False    # the options change what it set
    assert_same_frame(split, script_frame(obj))
    assert_other_frame(both, plain)
    assert_other_frame(split, both)


def test_render_samples_and_shading(capsys, tmp_path, volume_file):
    one = cli_frame(capsys, tmp_path, volume_file, "--render-samples", 1)
    three = cli_frame(capsys, tmp_path, volume_file, "--render-samples", 3)
    shaded = cli_frame(capsys, tmp_path, volume_file, "--shade", "on", "--inside-shade", "off")
    obj, scene = script_scene(volume_file)
    scene.mida.render_samples = 3
    assert_same_frame(three, script_frame(obj))
    obj, scene = script_scene(volume_file)
    obj.data.mida.outside.shade = True
    assert_same_frame(shaded, script_frame(obj))
    assert_other_frame(one, three)          # jittered: the mean of 3 frames is not the first
    assert_other_frame(shaded, three)


def test_light_scene_on_a_blend_with_a_sun(capsys, tmp_path, volume_file):
    import bpy
    blend = tmp_path / "lit.blend"
    assert run_main(capsys, "render", volume_file, "-o", tmp_path / "a.png", "--size", 8, 8, "--shade", "on",
                    "--save-blend", blend)[0] == 0
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.3, 1.1, 0.0)
    bpy.context.scene.collection.objects.link(sun)
    bpy.ops.wm.save_mainfile()
    headlit = cli_frame(capsys, tmp_path, blend)
    lit = cli_frame(capsys, tmp_path, blend, "--light", "scene", "--inside-light", "scene")
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.render.resolution_x = scene.render.resolution_y = SIDE
    for region in (bpy.data.volumes[0].mida.outside, bpy.data.volumes[0].mida.inside):
        region.light_source = 'SCENE'
    assert_same_frame(lit, helpers.render_frame())
    assert_other_frame(lit, headlit)


def test_cut_planes_and_boxes_in_the_volume_coordinates(capsys, tmp_path, volume_file):
    """A plane keeping x >= 8 and a crop box (an inverted box) with a grey cap, as the Cutters panel's
    operator adds them with the Empties placed by hand; a box hiding a corner."""
    import bpy
    from mathutils import Matrix
    plain = cli_frame(capsys, tmp_path, volume_file)
    cut = cli_frame(capsys, tmp_path, volume_file, "--cut", "plane", 2, 0, 0, 16, "--cut", "crop", -1, 2, 3, 20, 12,
                    20, "--cap", "grey")
    box = cli_frame(capsys, tmp_path, volume_file, "--cut", "box", 6, 6, 10, 20, 20, 30)
    obj, scene = script_scene(volume_file)
    bpy.context.view_layer.objects.active = obj
    for placed in (((0, 0, 1, 8), (0, 1, 0, 0), (-1, 0, 0, 0), (0, 0, 0, 1)),          # z along +x, at x = 8
                   ((10.5, 0, 0, 9.5), (0, 5, 0, 7), (0, 0, 8.5, 11.5), (0, 0, 0, 1))):
        assert bpy.ops.mida.cutter_add(shape='PLANE' if placed[0][2] else 'BOX') == {'FINISHED'}
        entry = obj.mida_cut.cutters[-1]
        entry.object.matrix_world = Matrix(placed)
        entry.object.empty_display_size = 1.0
        entry.cap = 'GREY'
    entry.invert = True
    assert_same_frame(cut, script_frame(obj))
    obj, scene = script_scene(volume_file)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mida.cutter_add(shape='BOX') == {'FINISHED'}
    obj.mida_cut.cutters[0].object.matrix_world = Matrix(((7, 0, 0, 13), (0, 7, 0, 13), (0, 0, 10, 20), (0, 0, 0, 1)))
    obj.mida_cut.cutters[0].object.empty_display_size = 1.0
    assert_same_frame(box, script_frame(obj))
    assert_other_frame(cut, plain)
    assert_other_frame(box, plain)


def test_slices_through_a_point_or_the_centre(capsys, tmp_path, volume_file):
    import bpy
    from mida_paint.operators import cli
    plain = cli_frame(capsys, tmp_path, volume_file)
    at_point = cli_frame(capsys, tmp_path, volume_file, "--slices", 5, 6, 7)
    centred = cli_frame(capsys, tmp_path, volume_file, "--slices")
    grid = cli.loaded_volume(bpy.data.objects["head"]).grid
    centre = grid.index_to_object @ np.append((np.array(grid.shape) - 1) / 2.0, 1.0)
    assert_same_frame(centred, cli_frame(capsys, tmp_path, volume_file, "--slices", *centre[:3]))
    obj, scene = script_scene(volume_file)
    bpy.context.view_layer.objects.active = obj
    scene.cursor.location = (5, 6, 7)
    assert bpy.ops.mida.add_orthogonal_slices() == {'FINISHED'}
    assert len(obj.data.mida.slices) == 3
    assert_same_frame(at_point, script_frame(obj))
    assert_other_frame(at_point, plain)
    assert_other_frame(at_point, centred)


def test_labels_from_a_segmentation_or_a_label_map(capsys, tmp_path, volume_file):
    """A NIfTI segmentation on the scan's voxels, imported for the run only, and the map .vdb that
    `import --labels-for` writes of it, each draw the labels in their colours as the inside region,
    as the Labels panel's import with Inside Region: Labels and the Label Colours mode do."""
    import bpy
    import tempfile
    from test_label_import import write_nifti_labels
    from mida_paint.operators import cli
    grid = cli.loaded_volume(cli.new_volume_scene(str(volume_file))).grid
    data = np.zeros(grid.shape, np.uint8)
    data[4:14, 3:12, 2:10] = 3
    data[12:20, 8:16, 6:14] = 8
    seg = write_nifti_labels(tmp_path / "organs.nii.gz", data, grid.index_to_object, np.uint8)
    temporary = set(os.listdir(tempfile.gettempdir()))
    plain = cli_frame(capsys, tmp_path, volume_file, "--mode", "hidden")
    from_seg = cli_frame(capsys, tmp_path, volume_file, "--mode", "hidden", "--labels", seg)
    assert set(os.listdir(tempfile.gettempdir())) == temporary       # the run's import is gone
    maps = tmp_path / "maps"
    code, out, err = run_main(capsys, "import", seg, "--labels-for", volume_file, "-o", maps / "organs.vdb")
    assert code == 0, err
    from_map = cli_frame(capsys, tmp_path, volume_file, "--mode", "hidden", "--labels", maps / "organs.vdb")
    obj, scene = script_scene(volume_file)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.mida.import_label_map(filepath=seg) == {'FINISHED'}
    assert [lb.map_value for lb in obj.data.mida.labels] == [1, 2]
    obj.data.mida.region_source = 'LABELS'
    obj.data.mida.outside.mode = 'hidden'
    obj.data.mida.inside.mode = 'labels'
    script = script_frame(obj)
    assert_same_frame(from_seg, script)
    assert_same_frame(from_map, script)
    assert plain[0][..., :3].max() == 0.0 and script[0][..., :3].max() > 0.2      # the labels alone, on black


def test_cuts_and_slices_follow_the_volume_of_an_imported_blend(capsys, tmp_path, empty_scene):
    """The import's .blend holds the volume scaled to metres and centred: --cut and --slices still take the
    volume's own coordinates (the scan's millimetres), so a point's side of the plane is its side in them."""
    import bpy
    import scan_files
    from mida_paint.engine import snapshot
    source = scan_files.write_dicom_series(tmp_path / "ct", scan_files.phantom((12, 10, 8)), np.eye(4))
    assert run_main(capsys, "import", source, "-o", tmp_path / "ct.vdb", "--save-blend", tmp_path / "ct.blend")[0] == 0
    code, out, err = run_main(capsys, "render", tmp_path / "ct.blend", "-o", tmp_path / "x.png", "--size", 8, 8,
                              "--cut", "plane", 1, 2, -2, 3, "--slices", 4, 5, 3,
                              "--save-blend", tmp_path / "cut.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "cut.blend"))
    volume = next(o for o in bpy.data.objects if o.type == 'VOLUME')
    to_world = np.array(volume.matrix_world)
    assert abs(np.linalg.det(to_world[:3, :3]) - 1e-9) < 1e-15 and np.abs(to_world[:3, 3]).max() > 1e-4
    (cutter,) = volume.mida_cut.cutters
    world_to_unit = np.linalg.inv(np.array(cutter.object.matrix_world))
    points = np.random.default_rng(3).uniform(-20, 20, (200, 3))
    unit_z = (world_to_unit @ to_world @ np.c_[points, np.ones(len(points))].T)[2]
    kept = points @ np.array([1.0, 2.0, -2.0]) >= 3.0
    assert np.array_equal(unit_z >= 0.0, kept)
    # the axial slice passes through the point, in the volume's coordinates, with the normal its S axis
    axial = next(s for s in volume.data.mida.slices if "Axial" in s.name)
    frame = snapshot.slice_frame(axial.object)
    centre_local = np.linalg.inv(to_world) @ np.append(frame[:3, 3], 1.0)
    normal_local = np.linalg.inv(to_world[:3, :3]) @ frame[:3, 2]
    assert abs(np.dot(centre_local[:3] - (4, 5, 3), normal_local)) < 1e-6 * np.linalg.norm(normal_local)


def test_render_samples_are_refused_where_every_sample_is_the_same_frame(capsys, tmp_path, volume_file):
    import bpy
    blend = tmp_path / "still.blend"
    assert run_main(capsys, "render", volume_file, "-o", tmp_path / "a.png", "--size", 8, 8,
                    "--save-blend", blend)[0] == 0
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    bpy.context.scene.mida.use_jitter = False
    bpy.ops.wm.save_mainfile()
    code, out, err = run_main(capsys, "render", blend, "-o", tmp_path / "b.png", "--render-samples", 4)
    assert error_line(code, err) == ("mida_paint: error: --render-samples changes nothing: the scene's jitter is off "
                                     "and no style is path-traced, so every sample would be the same frame")
    # a path-traced style's samples differ without jitter
    code, out, err = run_main(capsys, "render", blend, "-o", tmp_path / "b.png", "--size", 8, 8, "--mode", "cinematic",
                              "--render-samples", 2, "--save-blend", tmp_path / "mc.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "mc.blend"))
    assert bpy.context.scene.mida.render_samples == 2


def test_labels_cut_and_slices_go_to_the_first_volume_of_a_blend(capsys, tmp_path, volume_file):
    import bpy
    from test_label_import import write_nifti_labels
    from mida_paint.operators import cli
    blend = tmp_path / "two.blend"
    assert run_main(capsys, "render", volume_file, "-o", tmp_path / "a.png", "--size", 8, 8,
                    "--save-blend", blend)[0] == 0
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    first = bpy.data.objects["head"]
    second = bpy.data.objects.new("other", first.data.copy())
    bpy.context.scene.collection.objects.link(second)
    bpy.ops.wm.save_mainfile()
    grid = cli.loaded_volume(first).grid
    data = np.zeros(grid.shape, np.uint8)
    data[4:12, 4:12, 4:12] = 1
    seg = write_nifti_labels(tmp_path / "ball.nii.gz", data, grid.index_to_object, np.uint8)
    assert run_main(capsys, "import", seg, "--labels-for", volume_file, "-o", tmp_path / "ball.vdb")[0] == 0
    code, out, err = run_main(capsys, "render", blend, "-o", tmp_path / "b.png", "--size", 8, 8, "--labels",
                              tmp_path / "ball.vdb", "--cut", "plane", 0, 0, 1, 4, "--slices",
                              "--save-blend", tmp_path / "out.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "out.blend"))
    first, second = bpy.data.objects["head"], bpy.data.objects["other"]
    assert [lb.name for lb in first.data.mida.labels] == ["Label 1"] and first.data.mida.region_source == 'LABELS'
    assert first.data.mida.inside.mode == 'labels' and first.data.mida.outside.mode == 'mida'
    assert len(first.mida_cut.cutters) == 1 and len(first.data.mida.slices) == 3
    assert not len(second.data.mida.labels) and second.data.mida.region_source == 'ENVELOPE'
    assert second.data.mida.inside.mode == 'mida' and not len(second.mida_cut.cutters)
    assert not len(second.data.mida.slices)


def test_the_look_options_through_mida(tmp_path, volume_file):
    """./mida with the look options: its own lines only, exit 0; a bad one: exit 1 and one line."""
    code, out = run_mida("render", volume_file, "-o", tmp_path / "look.png", "--size", 16, 16, "--preset", "CT Bone",
                         "--cut", "plane", 0, 1, 0, 5, "--cap", "grey", "--slices", "--render-samples", 2)
    assert code == 0, out
    assert_own_lines_only(out)
    assert png_pixels(tmp_path / "look.png").shape[:2] == (16, 16)
    code, out = run_mida("render", volume_file, "-o", tmp_path / "bad.png", "--cut", "plane", 0, 1, 0)
    assert code == 1 and out == "mida_paint: error: render: argument --cut: plane takes 4 numbers (NX NY NZ D), " \
                                "got 3\n"
    assert not (tmp_path / "bad.png").exists()
