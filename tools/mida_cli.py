"""Runs the add-on's command line through the bpy module (used by ./mida)."""

import atexit
import importlib.util
import os
import shutil
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_addon():
    """Import the repository as the package mida_paint. Its register() is undone at exit,
    before the bpy module's own exit handler (atexit runs last-in first-out), so the add-on's
    GPU objects are freed before Blender checks for leaks ("Not freed memory blocks")."""
    spec = importlib.util.spec_from_file_location(
        "mida_paint", os.path.join(ROOT, "__init__.py"), submodule_search_locations=[ROOT])
    module = importlib.util.module_from_spec(spec)
    sys.modules["mida_paint"] = module
    spec.loader.exec_module(module)
    atexit.register(_unregister_at_exit, module)
    return module


def _unregister_at_exit(module):
    try:
        if getattr(module, "_modules", None):
            module.unregister()
            module._modules = None
    except Exception:   # exiting anyway; an add-on already unregistered by the script
        pass


def remove_session_tempdir():
    """Blender removes its per-session temporary folder (blender_XXXXXX) at a normal exit;
    os._exit skips that, so remove it here (only a folder of that name)."""
    import bpy
    tempdir = os.path.normpath(bpy.app.tempdir or "")
    if os.path.basename(tempdir).startswith("blender_") and os.path.isdir(tempdir):
        shutil.rmtree(tempdir, ignore_errors=True)


if __name__ == "__main__":
    import bpy  # noqa: F401  (Blender as a Python module)
    addon = load_addon()
    addon.register()
    from mida_paint.operators import cli
    code = cli.main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    remove_session_tempdir()
    os._exit(code)   # skip bpy's slow and noisy interpreter teardown
