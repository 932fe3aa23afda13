"""Loads the repository as the package `mida_paint` inside the bpy module and registers it.

The add-on itself uses relative imports only; the tests reach its bpy-free
modules through this package too.
"""

import importlib.util
import os
import shutil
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


@pytest.fixture(scope="session", autouse=True)
def _children_tmpdir(tmp_path_factory):
    """TMPDIR of the processes tests start: a folder under pytest's base temp, so that a child's
    leftovers never reach the system's /tmp (pytest keeps only its last few base temps)."""
    folder = tmp_path_factory.getbasetemp() / "children_tmp"
    folder.mkdir(exist_ok=True)
    saved = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(folder)
    yield folder
    if saved is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = saved


def _blender_tempdirs(folder):
    """Blender session folders (blender_XXXXXX) in folder, but this process's own."""
    own = os.path.normpath(sys.modules["bpy"].app.tempdir) if "bpy" in sys.modules else None
    return {p for p in folder.glob("blender_*") if os.path.normpath(p) != own}


@pytest.fixture(autouse=True)
def _no_blender_tempdir_left(request, _children_tmpdir):
    """A Blender process a test starts removes its session folder when it exits normally; one that
    ends through os._exit or a crash leaves it: that test fails (and the folder is removed), unless
    it is marked crashing_child (its child's crash is what it shows)."""
    before = _blender_tempdirs(_children_tmpdir)
    yield
    left = _blender_tempdirs(_children_tmpdir) - before
    for path in left:
        shutil.rmtree(path, ignore_errors=True)
    if left and request.node.get_closest_marker("crashing_child") is None:
        pytest.fail(f"a child process left Blender's temporary folder {', '.join(sorted(p.name for p in left))} "
                    "(it ended without Blender's cleanup: os._exit or a crash)")


def _loaded(name):
    """The extension's module `name` if some test imported it already: state exists only there."""
    return sys.modules.get(f"mida_paint.{name}")


@pytest.fixture(autouse=True)
def _extension_state():
    """Every test starts from the extension's module state of a fresh session, and the hooks it
    added are gone after it: the volume cache's limits (a preference a render wrote; commit
    5ce3ca3), its entries and counters, the engine's baked fields, lookup textures and final
    renderer, the panel's messages, the brush preview, the last frame's times, the capture and
    pass hooks, the bake mode, the histogram previews' caches and the import dialog's series menu.
    Compiled shaders stay (recompiling costs seconds a test; tests that count compilations clear
    them themselves). Only modules already imported are touched."""
    volume_cache = _loaded("engine.volume_cache")
    if volume_cache is not None:
        volume_cache.clear()
        volume_cache.set_limits(**volume_cache.DEFAULT_LIMITS)
        for name in volume_cache.counters:
            volume_cache.counters[name] = 0
    status = _loaded("engine.status")
    if status is not None:
        status.clear()
    envelope_gpu = _loaded("engine.envelope_gpu")
    if envelope_gpu is not None:
        envelope_gpu.release()
        envelope_gpu._forced_viewport_bakes.clear()
        envelope_gpu._mode.final = False
    frame = _loaded("engine.frame")
    if frame is not None:
        frame.release_textures()
        frame._inverses.clear()
    for name in ("engine.preview", "paint.preview"):
        preview = _loaded(name)
        if preview is not None:
            preview.clear()
            if hasattr(preview, "include_in_final_renders"):
                preview.include_in_final_renders = False
    render_engine = _loaded("engine.render_engine")
    hooks = None
    if render_engine is not None:
        render_engine._final_renderer.clear()
        render_engine.last_frame_times.clear()
        hooks = (list(render_engine.CAPTURE_HOOKS), list(render_engine.PASS_HOOKS))
    histograms = _loaded("ui.histogram_images")
    if histograms is not None:
        histograms._slot_keys.clear()
        histograms._samples.clear()
    import_ops = _loaded("operators.import_ops")
    if import_ops is not None:
        import_ops._series_menu.update(key=None, items=[])
    yield
    render_engine = _loaded("engine.render_engine")
    if render_engine is not None:
        capture, passes = hooks if hooks is not None else ([], [])
        render_engine.CAPTURE_HOOKS[:] = capture
        render_engine.PASS_HOOKS[:] = passes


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
