"""Loads the repository as the package `mida_paint` inside the bpy module and registers it.

The add-on itself uses relative imports only; the tests reach its bpy-free
modules through this package too.
"""

import importlib.util
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_package():
    if "mida_paint" in sys.modules:
        return sys.modules["mida_paint"]
    spec = importlib.util.spec_from_file_location(
        "mida_paint", os.path.join(ROOT, "__init__.py"), submodule_search_locations=[ROOT])
    module = importlib.util.module_from_spec(spec)
    sys.modules["mida_paint"] = module
    spec.loader.exec_module(module)
    return module


mida_paint = _load_package()


@pytest.fixture(scope="session")
def addon():
    import bpy
    mida_paint.register()
    yield mida_paint
    mida_paint.unregister()


@pytest.fixture
def empty_scene(addon):
    import bpy
    bpy.ops.wm.read_homefile(use_empty=True)
    from mida_paint.engine import volume_cache, status
    status.begin_frame()
    yield bpy.context.scene
