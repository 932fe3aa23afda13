"""What opening a volume costs: the default range only when it is needed, and Blender's own copy of
the grid freed in background renders (bench/ttff.py measures both on 512^3)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import helpers

from mida_paint.engine import render_engine, volume_cache
from mida_paint.volume import stats

MiB = 2**20
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def ramp_volume(shape=(24, 16, 16), seed=3):
    """Smooth values with a background floor, so the default range is not the full range. Whole 8^3
    leaves, written with a background below every value (write_ramp), so the file's dense box is
    exactly this array."""
    rng = np.random.default_rng(seed)
    i, j, k = np.meshgrid(*(np.linspace(-1, 1, n) for n in shape), indexing="ij")
    values = np.clip(1.2 - np.sqrt(i * i + j * j + k * k), 0.0, None) * 1000.0
    return (values + rng.normal(0.0, 5.0, shape)).astype(np.float32)


def write_ramp(tmp_path):
    values = ramp_volume()
    return helpers.write_vdb(tmp_path / "ramp.vdb", values, background=float(values.min()) - 1.0), values


def ramp_scene(path, size=32, **range_):
    """A fresh cache and a MIDA scene of the ramp volume seen by a camera; returns the object."""
    volume_cache.clear()
    helpers.setup_render(size, size)
    obj = helpers.add_volume(path, opacity=1.0, **range_)
    helpers.add_camera((10.0, -40.0, 25.0), target=(11.5, 7.5, 7.5))
    return obj


@pytest.fixture
def count_default_range(monkeypatch):
    class Calls(list):
        original = None

    calls = Calls()
    original = stats.default_range

    def counted(values, *args, **kwargs):
        calls.append(values.shape)
        return original(values, *args, **kwargs)

    monkeypatch.setattr(volume_cache.stats, "default_range", counted)
    calls.original = original
    return calls


def test_default_range_is_computed_on_first_use_only(empty_scene, tmp_path, count_default_range):
    path, values = write_ramp(tmp_path)
    volume_cache.clear()
    entry = volume_cache.get(str(path))
    assert not entry.error and count_default_range == []
    expected = count_default_range.original(values)     # the voxels, straight from the array written
    assert entry.default_range == pytest.approx(expected, rel=1e-6)
    assert entry.default_range == pytest.approx(expected, rel=1e-6)
    assert count_default_range == [values.shape], "computed once, on first use"


def test_frame_with_ranges_set_never_computes_the_default_range(empty_scene, tmp_path, count_default_range):
    path, _ = write_ramp(tmp_path)
    ramp_scene(path, low=100.0, high=900.0)
    color, _ = helpers.render_frame()
    assert color[..., 3].max() > 0.1, "the volume is drawn"
    assert count_default_range == []


def test_unset_ranges_still_draw_the_default_range(empty_scene, tmp_path):
    """The frame of a volume whose ranges were never set equals the frame with its ranges set to
    stats.default_range of the voxels: the lazy range is the same range."""
    path, values = write_ramp(tmp_path)
    obj = ramp_scene(path)
    assert not obj.data.mida.ranges_initialized
    unset, _ = helpers.render_frame()
    lo, hi = stats.default_range(values)
    for region in (obj.data.mida.outside, obj.data.mida.inside):
        region.range_low, region.range_high = lo, hi
        region.iso_value = 0.5 * (lo + hi)
    obj.data.mida.ranges_initialized = True
    chosen, _ = helpers.render_frame()
    helpers.save_png_if_asked("memory_ttff_unset_ranges", unset)
    assert unset[..., 3].max() > 0.1
    np.testing.assert_allclose(unset, chosen, atol=1e-6)


# Measured in a fresh process: earlier tests' heap fragments would hide what the release frees
# (glibc can only hand back the top of the heap).
TREE_CHILD = f"""
import ctypes, json, sys
sys.path[:0] = [{os.path.join(ROOT, "tests")!r}, {os.path.join(ROOT, "tools")!r}]
import bpy, numpy as np
import mida_cli
mida_cli.load_addon().register()
import helpers
from mida_paint.engine import render_engine

def anon_bytes():
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) * 1024

shape = (256, 256, 128)            # 32 MiB of float32
values = np.random.default_rng(7).random(shape, dtype=np.float32) + 1.0
path = helpers.write_vdb(sys.argv[1], values)
del values
bpy.ops.wm.read_homefile(use_empty=True)
before = anon_bytes()
obj = helpers.add_volume(path)
bpy.context.evaluated_depsgraph_get()
loaded = anon_bytes()
prefs = bpy.context.preferences
limit, dirty = prefs.system.memory_cache_limit, prefs.is_dirty
render_engine.release_blender_volume_trees()
released = anon_bytes()
print("SEEN " + json.dumps(dict(before=before, loaded=loaded, released=released,
                                prefs_kept=prefs.system.memory_cache_limit == limit and prefs.is_dirty == dirty,
                                corners=[tuple(c) for c in obj.bound_box])))
"""


def test_blender_keeps_its_own_tree_until_released(tmp_path):
    """Blender reads the whole grid when the viewport depsgraph evaluates a visible Volume object
    (for its bounds) and keeps it in its memory cache; release_blender_volume_trees frees it, keeps
    the user's cache limit and the preferences' saved state, and the object keeps its bounds."""
    script = tmp_path / "child.py"
    script.write_text(TREE_CHILD)
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "noise.vdb")], capture_output=True,
                          text=True, timeout=240, env=dict(os.environ, PYTHONPATH=""), cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    seen = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("SEEN ")][-1][5:])
    loaded, released = seen["loaded"] - seen["before"], seen["released"] - seen["before"]
    assert loaded > 24 * MiB, f"Blender's copy: {loaded / MiB:.1f} MiB"
    assert loaded - released > 24 * MiB, f"freed {(loaded - released) / MiB:.1f} MiB"
    assert released < 6 * MiB
    assert seen["prefs_kept"]
    corners = np.array(seen["corners"])
    np.testing.assert_allclose(corners.min(axis=0), [-0.5] * 3)
    np.testing.assert_allclose(corners.max(axis=0), np.array((256, 256, 128)) - 0.5)


@pytest.fixture
def count_releases(monkeypatch):
    """The cache keys loaded at each call of render_engine.release_blender_volume_trees."""
    calls = []
    original = render_engine.release_blender_volume_trees

    def counted():
        calls.append(set(volume_cache.cached_keys()))
        original()

    monkeypatch.setattr(render_engine, "release_blender_volume_trees", counted)
    return calls


def test_background_render_releases_blenders_tree_before_loading(empty_scene, tmp_path, count_releases):
    """Final renders in background mode (the bpy module, farms) free Blender's trees before they first
    draw a volume, not on every frame."""
    import bpy
    assert bpy.app.background
    path, _ = write_ramp(tmp_path)
    ramp_scene(path, size=24, low=100.0, high=900.0)
    first, _ = helpers.render_frame()
    second, _ = helpers.render_frame()
    assert count_releases == [set()], "once, before the volume was loaded"
    np.testing.assert_array_equal(first, second)
    assert first[..., 3].max() > 0.1


def test_volume_loaded_before_its_first_final_frame_still_releases(empty_scene, tmp_path, count_releases):
    """As `mida render X.vdb` does: the volume is loaded for the histogram and the camera first, and
    Blender evaluates its own copy after that; the first final frame frees it, the next does not."""
    path, _ = write_ramp(tmp_path)
    ramp_scene(path, size=24, low=100.0, high=900.0)
    entry = volume_cache.get(str(path))
    helpers.render_frame()
    helpers.render_frame()
    assert count_releases == [{entry.key}]
