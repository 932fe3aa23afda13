"""Builds the extension zip with Blender's own CLI, validates it, installs it into a
fresh bpy process (its own user resources) and renders a small volume with it.

This checks the shipped package, not the checkout: manifest, exclusions, relative
imports and registration through Blender's extension system.
"""

import json
import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _bpy_scripts():
    import importlib.util
    spec = importlib.util.find_spec("bpy")
    assert spec is not None and spec.origin, "bpy is not installed"
    bpy_dir = os.path.dirname(spec.origin)
    versions = sorted(d for d in os.listdir(bpy_dir) if d[:1].isdigit() and
                      os.path.isdir(os.path.join(bpy_dir, d, "scripts")))
    assert versions, f"no <version>/scripts folder in {bpy_dir}"
    return os.path.join(bpy_dir, versions[-1], "scripts")


SCRIPTS = _bpy_scripts()
BLENDER_EXT = os.path.join(SCRIPTS, "addons_core", "bl_pkg", "cli", "blender_ext.py")
VALID_TAGS = os.path.join(SCRIPTS, "modules", "_bpy_internal", "extensions", "tags.py")


def _manifest():
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as fh:
        return tomllib.load(fh)


def _run(args, timeout=120, env=None):
    proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)
    output = f"$ {' '.join(args)}\n--- stdout ---\n{proc.stdout}\n--- stderr ---\n{proc.stderr}"
    return proc.returncode, output


def build_zip(output_dir):
    """Build (the same command as `make dist`) and validate; returns the zip path."""
    os.makedirs(output_dir, exist_ok=True)
    code, out = _run([sys.executable, BLENDER_EXT, "build", "--source-dir", ROOT,
                      "--output-dir", str(output_dir), f"--valid-tags={VALID_TAGS}"])
    assert code == 0, out
    manifest = _manifest()
    path = os.path.join(str(output_dir), f"{manifest['id']}-{manifest['version']}.zip")
    assert os.path.isfile(path), out
    code, out = _run([sys.executable, BLENDER_EXT, "validate", f"--valid-tags={VALID_TAGS}", path])
    assert code == 0, out
    return path


CHILD = textwrap.dedent(r'''
    import json, os, sys, traceback
    zip_path, work = sys.argv[1], sys.argv[2]
    result = {}
    try:
        import bpy
        import numpy as np
        import addon_utils

        bpy.ops.extensions.package_install_files(
            filepath=zip_path, repo="user_default", enable_on_install=True)
        module = "bl_ext.user_default.mida_paint"
        result["enabled"] = module in {a.module for a in bpy.context.preferences.addons}
        result["loaded"] = bool(addon_utils.check(module)[1])
        result["engine"] = "MIDA" in {getattr(c, "bl_idname", None) for c in bpy.types.RenderEngine.__subclasses__()}
        result["file"] = getattr(sys.modules.get(module), "__file__", None)

        # The readers must come from the wheels the extension installed, not from this venv:
        # hide the venv's site-packages (bpy and numpy are loaded already).
        sys.path[:] = [p for p in sys.path if not p.rstrip("/").endswith("site-packages") or "extensions" in p]
        bpy.ops.wm.save_as_mainfile(filepath=os.path.join(work, "import.blend"))
        imported = {}
        for name in ("scan.nii.gz", "dicom"):
            bpy.ops.mida.import_volume(filepath=os.path.join(work, name))
            obj = bpy.context.active_object
            imported[name] = [obj.data.filepath, obj.data.mida.modality]
        result["imported"] = imported
        result["readers"] = [sys.modules[m].__file__ for m in ("pydicom", "nibabel")]

        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.utils.expose_bundled_modules()
        import openvdb
        rng = np.random.default_rng(7)
        values = np.zeros((16, 16, 16), np.float32)
        values[4:12, 4:12, 4:12] = rng.uniform(0.5, 1.0, (8, 8, 8))
        grid = openvdb.FloatGrid(0.0)
        grid.copyFromArray(values, tolerance=0.0)
        grid.name = "density"
        grid.transform = openvdb.createLinearTransform(voxelSize=1.0 / 16.0)
        vdb_path = os.path.join(work, "random.vdb")
        openvdb.write(vdb_path, grids=[grid])

        scene = bpy.context.scene
        volume = bpy.data.volumes.new("Random")
        volume.filepath = vdb_path
        obj = bpy.data.objects.new("Random", volume)
        scene.collection.objects.link(obj)
        obj.location = (-0.5, -0.5, -0.5)     # the grid spans 0..1: center it on the origin

        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        scene.collection.objects.link(cam)
        cam.location = (1.2, -1.8, 0.9)
        cam.rotation_euler = (-cam.location).to_track_quat('-Z', 'Y').to_euler()
        scene.camera = cam

        scene.render.engine = 'MIDA'
        result["scene_engine"] = scene.render.engine
        scene.render.resolution_x = scene.render.resolution_y = 32
        scene.render.resolution_percentage = 100
        scene.render.film_transparent = True
        scene.render.image_settings.file_format = 'PNG'
        scene.render.image_settings.color_mode = 'RGBA'
        png = os.path.join(work, "render.png")
        scene.render.filepath = png
        result["render"] = sorted(bpy.ops.render.render(write_still=True))
        result["png"] = png if os.path.isfile(png) else None
    except Exception:
        result["error"] = traceback.format_exc()
    print("RESULT " + json.dumps(result), flush=True)
    # os._exit skips Blender's removal of its session folder (blender_XXXXXX): remove it here
    tempdir = os.path.normpath(sys.modules["bpy"].app.tempdir) if "bpy" in sys.modules else ""
    if os.path.basename(tempdir).startswith("blender_"):
        import shutil
        shutil.rmtree(tempdir, ignore_errors=True)
    os._exit(0)    # skip bpy's slow interpreter teardown
''')


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    return build_zip(tmp_path_factory.mktemp("dist"))


def test_bundled_wheels_are_the_pinned_reader_versions():
    """The manifest's wheels are exactly tools/wheels.txt's pins, and the test venv has the same versions."""
    from importlib.metadata import version
    pins = {}
    for line in open(os.path.join(ROOT, "tools", "wheels.txt")):
        line = line.split("#")[0].strip()
        if line:
            name, pinned = line.split("==")
            pins[name.lower().replace("-", "_")] = pinned
    wheels = {os.path.basename(w).split("-")[0].lower(): os.path.basename(w).split("-")[1]
              for w in _manifest()["wheels"]}
    assert wheels == pins
    for name in ("pydicom", "nibabel", "pynrrd", "tifffile"):
        assert version(name) == pins[name], name
    for w in _manifest()["wheels"]:
        assert os.path.isfile(os.path.join(ROOT, w)), f"{w} missing: run tools/setup.sh"


def test_zip_contents(package):
    names = zipfile.ZipFile(package).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    for required in ("engine/render_engine.py", "props.py"):
        assert required in names, names
    banned_roots = (".venv", ".git", ".ci", ".pytest_cache", ".cache", "bench", "docs",
                    "tests", "tools", "examples", "dist", "out")
    for name in names:
        parts = name.split("/")
        assert parts[0] not in banned_roots, name
        assert "__pycache__" not in parts and not name.endswith((".pyc", ".zip")), name
    assert "mida" not in names and "Makefile" not in names


def test_install_and_render(package, tmp_path):
    resources = tmp_path / "user_resources"
    resources.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(resources))
    for var in ("BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS", "BLENDER_USER_EXTENSIONS",
                "BLENDER_USER_DATAFILES", "PYTHONPATH"):
        env.pop(var, None)
    import scan_files
    values = scan_files.phantom()
    scan_files.write_nifti(tmp_path / "scan.nii.gz", values, scan_files.oblique_affine())
    scan_files.write_dicom_series(tmp_path / "dicom", values, scan_files.oblique_affine())
    script = tmp_path / "install_and_render.py"
    script.write_text(CHILD)
    code, out = _run([sys.executable, str(script), package, str(tmp_path)], timeout=180, env=env)
    lines = [line for line in out.splitlines() if line.startswith("RESULT ")]
    assert code == 0 and lines, out
    result = json.loads(lines[-1][len("RESULT "):])
    assert "error" not in result, result.get("error", "") + "\n" + out
    assert result["enabled"] and result["loaded"], out
    assert result["file"] and result["file"].startswith(str(resources)), out
    assert result["engine"] and result["scene_engine"] == "MIDA", out
    assert result["imported"] == {"scan.nii.gz": ["//scan.vdb", ""], "dicom": ["//dicom.vdb", "CT"]}, out
    for path in result["readers"]:       # the bundled wheels, installed by Blender into the user resources
        assert path.startswith(str(resources)), (path, out)
    assert result["render"] == ["FINISHED"] and result["png"], out

    import bpy
    image = bpy.data.images.load(result["png"])
    try:
        assert tuple(image.size) == (32, 32)
        pixels = np.empty(32 * 32 * 4, np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    rgba = pixels.reshape(32, 32, 4)
    alpha = rgba[..., 3]
    lit = (alpha > 0.05) & (rgba[..., :3].max(axis=-1) > 0.02)
    assert lit.any(), f"the render is empty\n{out}"
    assert (alpha < 0.01).any(), f"the volume covers the whole image\n{out}"
    assert lit.sum() < 32 * 32, out
