"""Meshes composited with the volume: opaque ones stop the rays, transparent ones are peeled.

The reference gets the mesh layers from an analytic ray-cube intersection (independent of the
rasteriser), shaded with the same headlight Lambert: 0.15 + 0.85 |n . to_eye|."""

import numpy as np

import helpers
from test_gpu_vs_reference import smooth_random

from mida_paint.reference import mida

W, H = 48, 40


def add_cube(location, size, rgba):
    import bpy
    bpy.ops.mesh.primitive_cube_add(size=size, location=location)
    cube = bpy.context.active_object
    material = bpy.data.materials.new("Cube")
    material.diffuse_color = rgba
    cube.data.materials.append(material)
    return cube


def cube_layers(scene, centre, size, rgba):
    """Analytic MeshInput of an axis-aligned cube for the scene camera."""
    import bpy
    from mida_paint.engine import snapshot, render_engine
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    origin, direction, length, _, _ = mida.pixel_rays(np.linalg.inv(proj @ view), full, rect)
    lo, hi = np.array(centre) - size / 2, np.array(centre) + size / 2
    t0, t1 = mida.box_interval(origin, direction, lo, hi)
    hit = (t1 > np.maximum(t0, 0)) & (t0 > 0)
    eye = np.linalg.inv(view)[:3, 3]

    def shaded(t):
        p = origin + t[..., None] * direction
        # face normal: the axis where the point lies on the cube's face
        rel = (p - np.array(centre)) / (size / 2)
        axis = np.argmax(np.abs(rel), axis=-1)
        n = np.zeros_like(p)
        np.put_along_axis(n, axis[..., None], 1.0, axis=-1)
        to_eye = eye - p
        to_eye /= np.linalg.norm(to_eye, axis=-1, keepdims=True)
        shade = 0.15 + 0.85 * np.abs(np.sum(n * to_eye, -1))
        out = np.zeros(t.shape + (4,))
        out[..., :3] = np.array(rgba[:3]) * shade[..., None] * rgba[3]
        out[..., 3] = rgba[3]
        return out

    front_t = np.where(hit, t0, np.inf)
    back_t = np.where(hit, t1, np.inf)
    front, back = shaded(np.where(hit, t0, 0)), shaded(np.where(hit, t1, 0))
    front[~hit] = 0
    back[~hit] = 0
    if rgba[3] >= 1.0:
        return mida.MeshInput(front_t, front, []), hit
    none = np.full(hit.shape, np.inf)
    return mida.MeshInput(none, np.zeros(hit.shape + (4,)), [(front_t, front), (back_t, back)]), hit


def scene_with_volume(tmp_path):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((24, 24, 16), 30), voxel_size=(0.08,) * 3)
    obj = helpers.add_volume(path, low=0.3, high=0.9, base_color=(0.9, 0.8, 0.7), opacity=0.4)
    obj.location = (-0.96, -0.96, -0.64)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    return obj, scene


def reference_with(obj, scene, meshes):
    import bpy
    from mida_paint.engine import snapshot, volume_cache, render_engine
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    entry = volume_cache.get(snapshot.volume_file(obj.data))
    style = obj.data.mida.outside.to_style()
    return mida.render_volume(entry.grid.values, np.array(obj.matrix_world) @ entry.grid.index_to_object, style,
                              (entry.grid.value_min, entry.grid.value_max), view, proj, full, rect,
                              meshes=meshes)


def compare(gpu, ref, hit):
    err = np.abs(gpu - ref).max(axis=-1)
    # silhouette pixels: rasterised coverage and the analytic ray disagree only there
    edge = hit ^ np.roll(hit, 1, 0) | hit ^ np.roll(hit, 1, 1) | hit ^ np.roll(hit, -1, 0) | hit ^ np.roll(hit, -1, 1)
    assert np.quantile(err[~edge], 0.995) < 3 / 255, np.quantile(err[~edge], 0.995)


def interior(hit):
    """Pixels of the mask whose four neighbours are in it too (away from the silhouette)."""
    return hit & np.roll(hit, 1, 0) & np.roll(hit, -1, 0) & np.roll(hit, 1, 1) & np.roll(hit, -1, 1)


def volume_and_cube(tmp_path, centre, size, rgba):
    """The volume scene with one cube, rendered and compared with the reference:
    (obj, scene, GPU frame, reference frame, the cube's layers, its pixel mask)."""
    obj, scene = scene_with_volume(tmp_path)
    add_cube(centre, size, rgba)
    gpu, _ = helpers.render_frame()
    meshes, hit = cube_layers(scene, centre, size, rgba)
    ref, _ = reference_with(obj, scene, meshes)
    compare(gpu, ref, hit)
    return obj, scene, gpu, ref, meshes, hit


def test_opaque_cube_in_front_hides_the_volume(empty_scene, tmp_path):
    _, _, gpu, _, _, hit = volume_and_cube(tmp_path, (1.4, -1.3, 0.9), 0.3, (0.2, 0.6, 1.0, 1.0))
    assert 0.02 < hit.mean() < 0.5
    # where the cube is, the pixel is the cube's shaded colour alone
    inner = interior(hit)
    assert np.allclose(gpu[inner][:, 3], 1.0)
    assert np.all(gpu[inner][:, 2] > gpu[inner][:, 0])


def test_half_transparent_cube_tints_the_volume(empty_scene, tmp_path):
    obj, scene, _, ref, _, hit = volume_and_cube(tmp_path, (1.4, -1.3, 0.9), 0.3, (1.0, 0.2, 0.1, 0.5))
    plain, _ = reference_with(obj, scene, None)
    assert np.abs(ref - plain)[hit].max() > 0.1      # the cube really changes those pixels


def test_cube_inside_the_volume_cuts_the_rays(empty_scene, tmp_path):
    _, _, gpu, _, meshes, hit = volume_and_cube(tmp_path, (0.0, 0.0, 0.0), 0.6, (0.9, 0.9, 0.2, 1.0))
    # the cube is opaque: every ray that meets it ends there, opaque
    assert gpu[hit][:, 3].min() > 0.99
    # and the volume in front of it still shows: those pixels are not the bare cube colour
    bare = meshes.opaque_rgba
    assert np.abs(gpu[hit] - bare[hit]).max(axis=-1).mean() > 0.05


def test_meshes_without_volumes_still_render(empty_scene, tmp_path):
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.4, -2.0, 1.4))
    rgba = (0.3, 0.9, 0.3, 1.0)
    add_cube((0.0, 0.0, 0.0), 1.0, rgba)
    gpu, _ = helpers.render_frame()
    _, hit = cube_layers(scene, (0.0, 0.0, 0.0), 1.0, rgba)
    inner = interior(hit)
    assert np.allclose(gpu[inner][:, 3], 1.0) and gpu[inner][:, 1].min() > 0.1
    assert np.allclose(gpu[~hit & ~np.roll(hit, 1, 0) & ~np.roll(hit, -1, 0)], 0.0)


def test_opaque_cube_hides_the_world_background(empty_scene, tmp_path):
    """With an opaque film the world colour lies under everything: under the opaque meshes it
    does not show at all, elsewhere every pixel is the transparent render over the world colour."""
    import bpy
    obj, scene = scene_with_volume(tmp_path)
    centre, size, rgba = (1.4, -1.3, 0.9), 0.3, (0.2, 0.6, 1.0, 1.0)
    add_cube(centre, size, rgba)
    add_cube((0.0, 0.0, 0.0), 0.6, (0.9, 0.9, 0.2, 1.0))     # inside the volume: volume in front of it
    clear, _ = helpers.render_frame()
    world = (0.2, 0.3, 0.4)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = world
    scene.render.film_transparent = False
    over, _ = helpers.render_frame()
    expected = clear.copy()
    expected[..., :3] += (1.0 - clear[..., 3:4]) * np.array(world)
    expected[..., 3] = 1.0
    assert np.abs(over - expected).max() < 1e-4
    _, hit = cube_layers(scene, centre, size, rgba)
    inner = interior(hit)
    assert inner.sum() > 4 and np.allclose(over[inner], clear[inner], atol=1e-5)   # the cube, not the world
