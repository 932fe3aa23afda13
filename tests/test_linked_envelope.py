"""A volume and its envelope MetaBall linked from a library render like the same envelope made
locally, and the operators that would edit it refuse with a message instead of failing."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random


def test_library_linked_envelope_classifies_and_is_not_edited(empty_scene, tmp_path):
    import bpy
    from mida_paint.paint.operators import stroke_entry
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((24, 24, 16), 8), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9)
    obj.location = (-0.96, -0.96, -0.64)
    obj.data.mida.inside.base_color = (1.0, 0.1, 0.1)
    helpers.setup_render(48, 40)
    helpers.add_camera((2.4, -2.0, 1.4))
    plain, _ = helpers.render_frame()
    env = helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.6), ((0.3, -0.2, 0.1), 0.4, True)], opacity=0.3)
    bpy.context.view_layer.update()
    local, _ = helpers.render_frame()
    assert not np.allclose(local, plain, atol=0.02), "the envelope changes the picture"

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
