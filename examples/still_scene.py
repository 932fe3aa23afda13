"""The render setup the examples' stills share (examples/cut_still.py, slice_still.py, cut_normals_still.py):
MIDA at a size, a dark World, 4 render samples, the Standard view transform, and a camera looking at a
point. Run inside Blender's Python (bpy)."""


def setup(size, camera_location, target, lens=50.0):
    """The scene's render settings and a new camera at camera_location looking at target; returns the scene."""
    import bpy
    from mathutils import Vector
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.02, 0.02, 0.025)
    scene.mida.render_samples = 4
    scene.view_settings.view_transform = 'Standard'
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    camera.location = camera_location
    camera.rotation_euler = (Vector(target) - camera.location).to_track_quat('-Z', 'Y').to_euler()
    camera.data.lens = lens
    scene.camera = camera
    return scene
