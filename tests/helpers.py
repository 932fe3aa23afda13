"""Scene building and frame capture shared by the tests."""

import math
import os

import numpy as np


def openvdb():
    import bpy
    bpy.utils.expose_bundled_modules()
    import openvdb as vdb_module
    return vdb_module


def write_vdb(path, values, voxel_size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), **kwargs):
    from mida_paint.volume import vdb
    return vdb.write_dense(openvdb(), str(path), values, voxel_size, origin, **kwargs)


def add_volume(path, name="Volume", low=None, high=None, **style):
    import bpy
    volume = bpy.data.volumes.new(name)
    volume.filepath = str(path)
    obj = bpy.data.objects.new(name, volume)
    bpy.context.scene.collection.objects.link(obj)
    settings = volume.mida
    if low is not None:
        for region in (settings.outside, settings.inside):
            region.range_low, region.range_high = low, high
        settings.ranges_initialized = True
    for key, value in style.items():
        setattr(settings.outside, key, value)
    return obj


def setup_render(width, height, transparent=True, jitter=False, fmt='R32F', samples=1):
    """The scene set up for a MIDA final render; samples: render_samples (1 keeps tests fast: the
    default averages many jittered frames)."""
    import bpy
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = transparent
    scene.mida.use_jitter = jitter
    scene.mida.render_samples = samples
    scene.mida.texture_format = fmt
    scene.view_settings.view_transform = 'Standard'
    return scene


def add_camera(location, target=(0, 0, 0), ortho_scale=None, lens=50.0, clip=(0.01, 1000.0)):
    import bpy
    from mathutils import Vector
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = lens
    cam_data.clip_start, cam_data.clip_end = clip
    cam_data.sensor_fit = 'AUTO'
    if ortho_scale is not None:
        cam_data.type = 'ORTHO'
        cam_data.ortho_scale = ortho_scale
    cam = bpy.data.objects.new("Camera", cam_data)
    bpy.context.scene.collection.objects.link(cam)
    cam.location = location
    direction = Vector(target) - Vector(location)
    cam.rotation_euler = direction.to_track_quat('-Z', 'Y').to_euler()
    bpy.context.scene.camera = cam
    return cam


class FrameCapture:
    """Collects the (color, depth) arrays the engine writes to the render result."""

    def __init__(self):
        self.frames = []

    def __enter__(self):
        from mida_paint.engine import render_engine
        render_engine.CAPTURE_HOOKS.append(self._hook)
        return self

    def __exit__(self, *exc):
        from mida_paint.engine import render_engine
        render_engine.CAPTURE_HOOKS.remove(self._hook)

    def _hook(self, color, depth):
        self.frames.append((color.copy(), depth.copy()))


def render_frame():
    import bpy
    with FrameCapture() as cap:
        bpy.ops.render.render()
    assert cap.frames, "the engine wrote no frame"
    return cap.frames[-1]


def render_frame_with(grab):
    """render_frame with grab(color, depth) called in the engine's GPU context after the frame (a hook
    that reads the engine's textures back)."""
    from mida_paint.engine import render_engine
    render_engine.CAPTURE_HOOKS.append(grab)
    try:
        return render_frame()
    finally:
        render_engine.CAPTURE_HOOKS.remove(grab)


def reference_frame(obj, scene, frame=None, with_overlay=True, **extra):
    """The numpy reference render of one volume object through the scene camera,
    with its envelope (numpy bake), the scene's 2D envelope and the brush preview; extra: more of
    render_volume's arguments (cutters=...)."""
    import bpy
    from mida_paint.engine import snapshot, volume_cache, render_engine
    from mida_paint.envelope import field
    from mida_paint.reference import mida
    depsgraph = bpy.context.evaluated_depsgraph_get()
    full, rect = render_engine.render_rect(scene.render)
    view, proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    assert not entry.error, entry.error
    values = entry.grid.values
    if scene.mida.texture_format == 'R16F':
        values = values.astype(np.float16).astype(np.float32)
    settings = obj.evaluated_get(depsgraph).data.mida
    outside, inside = settings.outside.to_style(), settings.inside.to_style()
    if not snapshot.ranges_chosen(obj.data):     # as the engine decides (an animated range counts)
        outside.low = inside.low = entry.default_range[0]
        outside.high = inside.high = entry.default_range[1]
    index_to_world = np.array(obj.matrix_world) @ entry.grid.index_to_object
    env = snapshot.envelope_of(settings, obj.name, depsgraph, final_render=True)
    envelope = None
    if env is not None:
        grid = field.FieldGrid(entry.grid.shape, index_to_world, env.resolution)
        envelope = mida.EnvelopeInput(grid.bake(env.elements), env.threshold, env.color, env.opacity)
    screen_env = snapshot.screen_envelope(scene, final_render=True)
    screen = None
    if screen_env is not None:
        aspect = scene.render.resolution_x / scene.render.resolution_y
        screen = mida.ScreenInput(screen_env.strokes, screen_env.threshold, proj @ view, aspect,
                                  screen_env.color, screen_env.opacity)
    rgba, depth = mida.render_volume(values, index_to_world, outside,
                                     (entry.grid.value_min, entry.grid.value_max), view, proj, full, rect,
                                     sample_rate=obj.data.mida.sample_rate,
                                     use_jitter=scene.mida.use_jitter,
                                     samples=scene.mida.render_samples,
                                     frame=scene.frame_current if frame is None else frame,
                                     inside=inside, envelope=envelope, screen=screen, **extra)
    if screen is not None and with_overlay and not scene.mida.show_envelope_edges:
        rgba = mida.screen_overlay(rgba, screen, full, rect, view, proj)
    return rgba, depth


def add_envelope(volume_obj, balls, opacity=0.0):
    """Create the volume's envelope with BALL elements given as (world location, radius[, negative])."""
    import bpy
    from mida_paint.operators import envelope_ops
    env = envelope_ops.ensure_envelope(volume_obj)
    bpy.context.view_layer.update()
    to_local = env.matrix_world.inverted()
    for ball in balls:
        location, radius = ball[0], ball[1]
        e = env.data.elements.new(type='BALL')
        e.co = to_local @ __import__("mathutils").Vector(location)
        e.radius = radius / env.matrix_world.to_scale()[0]
        e.use_negative = bool(ball[2]) if len(ball) > 2 else False
    volume_obj.data.mida.envelope_opacity = opacity
    return env


def save_png_if_asked(name, rgba):
    """With MIDA_TEST_IMAGES=<folder>, save a rendered frame (row 0 at the bottom) there as
    <name>.png for looking at; otherwise nothing."""
    import os
    folder = os.environ.get("MIDA_TEST_IMAGES")
    if not folder:
        return
    import bpy
    height, width = rgba.shape[:2]
    image = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    image.pixels.foreach_set(np.ascontiguousarray(rgba, dtype=np.float32).ravel())
    image.filepath_raw = os.path.join(folder, name + ".png")
    image.file_format = 'PNG'
    image.save()
    bpy.data.images.remove(image)
