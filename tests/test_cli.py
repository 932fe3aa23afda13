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
