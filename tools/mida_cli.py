"""Runs the add-on's command line through the bpy module (used by ./mida)."""

import importlib.util
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_addon():
    spec = importlib.util.spec_from_file_location(
        "mida_paint", os.path.join(ROOT, "__init__.py"), submodule_search_locations=[ROOT])
    module = importlib.util.module_from_spec(spec)
    sys.modules["mida_paint"] = module
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    import bpy  # noqa: F401  (Blender as a Python module)
    addon = load_addon()
    addon.register()
    from mida_paint.operators import cli
    code = cli.main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(code)   # skip bpy's slow and noisy interpreter teardown
