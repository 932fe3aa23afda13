"""No user or script action on the envelope can crash Blender (issue 9, item 6).

Blender 5.0.1 does not clear an ID pointer stored on Volume data when the object it points at
is removed; the next depsgraph update reads freed memory and segfaults. The add-on therefore
holds no pointer: the envelope is the volume object's child MetaBall object whose data is
marked mida_envelope (engine/envelope_data.py). Each hostile sequence runs in its own Blender
process (a segfault would end pytest), followed by depsgraph updates, a frame change and an
F12 render with the MIDA engine; the process must exit 0 and report what it saw.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import helpers

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

PRELUDE = f"""
import json, sys
sys.path[:0] = [{os.path.join(ROOT, "tests")!r}, {os.path.join(ROOT, "tools")!r}]
import bpy, numpy as np
"""

# The add-on's scene: a volume, its envelope with one ball, a camera, a tiny F12 render.
CHILD = PRELUDE + """
import mida_cli
mida_cli.load_addon().register()
import helpers
from mida_paint.engine import envelope_data
case, vdb, blend = sys.argv[1:4]
seen = {}

def render():
    bpy.context.view_layer.update()
    bpy.context.scene.frame_set(bpy.context.scene.frame_current + 1)
    bpy.context.view_layer.update()
    color, _ = helpers.render_frame()
    return color

def volume():
    return bpy.data.objects["Volume"]

if case == "old_file":
    bpy.ops.wm.open_mainfile(filepath=blend)
    obj = volume()
    seen["raw_pointer_left"] = "envelope" in obj.data.mida.keys()
    env = envelope_data.envelope_of(obj)
    seen["adopted"] = env is not None and env.name == "VolumeEnvelope"
    helpers.setup_render(12, 10)
    render()
    bpy.data.objects.remove(env)
    render()
    seen["envelope_left"] = envelope_data.envelope_of(volume()) is not None
else:
    bpy.ops.wm.read_homefile(use_empty=True)
    helpers.setup_render(12, 10)
    helpers.add_camera((2.4, -2.0, 1.4))
    obj = helpers.add_volume(vdb, low=0.2, high=0.9)
    obj.location = (-0.8, -0.8, -0.8)
    obj.data.mida.inside.base_color = (1.0, 0.0, 0.0)
    plain = render()
    bpy.ops.ed.undo_push(message="volume")
    env = helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.7)])
    bpy.ops.ed.undo_push(message="envelope")
    painted = render()
    seen["envelope_changes_the_picture"] = bool(np.abs(painted - plain).max() > 0.05)
    if case == "objects_remove":
        bpy.data.objects.remove(env)
    elif case == "metaballs_remove":
        bpy.data.metaballs.remove(env.data)
    elif case == "object_then_metaball":
        data = env.data
        bpy.data.objects.remove(env)
        bpy.data.metaballs.remove(data)
    elif case == "delete_operator":
        with bpy.context.temp_override(selected_objects=[env], selected_editable_objects=[env],
                                       active_object=env, object=env):
            bpy.ops.object.delete()
    elif case == "volume_removed":
        bpy.data.objects.remove(obj)          # the parent goes: the envelope stays, unparented
    elif case == "undo_redo":
        bpy.data.objects.remove(env)
        bpy.ops.ed.undo_push(message="remove")
        bpy.ops.ed.undo()                     # the envelope is back
        seen["undo_restores"] = envelope_data.envelope_of(volume()) is not None
        seen["undo_renders_it"] = bool(np.allclose(render(), painted, atol=1e-5))
        bpy.ops.ed.undo()                     # before the envelope was made
        seen["undo_creation"] = envelope_data.envelope_of(volume()) is None
        bpy.ops.ed.redo()
        bpy.ops.ed.redo()                     # removed again
    elif case == "hidden":
        env.hide_render = True                # out of the render depsgraph: an empty envelope
    after = render()
    if case == "volume_removed":
        seen["orphan_kept"] = env.parent is None and env.name in bpy.context.scene.objects
    else:
        seen["envelope_left"] = envelope_data.envelope_of(volume()) is not None
        seen["renders_plain"] = bool(np.allclose(after, plain, atol=1e-5))
        with bpy.context.temp_override(object=volume(), active_object=volume()):
            seen["new_envelope"] = bpy.ops.mida.envelope_add() == {'FINISHED'}
        render()
print("SEEN " + json.dumps(seen))
"""

# A file as the add-on saved it before issue 9: the envelope held by an Object pointer on the
# Volume's property group (the same IDProperty layout: volume.mida["envelope"]).
OLD_ADDON = PRELUDE + """
class OldSettings(bpy.types.PropertyGroup):
    envelope: bpy.props.PointerProperty(type=bpy.types.Object)
bpy.utils.register_class(OldSettings)
bpy.types.Volume.mida = bpy.props.PointerProperty(type=OldSettings)
vdb, blend, remove = sys.argv[1:4]
bpy.ops.wm.read_homefile(use_empty=True)
volume = bpy.data.volumes.new("Volume")
volume.filepath = vdb
obj = bpy.data.objects.new("Volume", volume)
bpy.context.scene.collection.objects.link(obj)
mb = bpy.data.metaballs.new("VolumeEnvelope")
env = bpy.data.objects.new("VolumeEnvelope", mb)
bpy.context.scene.collection.objects.link(env)
mb.elements.new().radius = 0.7
env.parent = obj
volume.mida.envelope = env
cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
cam.location = (0.0, -4.0, 0.0)
cam.rotation_euler = (1.5708, 0.0, 0.0)
bpy.context.scene.collection.objects.link(cam)
bpy.context.scene.camera = cam
bpy.ops.wm.save_as_mainfile(filepath=blend)
if remove == "remove":
    bpy.data.objects.remove(env)
    print("DANGLING" if volume.mida.envelope is not None else "CLEARED", flush=True)
    bpy.context.view_layer.update()
    bpy.context.scene.frame_set(2)
print("SURVIVED", flush=True)
"""


def run(tmp_path, script, *args):
    path = tmp_path / "child.py"
    path.write_text(script)
    env = dict(os.environ, PYTHONPATH="")
    return subprocess.run([sys.executable, str(path), *map(str, args)], capture_output=True, text=True,
                          timeout=240, env=env, cwd=str(tmp_path))


def seen(proc):
    assert proc.returncode == 0, f"Blender ended with {proc.returncode}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("SEEN ")]
    assert line, proc.stdout[-2000:]
    return json.loads(line[-1][5:])


@pytest.fixture(scope="module")
def vdb(tmp_path_factory, addon):
    from test_gpu_vs_reference import smooth_random
    path = tmp_path_factory.mktemp("safety") / "v.vdb"
    return helpers.write_vdb(path, smooth_random((16, 16, 16), 5), voxel_size=(0.1,) * 3)


@pytest.mark.crashing_child       # the child's segfault is the point; its temporary folder is removed
def test_blender_itself_leaves_a_volume_pointer_dangling(tmp_path, vdb):
    """The crash the design avoids, shown on the old layout: after bpy.data.objects.remove the
    Volume's pointer still names the freed object, and the next update segfaults."""
    proc = run(tmp_path, OLD_ADDON, vdb, tmp_path / "old.blend", "remove")
    # if this fails, Blender clears such pointers now and the design could hold one again
    assert proc.returncode != 0 or "DANGLING" in proc.stdout, proc.stdout[-2000:]


@pytest.mark.parametrize("case", ["objects_remove", "metaballs_remove", "object_then_metaball",
                                  "delete_operator", "volume_removed", "hidden"])
def test_removing_the_envelope_leaves_a_volume_without_one(tmp_path, vdb, case):
    result = seen(run(tmp_path, CHILD, case, vdb, ""))
    assert result["envelope_changes_the_picture"]
    if case == "volume_removed":
        assert result["orphan_kept"]            # the envelope stays, unparented, and renders nothing
        return
    assert result["renders_plain"], "without its envelope the volume renders as if it never had one"
    # hidden: still the envelope, only out of the view layer
    assert result["envelope_left"] == (case == "hidden")
    assert result["new_envelope"], "a new envelope can be added afterwards"


def test_undo_and_redo_of_removal_and_creation(tmp_path, vdb):
    result = seen(run(tmp_path, CHILD, "undo_redo", vdb, ""))
    assert result["undo_restores"] and result["undo_renders_it"]
    assert result["undo_creation"]
    assert not result["envelope_left"] and result["renders_plain"]


def test_old_files_are_adopted_and_the_raw_pointer_dropped(tmp_path, vdb):
    blend = tmp_path / "old.blend"
    proc = run(tmp_path, OLD_ADDON, vdb, blend, "keep")
    assert proc.returncode == 0 and "SURVIVED" in proc.stdout, proc.stderr[-2000:]
    result = seen(run(tmp_path, CHILD, "old_file", vdb, blend))
    assert result["adopted"] and not result["raw_pointer_left"]
    assert not result["envelope_left"]          # and removing it afterwards did not crash


def test_script_assignment_marks_and_parents(empty_scene, vdb):
    """volume.mida.envelope for scripts: assigning a MetaBall object makes it the envelope
    (marked, parented, world transform kept), None stops using it, other objects are refused."""
    import bpy
    from mida_paint.engine import envelope_data
    obj = helpers.add_volume(vdb)
    obj.location = (1.0, 2.0, 3.0)
    mb = bpy.data.metaballs.new("Ball")
    ball = bpy.data.objects.new("Ball", mb)
    bpy.context.scene.collection.objects.link(ball)
    ball.location = (0.5, 0.0, 0.0)
    bpy.context.view_layer.update()
    obj.data.mida.envelope = ball
    bpy.context.view_layer.update()
    assert envelope_data.envelope_of(obj) == ball == obj.data.mida.envelope
    assert ball.parent == obj and mb.mida_envelope
    np.testing.assert_allclose(np.array(ball.matrix_world)[:3, 3], (0.5, 0.0, 0.0), atol=1e-6)
    other = bpy.data.objects.new("Other", bpy.data.metaballs.new("Other"))
    obj.data.mida.envelope = other                  # replaces the first: one envelope at a time
    assert envelope_data.envelope_of(obj) == other and not mb.mida_envelope
    obj.data.mida.envelope = None
    assert envelope_data.envelope_of(obj) is None and not other.data.mida_envelope
    mesh_obj = bpy.data.objects.new("Mesh", bpy.data.meshes.new("Mesh"))
    with pytest.raises(ValueError, match="not a MetaBall"):
        obj.data.mida.envelope = mesh_obj
