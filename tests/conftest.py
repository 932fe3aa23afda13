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


# MIDA_FRAME_DIGESTS=<file>: append "<test id> <n> <sha256 of colour and depth>" for every frame the
# engine writes, so that a refactoring can show its frames bit-identical to the code before it
# (tools/compare_frame_digests.py compares two such files).
_DIGESTS = os.environ.get("MIDA_FRAME_DIGESTS")


@pytest.fixture(autouse=True)
def _frame_digests(request):
    if not _DIGESTS:
        yield
        return
    import hashlib
    from mida_paint.engine import render_engine
    count = [0]

    def record(color, depth):
        digest = hashlib.sha256(color.tobytes() + depth.tobytes()).hexdigest()[:16]
        with open(_DIGESTS, "a", encoding="utf-8") as fh:
            fh.write(f"{request.node.nodeid} {count[0]} {digest}\n")
        count[0] += 1

    render_engine.CAPTURE_HOOKS.append(record)
    try:
        yield
    finally:
        render_engine.CAPTURE_HOOKS.remove(record)
