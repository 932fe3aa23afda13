"""A volume and its envelope MetaBall linked from a library render like the same envelope made
locally, and the operators that would edit it refuse with a message instead of failing."""

import json

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random


def painted_volume(tmp_path, balls):
    """(vdb path, volume object, its envelope of balls, the frame it renders) in a small render
    scene; the envelope visibly changes the frame."""
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((24, 24, 16), 8), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9)
    obj.location = (-0.96, -0.96, -0.64)
    obj.data.mida.inside.base_color = (1.0, 0.1, 0.1)
    helpers.setup_render(48, 40)
    helpers.add_camera((2.4, -2.0, 1.4))
    plain, _ = helpers.render_frame()
    env = helpers.add_envelope(obj, balls, opacity=0.3)
    bpy.context.view_layer.update()
    local, _ = helpers.render_frame()
    assert not np.allclose(local, plain, atol=0.02), "the envelope changes the picture"
    return path, obj, env, local


def test_library_linked_envelope_classifies_and_is_not_edited(empty_scene, tmp_path):
    import bpy
    from mida_paint.paint.operators import stroke_entry
    path, obj, env, local = painted_volume(tmp_path, [((0.0, 0.0, 0.0), 0.6), ((0.3, -0.2, 0.1), 0.4, True)])

    # write the volume and its envelope (its marked child) into a library and replace both by links
    names = [obj.name, env.name]
    library = tmp_path / "library.blend"
    bpy.data.libraries.write(str(library), {obj, env}, fake_user=True)
    volume_data = obj.data
    bpy.data.objects.remove(env)
    bpy.data.objects.remove(obj)
    bpy.data.volumes.remove(volume_data)
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = names
    linked_obj, linked = target.objects
    assert linked.library is not None and linked.data.library is not None
    for linked_id in (linked_obj, linked):
        bpy.context.scene.collection.objects.link(linked_id)
    from mida_paint.engine import envelope_data
    assert envelope_data.envelope_of(linked_obj) == linked
    bpy.context.view_layer.update()
    from_library, _ = helpers.render_frame()
    np.testing.assert_allclose(from_library, local, atol=1e-5)

    bpy.context.view_layer.objects.active = linked_obj
    with pytest.raises(RuntimeError, match="linked from a library"):
        bpy.ops.mida.envelope_clear()
    with pytest.raises(RuntimeError, match="linked from a library"):
        bpy.ops.mida.paint_stroke(mode='FREEHAND', stroke=[stroke_entry(location=(0, 0, 0), radius=0.2)])
    assert len(linked.data.elements) == 2
    # a local volume cannot adopt a linked envelope: Blender cannot parent or mark linked data
    local_obj = helpers.add_volume(path, name="Local")
    with pytest.raises(ValueError, match="linked from a library"):
        local_obj.data.mida.envelope = linked
    assert envelope_data.envelope_of(local_obj) is None


# A child process opens the file, removes the linked envelope and renders: a raw ID pointer left on
# the linked volume would name freed memory, and the next update segfaults (test_envelope_safety).
REMOVE_LINKED_ENVELOPE = """
import json, sys
sys.path[:0] = [{tests!r}, {tools!r}]
import bpy
import mida_cli
mida_cli.load_addon().register()
import helpers
from mida_paint.engine import envelope_data
blend, volume_name, envelope_name = sys.argv[1:4]
bpy.ops.wm.open_mainfile(filepath=blend)
volume = bpy.data.objects[volume_name]
seen = {{"raw_pointer_left": envelope_data.OLD_POINTER in volume.data.mida.keys(),
         "adopted": envelope_data.envelope_of(volume) == bpy.data.objects[envelope_name]}}
bpy.data.objects.remove(bpy.data.objects[envelope_name])
bpy.context.view_layer.update()
bpy.context.scene.frame_set(2)
bpy.context.view_layer.update()
helpers.render_frame()
seen["envelope_left"] = envelope_data.envelope_of(bpy.data.objects[volume_name]) is not None
print("SEEN " + json.dumps(seen))
"""


def test_a_linked_volume_saved_with_the_old_pointer_loses_it_and_renders_its_envelope(empty_scene, tmp_path):
    """A library saved before the envelope lost its pointer (volume.mida["envelope"], no marker):
    a file linking its volume and envelope drops the pointer in memory on load, as a local file
    does, and draws the envelope it named; the library file is not written; removing the linked
    envelope afterwards does not crash."""
    import os
    import subprocess
    import sys
    import bpy
    from mida_paint.engine import envelope_data
    _, obj, env, local = painted_volume(tmp_path, [((0.0, 0.0, 0.0), 0.6)])

    # the old layout: the envelope parented, unmarked, named by a raw ID pointer on the volume
    env.data.mida_envelope = False
    obj.data.mida[envelope_data.OLD_POINTER] = env
    names = [obj.name, env.name]
    library = tmp_path / "library.blend"
    bpy.data.libraries.write(str(library), {obj, env}, fake_user=True)
    library_bytes = library.read_bytes()
    volume_data = obj.data
    bpy.data.objects.remove(env)
    bpy.data.objects.remove(obj)
    bpy.data.volumes.remove(volume_data)
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = list(names)        # the list itself becomes the linked objects
    for linked_id in target.objects:
        bpy.context.scene.collection.objects.link(linked_id)
    main = tmp_path / "main.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(main))

    bpy.ops.wm.open_mainfile(filepath=str(main))          # load_post adopts the old pointers
    linked_obj, linked = (bpy.data.objects[n] for n in names)
    assert linked_obj.library is not None and linked_obj.data.library is not None and linked.library is not None
    assert envelope_data.OLD_POINTER not in linked_obj.data.mida.keys()
    assert envelope_data.envelope_of(linked_obj) == linked
    from_library, _ = helpers.render_frame()
    np.testing.assert_allclose(from_library, local, atol=1e-5)
    assert library.read_bytes() == library_bytes, "the library file is never written"

    script = tmp_path / "remove_linked_envelope.py"
    script.write_text(REMOVE_LINKED_ENVELOPE.format(tests=os.path.dirname(__file__),
                                                    tools=os.path.join(os.path.dirname(os.path.dirname(__file__)), "tools")))
    proc = subprocess.run([sys.executable, str(script), str(main), *names], capture_output=True, text=True,
                          timeout=240, env=dict(os.environ, PYTHONPATH=""), cwd=str(tmp_path))
    assert proc.returncode == 0, f"Blender ended with {proc.returncode}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
    seen = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("SEEN ")][-1][5:])
    assert seen == {"raw_pointer_left": False, "adopted": True, "envelope_left": False}
