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
    code, out = run_mida("render", blend, "-o", tmp_path / "anim_####.png", "--frames", 1, 3,
                         "--orbit", 90, 10, "--size", 32, 24)
    assert code == 0, out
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
