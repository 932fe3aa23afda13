"""mida.setup_composite: the MIDA volume over an EEVEE or Cycles render of the meshes. EEVEE renders
headless on Mesa's llvmpipe; the EEVEE case costs about 6 s with Mesa's shader cache warm and 18 s
cold (shader compilation), Cycles on the CPU 0.2 s."""

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import smooth_random

W = H = 48


def enable_cycles():
    import addon_utils      # importable once bpy is
    addon_utils.enable("cycles", default_set=False)


def read_exr(path):
    import bpy
    image = bpy.data.images.load(str(path))
    pixels = np.empty(W * H * 4, np.float32)
    image.pixels.foreach_get(pixels)
    bpy.data.images.remove(image)
    return pixels.reshape(H, W, 4)


def add_cube(location, size, display_grey=0.6, red=(0.8, 0.05, 0.03)):
    import bpy
    mesh = bpy.data.meshes.new("Cube")
    import bmesh
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=size)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("Cube", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    material = bpy.data.materials.new("Red")
    material.diffuse_color = (display_grey, display_grey, display_grey, 1.0)    # what MIDA's headlight shows
    bsdf = material.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (*red, 1.0)                  # what Cycles shows
    mesh.materials.append(material)
    return obj


def shot(tmp_path):
    import bpy
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 16), 4), voxel_size=(0.1,) * 3)
    volume = helpers.add_volume(path, low=0.3, high=0.8, gamma=-1.0, opacity=1.0)
    volume.location = (-0.8, -0.8, -0.8)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((0.0, -5.0, 0.0), ortho_scale=3.2)
    front = add_cube((-0.6, -1.5, -0.6), 0.9)       # in front of the volume's lower left
    back = add_cube((0.6, 1.2, 0.6), 1.2)           # behind its upper right, sticking out
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    scene.collection.objects.link(sun)
    sun.rotation_euler = (0.8, 0.3, 0.4)
    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    return scene, volume, front, back


def cube_pixels(obj, scene):
    """Pixels whose centre the cube's silhouette covers (orthographic camera along +y)."""
    half = 0.5 * obj.dimensions.x
    scale = scene.camera.data.ortho_scale
    centres = (np.arange(W) + 0.5) / W * scale - scale / 2
    x = (np.abs(centres - obj.location.x) < half - 0.05)[None, :]
    z = (np.abs(centres - obj.location.z) < half - 0.05)[:, None]
    return x & z       # row 0 at the bottom, like the render's rows


@pytest.mark.parametrize("engine", ['CYCLES', 'BLENDER_EEVEE'])
def test_composite_equals_mida_alone_with_the_meshes_own_shading(empty_scene, tmp_path, engine):
    import bpy
    from mida_paint.operators import composite_ops
    enable_cycles()
    scene, volume, front, back = shot(tmp_path)
    mida_alone, _ = helpers.render_frame()            # meshes drawn with MIDA's headlight
    volume.hide_render = True
    meshes_headlight, _ = helpers.render_frame()      # MIDA's own shading of the meshes
    volume.hide_render = False

    assert bpy.ops.mida.setup_composite(engine=engine, samples=4) == {'FINISHED'}
    mesh_scene = scene[composite_ops.MESH_SCENE_KEY]
    assert mesh_scene.render.engine == engine and mesh_scene.camera == scene.camera
    assert front.name in mesh_scene.objects and volume.name not in mesh_scene.objects
    assert scene.view_layers[0].mida.meshes_as_holdouts and scene.render.film_transparent
    mesh_scene.cycles.use_denoising = False
    mesh_scene.cycles.seed = 1

    scene.render.use_compositing = False
    holdout, _ = helpers.render_frame()               # the MIDA layer of the composite

    mesh_scene.render.image_settings.file_format = 'OPEN_EXR'
    mesh_scene.render.filepath = str(tmp_path / "meshes.exr")
    bpy.ops.render.render(write_still=True, scene=mesh_scene.name)
    cycles = read_exr(tmp_path / "meshes.exr")

    scene.render.use_compositing = True
    scene.render.image_settings.file_format = 'OPEN_EXR'
    scene.render.filepath = str(tmp_path / "composite.exr")
    bpy.ops.render.render(write_still=True)
    composite = read_exr(tmp_path / "composite.exr")

    a = holdout[..., 3:4]
    in_front, behind = cube_pixels(front, scene), cube_pixels(back, scene)
    # the holdouts: the front cube hides the volume behind it and leaves alpha 0; MIDA alone drew it
    assert np.all(holdout[in_front] == 0.0) and np.all(mida_alone[in_front][:, 3] == 1.0)
    # MIDA alone is the volume layer over MIDA's meshes: the holdout layer is its volume part
    np.testing.assert_allclose(mida_alone, holdout + (1.0 - a) * meshes_headlight, atol=1e-5)
    # the composite is the same volume layer over Cycles' meshes (Alpha Over, premultiplied)
    np.testing.assert_allclose(composite, holdout + (1.0 - a) * cycles, atol=1e-4)
    # where the cube is in front: Cycles' cube pixels
    np.testing.assert_allclose(composite[in_front], cycles[in_front], atol=1e-5)
    # where the volume is in front of the back cube: MIDA's volume pixels (nearly opaque there)
    dense = behind & (a[..., 0] > 0.95) & ~in_front
    assert dense.sum() > 20, "the volume should cover part of the back cube"
    volume_part = mida_alone - (1.0 - a) * meshes_headlight
    np.testing.assert_allclose((composite - (1.0 - a) * cycles)[dense], volume_part[dense], atol=1e-4)
    # and the cube has its material's shading (red), not the headlight's grey
    assert np.all(composite[in_front][:, 0] > 2.0 * composite[in_front][:, 2])
    assert np.abs(mida_alone[in_front][:, 0] - mida_alone[in_front][:, 2]).max() < 1e-3
    for name, image in (("mida_alone", mida_alone), ("composite", composite), ("cycles", cycles)):
        save_png(f"/tmp/composite_{engine.lower()}_{name}.png", image)


def save_png(path, rgba):
    import bpy
    img = bpy.data.images.new("look", W, H, alpha=True, float_buffer=True)
    img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())
    img.filepath_raw, img.file_format = path, 'PNG'
    img.save()
    bpy.data.images.remove(img)


def test_setup_composite_refuses_an_unknown_engine_and_changes_nothing(empty_scene, tmp_path):
    from mida_paint.operators import composite_ops
    scene, *_ = shot(tmp_path)
    import bpy
    scenes, tree = len(bpy.data.scenes), scene.compositing_node_group
    with pytest.raises(composite_ops.CompositeError):
        composite_ops.setup_composite(scene, engine='NOT_AN_ENGINE')
    scene.camera = None
    with pytest.raises(RuntimeError, match="no active camera"):      # the operator's one-line report
        bpy.ops.mida.setup_composite(engine='CYCLES')
    assert len(bpy.data.scenes) == scenes and scene.compositing_node_group == tree
    assert not scene.view_layers[0].mida.meshes_as_holdouts


def test_rerunning_the_setup_reuses_the_meshes_scene(empty_scene, tmp_path):
    import bpy
    enable_cycles()
    scene, *_ = shot(tmp_path)
    bpy.ops.mida.setup_composite(engine='CYCLES')
    first = bpy.data.scenes[:]
    bpy.ops.mida.setup_composite(engine='CYCLES')
    assert bpy.data.scenes[:] == first
    assert len([n for n in scene.compositing_node_group.nodes if n.bl_idname == "CompositorNodeRLayers"]) == 2


@pytest.mark.parametrize("how", ["object", "collection", "view_layer"])
def test_blender_holdouts_stop_the_rays_and_leave_alpha_zero(empty_scene, tmp_path, how):
    import bpy
    scene, volume, front, back = shot(tmp_path)
    drawn, _ = helpers.render_frame()
    if how == "object":
        front.is_holdout = True
    elif how == "collection":
        collection = bpy.data.collections.new("Holdouts")
        scene.collection.children.link(collection)
        collection.objects.link(front)
        scene.collection.objects.unlink(front)
        scene.view_layers[0].layer_collection.children["Holdouts"].holdout = True
    else:
        scene.view_layers[0].mida.meshes_as_holdouts = True
    held, _ = helpers.render_frame()
    in_front, behind = cube_pixels(front, scene), cube_pixels(back, scene)
    assert np.all(drawn[in_front][:, 3] == 1.0) and np.all(held[in_front] == 0.0)
    # the back cube is drawn unless every mesh is a holdout
    if how == "view_layer":      # where the back cube sticks out beside the volume, nothing is left
        sticking_out = behind & ~in_front & (held[..., 3] == 0.0)
        assert sticking_out.sum() > 20 and np.all(drawn[sticking_out][:, 3] == 1.0)
    else:
        np.testing.assert_array_equal(held[behind], drawn[behind])


@pytest.mark.parametrize("meshes", [True, False])
def test_setup_composite_wires_the_denoise_node_with_the_denoising_passes(empty_scene, tmp_path, meshes):
    """denoise=True switches the Denoising Data passes on and puts Blender's Denoise node on the MIDA
    layer (Image, Denoising Albedo, Denoising Normal into Image, Albedo, Normal): its output goes over
    the meshes' layer, or to the output where the meshes scene is left out."""
    import bpy
    from mida_paint.operators import composite_ops
    enable_cycles()
    scene, *_ = shot(tmp_path)
    scenes = len(bpy.data.scenes)
    assert bpy.ops.mida.setup_composite(engine='CYCLES', denoise=True, meshes=meshes) == {'FINISHED'}
    assert len(bpy.data.scenes) == scenes + meshes
    assert scene.view_layers[0].mida.use_pass_denoising_data and scene.render.use_compositing
    tree = scene.compositing_node_group
    links = {(l.from_node.name, l.from_socket.name, l.to_node.name, l.to_socket.name) for l in tree.links}
    denoise = composite_ops.DENOISE_NODE
    assert tree.nodes[denoise].bl_idname == "CompositorNodeDenoise"
    assert {("MIDA Volume", "Image", denoise, "Image"), ("MIDA Volume", "Denoising Albedo", denoise, "Albedo"),
            ("MIDA Volume", "Denoising Normal", denoise, "Normal")} <= links
    if meshes:
        assert (denoise, "Image", "Volume over Meshes", "Foreground") in links
        assert ("Meshes", "Image", "Volume over Meshes", "Background") in links
    else:
        assert links == {("MIDA Volume", "Image", denoise, "Image"),
                         ("MIDA Volume", "Denoising Albedo", denoise, "Albedo"),
                         ("MIDA Volume", "Denoising Normal", denoise, "Normal"), (denoise, "Image", "Group Output", "Image")}
        assert not scene.view_layers[0].mida.meshes_as_holdouts


def test_setup_composite_without_meshes_or_denoise_is_refused(empty_scene, tmp_path):
    import bpy
    scene, *_ = shot(tmp_path)
    tree = scene.compositing_node_group
    with pytest.raises(RuntimeError, match="nothing to set up"):
        bpy.ops.mida.setup_composite(meshes=False, denoise=False)
    assert scene.compositing_node_group == tree and not scene.view_layers[0].mida.use_pass_denoising_data
